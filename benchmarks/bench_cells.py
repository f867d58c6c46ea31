"""Cells against the continuum (issue 24): the discrete ATN equilibrium of a smooth
non-uniform tension metric on the periodic cell, against the continuum equilibrium ``w`` at the
cell labels, as the cell number N grows; and the cost of one cell equilibrium against the
continuum solve of the same metric (the same-run baseline).

    python benchmarks/bench_cells.py --ns 8,16,32,64,108 --grid 32
    python benchmarks/bench_cells.py --t1 100,400      # T1s: the shape against the continuum
"""

import argparse
import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import activesolid_jax as asj  # noqa: E402
from activesolid_jax import cells  # noqa: E402

L = 2 * np.pi
B = 2.0


def metric(xi):
    """A smooth periodic tension metric with curvature and anisotropy: ``|μ| ≤ 0.3``,
    conformal factor ``e^{0.15 sin ξ1 + 0.1 cos(ξ1 + ξ2)}``."""
    x, y = jnp.real(xi), jnp.imag(xi)
    mu = 0.3 * (0.8 + 0.2 * jnp.cos(x)) * jnp.exp(1j * y)
    scale = jnp.exp(0.15 * jnp.sin(x) + 0.1 * jnp.cos(x + y))
    return asj.metric_from_beltrami(mu, scale)


def continuum(n):
    """The continuum tissue: the isothermal reference of ``g`` (which lays out the cells), the
    density of the cells laid out that way, and the equilibrium (cold and warm times)."""
    grid = asj.PeriodicGrid(n, length=L)
    iso = asj.isothermal_coordinates(grid, metric(grid.xi)).map
    dens = cells.lattice_density(iso)
    t = time.perf_counter()
    sol = asj.equilibrium(grid, metric(grid.xi), density=dens, bulk_modulus=B)
    jax.block_until_ready(sol.w.values)
    t_cold = time.perf_counter() - t
    t = time.perf_counter()
    sol = asj.equilibrium(grid, metric(grid.xi), density=dens, bulk_modulus=B)
    jax.block_until_ready(sol.w.values)
    return iso, sol, t_cold, time.perf_counter() - t


def cell_error(nx, iso, sol):
    """Cells on a lattice regular in the isothermal frame; returns the largest centroid error
    against ``w`` at the labels (after the best rigid motion), relative to the period ``|w(ξ+L) - w(ξ)|``."""
    ny = 2 * int(round(nx / np.sqrt(3)))
    labels, per = cells.isothermal_lattice_labels(iso, nx, ny)
    til = cells.periodic_tiling(labels, per, embedding=iso)
    tau = cells.tensions_from_metric(til, metric)
    n0 = til.n_cells / (L * L)
    start = cells.layout_from_map(til, iso, n0=n0)
    t = time.perf_counter()
    eq = cells.periodic_equilibrium(til, tau, n0=n0, bulk_modulus=B, throw=False, initial=start)
    jax.block_until_ready(eq.vertices)
    t_first = time.perf_counter() - t
    t = time.perf_counter()
    eq = cells.periodic_equilibrium(til, tau, n0=n0, bulk_modulus=B, throw=False, initial=start)
    jax.block_until_ready(eq.vertices)
    t_warm = time.perf_counter() - t
    # the front door's start (cells.equilibrium): the continuum equilibrium at the labels, 20 L-BFGS steps
    near = cells.layout_from_map(til, sol.w)
    t = time.perf_counter()
    eqc = cells.periodic_equilibrium(til, tau, n0=n0, bulk_modulus=B, throw=False, initial=near, descent_steps=20)
    jax.block_until_ready(eqc.vertices)
    tc_first = time.perf_counter() - t
    t = time.perf_counter()
    eqc = cells.periodic_equilibrium(til, tau, n0=n0, bulk_modulus=B, throw=False, initial=near, descent_steps=20)
    jax.block_until_ready(eqc.vertices)
    tc_warm = time.perf_counter() - t
    ca, cb = cells.cell_centroids(til, eqc.vertices, eqc.box), cells.cell_centroids(til, eq.vertices, eq.box)
    same = float(jnp.max(jnp.abs((ca - ca.mean(0)) - (cb - cb.mean(0)))))  # up to the translation gauge
    c = cells.cell_centroids(til, eq.vertices, eq.box)
    c = c[:, 0] + 1j * c[:, 1]
    w = sol.w.interpolate(til.labels[:, 0] + 1j * til.labels[:, 1])
    cc, wc = c - c.mean(), w - w.mean()
    rot = jnp.exp(1j * jnp.angle(jnp.sum(jnp.conj(cc) * wc)))
    err = float(jnp.max(jnp.abs(rot * cc - wc)) / jnp.abs(sol.w.periods[0]))
    ell = jnp.linalg.norm(cells.interface_vectors(til, eq.vertices, eq.box), axis=-1)
    return (til.n_cells, err, t_first, t_warm, bool(eq.converged), float(eq.force), eq.steps, float(ell.min() / ell.mean()),
            (tc_first, tc_warm, bool(eqc.converged), eqc.steps, same))


def gradient_cost(nx, iso):
    """Warm forward solve against its gradient (a loss of the centroids, by the implicit adjoint)."""
    ny = 2 * int(round(nx / np.sqrt(3)))
    labels, per = cells.isothermal_lattice_labels(iso, nx, ny)
    til = cells.periodic_tiling(labels, per, embedding=iso)
    tau = cells.tensions_from_metric(til, metric)
    n0 = til.n_cells / (L * L)
    start = cells.periodic_equilibrium(til, tau, n0=n0, bulk_modulus=B, initial=cells.layout_from_map(til, iso, n0=n0),
                                       max_steps=20000)
    init = (start.vertices, start.box)
    wts = jnp.asarray(np.random.default_rng(0).standard_normal((til.n_cells, 2)))

    def loss(t):
        eq = cells.periodic_equilibrium(til, t, n0=n0, bulk_modulus=B, initial=init, throw=False)
        c = cells.cell_centroids(til, eq.vertices, eq.box)
        return jnp.sum(wts * (c - c.mean(axis=0)))

    grad = jax.grad(loss)
    out = []
    for f in (loss, grad):
        jax.block_until_ready(f(tau))
        t = time.perf_counter()
        for _ in range(3):
            jax.block_until_ready(f(tau))
        out.append((time.perf_counter() - t) / 3)
    return til.n_cells, out[0], out[1]


def t1_shape(n_cells, steps=21, grid_n=16):
    """A quasi-static run with T1s under a growing anisotropy (``|μ| = 0.2 + 0.5 t`` rotating
    across the tissue, t in [0, 1]) against the continuum equilibrium of the same g(t): the
    aspect ratio of the periods, and the T1 count."""
    grid = asj.PeriodicGrid(grid_n, length=L)

    def g(xi, t=0.0):
        x, y = jnp.real(xi), jnp.imag(xi)
        return asj.metric_from_beltrami((0.2 + 0.5 * t) * jnp.exp(1j * y) * jnp.ones_like(x), jnp.exp(0.1 * jnp.sin(x)))

    t0 = time.perf_counter()
    tis = cells.Tissue.from_metric(grid, g, n_cells=n_cells)
    tr = cells.simulate(tis, g, np.linspace(0, 1, steps), bulk_modulus=B, t1_threshold=0.2, progress=True)
    print(f"cells {tis.n_cells}: stop {tr.stop}, {tr.t1_count[-1]} T1s, {time.perf_counter() - t0:.0f} s", flush=True)
    for k in range(0, len(tr.times), max(1, (len(tr.times) - 1) // 4)):
        t = tr.times[k]
        sol = asj.equilibrium(grid, g(grid.xi, t), density=tis.density, bulk_modulus=B, throw=False)
        P1, P2 = (complex(p) for p in sol.w.periods)
        Bx = tr.boxes[k]
        a_cells = np.linalg.norm(Bx[:, 1]) / np.linalg.norm(Bx[:, 0])
        a_cont = abs(P2) / abs(P1)
        print(f"    t {t:.2f}: T1s {tr.t1_count[k]}, aspect cells {a_cells:.4f}, continuum {a_cont:.4f} "
              f"(estimate {float(sol.resolution):.0e}), relative difference {abs(a_cells / a_cont - 1):.1e}", flush=True)
    # the anisotropy of the tension and adjacency metrics coarse-grained from the tiling at t = 1
    # (cells.coarse_grain): the tension metric follows the drive through the T1s; the T1s change
    # the adjacency metric. The measure is q = |G11 - G22 + 2i G12| / (G11 + G22), which is
    # 2|μ| / (1 + |μ|²) for a positive definite G and defined for any fitted one
    def mu_abs(G):
        G = np.asarray(G).reshape(-1, 2, 2)
        a, b, c = G[:, 0, 0], G[:, 0, 1], G[:, 1, 1]
        return np.abs(a - c + 2j * b) / (a + c)

    end = dataclasses.replace(tis, tiling=tr.tiling).with_metric(lambda xi: g(xi, 1.0))
    drive = mu_abs(g(grid.xi, 1.0))
    cg = cells.coarse_grain(end.tiling, end.tensions, grid)
    a0 = cells.coarse_grain(tis.tiling, tis.tensions, grid).a
    print(f"    tension anisotropy at t = 1: coarse-grained q {mu_abs(cg.g).mean():.4f} (RMS difference from the "
          f"drive's {np.sqrt(np.mean((mu_abs(cg.g) - drive) ** 2)):.1e}), drive {drive.mean():.4f}; adjacency q_a "
          f"at t = 0 {mu_abs(a0).mean():.4f}, at t = 1 {mu_abs(cg.a).mean():.4f}", flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--ns", default="8,16,32")
    ap.add_argument("--grid", type=int, default=32)
    ap.add_argument("--grad", default="", help="cells per direction at which to time the gradient, e.g. 16,32")
    ap.add_argument("--t1", default="", help="cell numbers for the T1 run against the continuum shape, e.g. 100,400")
    a = ap.parse_args()
    if a.t1:
        for n in (int(x) for x in a.t1.split(",")):
            t1_shape(n)
        return
    iso, sol, tc, tw = continuum(a.grid)
    print(f"continuum {a.grid}² equilibrium: resolution {float(sol.resolution):.1e}, cold {tc:.2f} s, warm {tw:.3f} s",
          flush=True)
    print("| cells N | max centroid error / period | order (in N^-1/2) | cell solve, first call [s] | warm [s] | "
          "warm ratio to the warm continuum solve | converged (force) | L-BFGS, Newton steps | shortest interface / mean "
          "| from the continuum: first call, warm [s] (warm ratio to the warm continuum) | converged, steps | "
          "centroids differ by |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    prev = None
    for nx in (int(x) for x in a.ns.split(",")):
        N, err, t1, t2, ok, force, steps, short, (c1, c2, okc, stc, same) = cell_error(nx, iso, sol)
        order = "" if prev is None else f"{np.log(prev[1] / err) / np.log(np.sqrt(N / prev[0])):.2f}"
        print(f"| {N} | {err:.2e} | {order} | {t1:.2f} | {t2:.2f} | {t2 / tw:.0f}× | {ok} ({force:.0e}) | "
              f"{int(steps[0])}, {int(steps[1])} | {short:.2f} | {c1:.2f}, {c2:.2f} ({c2 / tw:.0f}×) | "
              f"{okc}, {int(stc[0])}, {int(stc[1])} | {same:.0e} |", flush=True)
        prev = (N, err)
    if a.grad:
        print("| cells N | warm forward (from a converged start) [s] | warm gradient [s] | gradient / forward |")
        print("|---|---|---|---|")
        for nx in (int(x) for x in a.grad.split(",")):
            N, tf, tg = gradient_cost(nx, iso)
            print(f"| {N} | {tf:.3f} | {tg:.3f} | {tg / tf:.2f} |", flush=True)


if __name__ == "__main__":
    main()
