"""Disk statics: accuracy and time of the natural isothermal map and of the free equilibrium.

Baseline measured in the same run: one dense LU solve (jnp.linalg.solve) of the size of the
collocation system (N = n_r n_theta for the scalar solves, 2N for equilibrium); the isothermal
map does three such solves (Dirichlet Δ_g, two gradient integrations), a Newton step of the
equilibrium one of size 2N plus a Jacobian assembly.

Run: python benchmarks/bench_disk.py
"""

import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
import activesolid_jax as asj  # noqa: E402
from test_disk_beltrami import _manufactured  # noqa: E402
from test_disk_equilibrium import cap_metric, density_field  # noqa: E402


def best(f, k=3):
    ts = []
    for _ in range(k):
        t = time.perf_counter()
        jax.block_until_ready(f())
        ts.append(time.perf_counter() - t)
    return min(ts)


def lu_time(n):
    A = jnp.asarray(np.random.default_rng(0).standard_normal((n, n)) + n * np.eye(n))
    b = jnp.ones(n)
    solve = jax.jit(jnp.linalg.solve)
    jax.block_until_ready(solve(A, b))
    return best(lambda: solve(A, b))


def main():
    print("| grid | N | map error | map [s] | LU(N) [s] | map / LU(N) | eq. Newton steps | eq. residual | "
          "equilibrium [s] | LU(2N) [s] | eq. / LU(2N) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for nr, nt in [(12, 24), (16, 32), (24, 48), (32, 64)]:
        grid = asj.DiskGrid(nr, nt)
        N = grid.size
        zt, g = _manufactured(grid)
        sol = asj.isothermal_coordinates(grid, g)
        o = jnp.zeros(1, complex)
        z0, dz0 = grid.interpolate(zt.values, o)[0], grid.interpolate(zt.wirtinger()[0], o)[0]
        err = float(jnp.max(jnp.abs(sol.values - (zt.values - z0) * jnp.exp(-1j * jnp.angle(dz0)))))
        t_map = best(lambda: asj.isothermal_coordinates(grid, g).values)
        t_lu = lu_time(N)
        gc, rho = cap_metric(grid), density_field(grid)
        eq = asj.equilibrium(grid, gc, density=rho, bulk_modulus=2.0)
        t_eq = best(lambda: asj.equilibrium(grid, gc, density=rho, bulk_modulus=2.0).w.values, k=2)
        t_lu2 = lu_time(2 * N)
        print(f"| {nr}x{nt} | {N} | {err:.1e} | {t_map:.3f} | {t_lu:.4f} | {t_map / t_lu:.1f} | "
              f"{int(eq.num_steps)} | {float(eq.residual):.1e} | {t_eq:.2f} | {t_lu2:.4f} | {t_eq / t_lu2:.1f} |",
              flush=True)


if __name__ == "__main__":
    main()
