"""Disk statics at scale: the Krylov backend against a dense LU baseline, and gradient costs.

Every time is the best of a few warm runs (compiled once), float64, and is printed beside
its ratio to a baseline measured in the same run:

- ``LU(2048)``: one dense ``jnp.linalg.solve`` of size 2048, the node count of a 32×64 disk
  (what one collocation solve of the dense backend costs there);
- the dense backend (``DenseCollocation``) itself at 16×32 and 32×64, with the difference
  between the two backends' answers;
- for gradients, the forward solve of the same problem.

Problems: the manufactured natural-BC map of ``tests/test_disk_beltrami.py`` and the free
equilibrium of the curved spherical-cap metric (R = 1.5) with a density gradient, B = 2.

Run: ``python benchmarks/bench_disk.py`` (``--quick`` skips 128×256, the second gradient sizes
and the dynamics rows; ``--dynamics`` runs only the dynamics rows, ``--dense`` only the dense
reference). The dense reference and the dynamics run in child processes, so each part's
peak memory (max RSS) is reported on its own: the dense backend materialises collocation
Jacobians by design, the Krylov solvers do not.
"""

import argparse
import os
import resource
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
import activesolid_jax as asj  # noqa: E402
from helpers import manufactured_metric, map_with_max_mu  # noqa: E402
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
    return best(lambda: solve(A, b), 5)


def peak_gib():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20


def map_error(grid, sol, zt):
    o = jnp.zeros(1, complex)
    z0, dz0 = grid.interpolate(zt.values, o)[0], grid.interpolate(zt.wirtinger()[0], o)[0]
    return float(jnp.max(jnp.abs(sol.values - (zt.values - z0) * jnp.exp(-1j * jnp.angle(dz0)))))


def statics(grids, lu):
    print("\n### Statics (Krylov backend)\n")
    print("| grid | N | map error | map [s] | map / LU(2048) | eq. Newton steps | eq. residual | eq. [s] | "
          "eq. / LU(2048) |")
    print("|---|---|---|---|---|---|---|---|---|")
    rows = []
    for nr, nt in grids:
        grid = asj.DiskGrid(nr, nt)
        zt, g = _manufactured(grid)
        sol = asj.isothermal_coordinates(grid, g)
        err = map_error(grid, sol, zt)
        t_map = best(lambda: asj.isothermal_coordinates(grid, g).values)
        gc, rho = cap_metric(grid), density_field(grid)
        eq = asj.equilibrium(grid, gc, density=rho, bulk_modulus=2.0)
        t_eq = best(lambda: asj.equilibrium(grid, gc, density=rho, bulk_modulus=2.0).w.values, k=2)
        rows.append((grid.size, t_map, t_eq))
        print(f"| {nr}x{nt} | {grid.size} | {err:.1e} | {t_map:.3f} | {t_map / lu:.2f} | {int(eq.num_steps)} | "
              f"{float(eq.residual):.1e} | {t_eq:.2f} | {t_eq / lu:.1f} |", flush=True)
    if len(rows) >= 2:
        (n0, m0, e0), (n1, m1, e1) = rows[0], rows[-1]
        print(f"\ncost growth from {grids[0][0]}x{grids[0][1]} to {grids[-1][0]}x{grids[-1][1]}: map N^"
              f"{np.log(m1 / m0) / np.log(n1 / n0):.2f}, equilibrium N^{np.log(e1 / e0) / np.log(n1 / n0):.2f}")


def dense_reference(grids, lu):
    print("\n### Against the dense backend (DenseCollocation, the previous default)\n")
    print("| grid | map: dense [s] | Krylov [s] | max abs Δz | eq.: dense [s] | Krylov [s] | max abs Δw |")
    print("|---|---|---|---|---|---|---|")
    K, D = asj.KrylovCollocation(), asj.DenseCollocation()
    for nr, nt in grids:
        grid = asj.DiskGrid(nr, nt)
        _, g = _manufactured(grid)
        zk = asj.isothermal_coordinates(grid, g, options=asj.DiskOptions(solver=K)).values
        zd = asj.isothermal_coordinates(grid, g, options=asj.DiskOptions(solver=D)).values
        tk = best(lambda: asj.isothermal_coordinates(grid, g, options=asj.DiskOptions(solver=K)).values)
        td = best(lambda: asj.isothermal_coordinates(grid, g, options=asj.DiskOptions(solver=D)).values, 2)
        gc, rho = cap_metric(grid), density_field(grid)

        def eq(s):
            return asj.equilibrium(grid, gc, density=rho, bulk_modulus=2.0, options=asj.DiskOptions(solver=s)).w.values

        wk, wd = eq(K), eq(D)
        ek, ed = best(lambda: eq(K), 2), best(lambda: eq(D), 1)
        print(f"| {nr}x{nt} | {td:.3f} | {tk:.3f} | {float(jnp.max(jnp.abs(zk - zd))):.1e} | {ed:.2f} | {ek:.2f} | "
              f"{float(jnp.max(jnp.abs(wk - wd))):.1e} |", flush=True)


def gradients(torus_ns, disk_grids):
    print("\n### Gradient through `equilibrium` against the forward solve\n")
    print("| problem | forward [s] | jax.grad [s] | grad / forward |")
    print("|---|---|---|---|")
    for n in torus_ns:
        grid = asj.PeriodicGrid(n)
        g, _ = manufactured_metric(grid, map_with_max_mu(grid, 0.3), lam_amp=0.1)

        def loss(g):
            return jnp.sum(asj.equilibrium(grid, g, bulk_modulus=2.0).w.periodic.real ** 2)

        f, gf = jax.jit(loss), jax.jit(jax.grad(loss))
        jax.block_until_ready(gf(g))
        tf, tg = best(lambda: f(g)), best(lambda: gf(g))
        print(f"| torus {n}² | {tf:.3f} | {tg:.3f} | {tg / tf:.2f} |", flush=True)
    for nr, nt in disk_grids:
        grid = asj.DiskGrid(nr, nt)
        gc, rho = cap_metric(grid), density_field(grid)

        def loss(g):
            return jnp.sum(jnp.abs(asj.equilibrium(grid, g, density=rho, bulk_modulus=2.0, throw=False).w.values) ** 2)

        f, gf = jax.jit(loss), jax.jit(jax.grad(loss))
        jax.block_until_ready(gf(gc))
        tf, tg = best(lambda: f(gc), 2), best(lambda: gf(gc), 2)
        print(f"| disk {nr}x{nt} | {tf:.3f} | {tg:.3f} | {tg / tf:.2f} |", flush=True)


def dynamics():
    """Convergent extension (20×40, t = 3) with force balance and passive T1s against the same
    run with ``mechanics=False``; a vmapped sweep of 8 disk samples with T1s."""
    import equinox as eqx

    from activesolid_jax._dynamics.examples import convergent_extension

    print("\n### Disk dynamics\n")
    print("| run | cold [s] | warm [s] | final aspect ratio |")
    print("|---|---|---|---|")
    grid = asj.DiskGrid(20, 40)
    warm = {}
    for mech in (False, True):
        g0, a0, model = convergent_extension(grid, mechanics=mech)
        f = jax.jit(lambda g0, a0, model=model: asj.integrate(grid, g0, a0, model=model, ts=jnp.array([0.0, 3.0]),
                                                              rtol=1e-6, atol=1e-8))
        t = time.perf_counter()
        g, a = f(g0, a0)
        jax.block_until_ready(g)
        cold = time.perf_counter() - t
        warm[mech] = best(lambda: f(g0, a0)[0], 3)
        fl = asj.derive_fields(grid, model, 3.0, g[-1], a[-1])
        ar = float(asj.curve_aspect_ratio(asj.upsample_closed_curve(fl.boundary, 128)))
        name = "force balance + passive T1s" if mech else "mechanics=False (active T1s)"
        print(f"| {name} | {cold:.1f} | {warm[mech]:.2f} | {ar:.4f} |", flush=True)
    print(f"\nforce balance / mechanics=False (warm): {warm[True] / warm[False]:.1f}")
    small = asj.DiskGrid(10, 20)
    print("\n| vmapped sweep, 8 samples of γ_T1, 10x20 disk, t = 1 | cold [s] | warm [s] |")
    print("|---|---|---|")
    for mech in (False, True):
        def obs(p, mech=mech):
            g0, a0, model = convergent_extension(small, rate=0.5, gamma_t1=1.0, mechanics=mech)
            model = eqx.tree_at(lambda m: m.gamma_t1, model, p["gamma_t1"])
            g, a = asj.integrate(small, g0, a0, model=model, ts=jnp.array([0.0, 1.0]), rtol=1e-6, atol=1e-8)
            return {"amax": jnp.max(jnp.abs(a[-1]))}

        ts = []
        for _ in range(2):
            t = time.perf_counter()
            ds = asj.sweep(obs, {"gamma_t1": np.linspace(0.5, 2.0, 8)}, inner="vmap", progress=False)
            ts.append(time.perf_counter() - t)
        assert np.all(np.isfinite(ds["amax"].values))
        print(f"| {'force balance + passive T1s' if mech else 'mechanics=False'} | {ts[0]:.1f} | {ts[1]:.1f} |",
              flush=True)


def _child(flag):
    """Run one part of the benchmark in a fresh process (its own compile caches and peak memory)."""
    import subprocess

    out = subprocess.run([sys.executable, "-u", __file__, flag], check=True, capture_output=True, text=True)
    print(out.stdout, end="", flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="32x64 and 64x128 only")
    ap.add_argument("--dynamics", action="store_true", help="only the dynamics rows")
    ap.add_argument("--dense", action="store_true", help="only the dense-reference rows")
    args = ap.parse_args()
    if args.dynamics:
        dynamics()
        print(f"\npeak memory of the dynamics process (max RSS): {peak_gib():.2f} GiB")
        return
    lu = lu_time(2048)
    if args.dense:
        print(f"\nbaseline LU(2048) in this process: {lu * 1e3:.1f} ms")
        # the dense reference materialises collocation Jacobians on purpose (its own process)
        dense_reference([(16, 32), (32, 64)], lu)
        print(f"\npeak memory of the dense-reference process (max RSS): {peak_gib():.2f} GiB")
        return
    print(f"baseline LU(2048): {lu * 1e3:.1f} ms")
    statics([(32, 64), (64, 128)] if args.quick else [(32, 64), (64, 128), (128, 256)], lu)
    gradients([64] if args.quick else [64, 128], [(32, 64)] if args.quick else [(32, 64), (64, 128)])
    print(f"\npeak memory of the Krylov statics and gradients (max RSS, no dense Jacobian): {peak_gib():.2f} GiB")
    _child("--dense")
    if not args.quick:
        _child("--dynamics")


if __name__ == "__main__":
    main()
