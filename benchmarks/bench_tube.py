"""Cost growth of the tube solvers with the grid (issue "A tissue on a tube").

For TubeGrid(n, 4n), C = H = 2π, and one smooth random metric (the test helper
``random_tube_metric``, the same function on every grid: by default seed 4, max|μ| = 0.3,
max|log λ| = 0.1; the table reports the Newton and descent steps of each grid),
times, per grid:

- the canonical isothermal map (GMRES on the Dirichlet problem);
- the free-rim force balance (Newton–Krylov, Navier-preconditioned; the default backend);
- one gradient of a scalar of the force balance (its implicit adjoint: one transposed solve);
- the first call of the force balance (tracing and compilation included);

each warm (the median of `--repeat` calls) against a 2-D FFT of the same size measured in the
same run, and the growth exponent ``log(t_2/t_1) / log(N_2/N_1)`` in the node count N between
successive grids (acceptance: at most 1.3 to 128×512).

Run (alone, one thread): XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1" \
    python benchmarks/bench_tube.py --sizes 16,32,64,128 --repeat 3
"""

import argparse
import os
import sys
import time
import warnings

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
import activesolid_jax as asj  # noqa: E402
from activesolid_jax.tube import TubeGrid  # noqa: E402
from helpers import random_tube_metric  # noqa: E402


def timed(f, repeat):
    out = []
    for _ in range(repeat):
        t = time.perf_counter()
        jax.block_until_ready(f())
        out.append(time.perf_counter() - t)
    return float(np.median(out))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="16,32,64,128")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=4)
    ap.add_argument("--max-mu", type=float, default=0.3)
    ap.add_argument("--lam", type=float, default=0.1)
    a = ap.parse_args()
    warnings.simplefilter("ignore")
    rows = []
    print("| grid | N | map [s] | force balance [s] | gradient [s] | first call [s] | FFT [s] | balance / FFT | "
          "Newton steps | descent steps |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for n in [int(s) for s in a.sizes.split(",")]:
        G = TubeGrid(n, 4 * n)
        g = random_tube_metric(G, a.seed, a.max_mu, lam_amp=a.lam)
        x = jnp.ones(G.shape, complex)
        fft = jax.jit(jnp.fft.fft2)
        fft(x).block_until_ready()
        t_fft = timed(lambda: fft(x), 20)
        t0 = time.perf_counter()
        e = asj.equilibrium(G, g, bulk_modulus=2.0)
        jax.block_until_ready(e.w.values)
        t_first = time.perf_counter() - t0
        t_eq = timed(lambda: asj.equilibrium(G, g, bulk_modulus=2.0).w.values, a.repeat)
        t_map = timed(lambda: asj.isothermal_coordinates(G, g).values, a.repeat)

        def loss(B):
            return jnp.real(asj.equilibrium(G, g, bulk_modulus=B).w.period)

        grad = jax.grad(loss)
        grad(2.0).block_until_ready()
        t_grad = timed(lambda: grad(2.0), a.repeat)
        N = G.n_s * G.n_theta
        rows.append((N, t_map, t_eq, t_grad))
        print(f"| {G.n_s}×{G.n_theta} | {N} | {t_map:.3f} | {t_eq:.3f} | {t_grad:.3f} | {t_first:.1f} | {t_fft:.2e} | "
              f"{t_eq / t_fft:.0f} | {int(e.num_steps)} | {int(e.descent_steps)} |", flush=True)
    print()
    print("growth exponents log(t2/t1)/log(N2/N1), successive grids: map, force balance, gradient")
    for (N1, *t1), (N2, *t2) in zip(rows[:-1], rows[1:]):
        ex = [np.log(b / a_) / np.log(N2 / N1) for a_, b in zip(t1, t2)]
        print(f"  N {N1} -> {N2}: " + ", ".join(f"{v:.2f}" for v in ex))


if __name__ == "__main__":
    main()
