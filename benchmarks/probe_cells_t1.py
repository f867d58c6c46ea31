"""Where a cell run with T1s spends its time: each equilibrium solve of ``cells.simulate``
(time, converged, L-BFGS and Newton steps, the most corners of a cell K, interfaces E), on
the drive of ``bench_cell_inference.py`` (a random shear rate, 11 frames over two time units),
or with ``--growing`` the growing-anisotropy run of ``bench_cells.py --t1 N`` (its table
included).

    python benchmarks/probe_cells_t1.py 1000 [EDGE_CORE]
    python benchmarks/probe_cells_t1.py 2000 --growing
"""

import os
import sys
import time

import jax
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
jax.config.update("jax_enable_x64", True)
import bench_cell_inference as b  # noqa: E402
from activesolid_jax import cells  # noqa: E402
from activesolid_jax.cells import _periodic_model as _tissue  # noqa: E402  (where the periodic cell solves are called)

_solve = _tissue.periodic_equilibrium


def logged(tiling, *args, **kwargs):
    t = time.perf_counter()
    r = _solve(tiling, *args, **kwargs)
    jax.block_until_ready(r.vertices)
    print(f"  solve {time.perf_counter() - t:.2f} s, converged {bool(r.converged)}, steps "
          f"{tuple(int(x) for x in r.steps)}, K = {tiling.cell_vertices.shape[1]}, E = {tiling.n_edges}", flush=True)
    return r


def main():
    growing = "--growing" in sys.argv
    argv = [a for a in sys.argv if a != "--growing"]
    n = int(argv[1])
    core = float(argv[2]) if len(argv) > 2 else None  # None: simulate's default (1e-3 with T1s)
    _tissue.periodic_equilibrium = logged
    if growing:
        import bench_cells

        bench_cells.t1_shape(n)
        return
    grid, basis, p = b.drive(0.2, 0)
    times = np.linspace(0, b.T, 11)
    gs, _, _ = b.continuum_run(grid, basis, p, times)
    g_t = cells.metric_path(grid, times, gs)
    tis = cells.Tissue.from_metric(grid, lambda xi: g_t(xi, 0.0), n_cells=n)
    t0 = time.perf_counter()
    tr = cells.simulate(tis, g_t, times, bulk_modulus=b.B, progress=True, edge_core=core)
    print(f"total {time.perf_counter() - t0:.1f} s, stop {tr.stop}, {tr.t1_count[-1]} T1s")


if __name__ == "__main__":
    main()
