"""The cost of a bending cable on the disk's free rim (issue 40): the 32×64 equilibrium of one
metric bare and with ``Free(bending=K)``, first (compiling) and warm calls, Newton steps,
descent steps, and the ratio of each warm time to the bare warm solve of the same run.

    python benchmarks/bench_bending.py [--n 32] [--max-mu 0.5] [--bending 0.003,0.01,0.2,1] [--line-tension 0.5,1]

``--line-tension`` adds the same lines for ``Free(line_tension=Γ)`` (no bending).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings

import jax

jax.config.update("jax_enable_x64", True)

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))

import activesolid_jax as asj  # noqa: E402
from helpers import disk_metric_with_max_mu  # noqa: E402


def _solve(grid, g, bc):
    t = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        e = asj.equilibrium(grid, g, bulk_modulus=2.0, throw=False, options=asj.DiskOptions(boundary=bc))
    e.w.values.block_until_ready()
    return e, time.perf_counter() - t


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=32)
    ap.add_argument("--max-mu", type=float, default=0.5)
    ap.add_argument("--bending", default="0.003,0.01,0.2,1")
    ap.add_argument("--line-tension", default="")
    a = ap.parse_args(argv)
    grid = asj.DiskGrid(a.n, 2 * a.n)
    g = disk_metric_with_max_mu(grid, a.max_mu)
    _, first = _solve(grid, g, asj.Free())
    e, base = _solve(grid, g, asj.Free())
    print(f"{a.n}x{2 * a.n}, max|mu| {a.max_mu}: bare first {first:.2f} s, warm {base:.3f} s, "
          f"{int(e.num_steps)} Newton steps (the baseline of the ratios)")
    cases = [(f"K = {float(x):g}", asj.Free(bending=float(x))) for x in a.bending.split(",") if x]
    cases += [(f"Γ = {float(x):g}", asj.Free(line_tension=float(x))) for x in a.line_tension.split(",") if x]
    for name, bc in cases:
        e1, t1 = _solve(grid, g, bc)
        e2, t2 = _solve(grid, g, bc)
        print(f"{name}: converged {bool(e2.converged)}, first {t1:.2f} s, warm {t2:.3f} s = {t2 / base:.1f}x bare; "
              f"{int(e2.num_steps)} Newton steps, {int(e2.descent_steps)} descent steps, "
              f"resolution {float(e2.resolution):.1e}", flush=True)


if __name__ == "__main__":
    main()
