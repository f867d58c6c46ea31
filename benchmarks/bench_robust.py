"""Robust solves on random smooth metrics: success rates, silent failures, two-grid check.

For each grid and anisotropy level, draws random smooth tension metrics (the test helpers
``random_torus_metric`` / ``random_disk_metric``: μ a sum of random Fourier modes or
monomials; ``log λ`` random with amplitude uniform in (0, 0.3]), with max|μ| uniform in
(0, 0.6] ("mild") or (0.6, 0.9] ("strong"), and runs, as a user would:

- ``isothermal_coordinates(grid, g)``;
- ``equilibrium(grid, g, bulk_modulus=2.0, throw=False)``, then an independent residual
  check (the divergence of the total Piola stress ``J σ_tot F⁻ᵀ`` recomputed from ``w``
  and the returned stresses): a *silent failure* is a finite result reported converged
  whose independent residual exceeds 1e-8 of the stress scale, or a NaN;
- with ``--two-grid``: the same metric on the doubled grid; the two-grid error is
  ``max|w_n - w_2n| / max|w_2n|`` at the coarse nodes (spectral interpolation on the disk).
  ``resolved`` agrees with it when both say "≤ resolution_tol" or both say "above".

Prints one table row per (grid, level) and the failures. The baseline of the ratio column
is the median warm solve of the cases whose first Newton attempt converged (no fallback).

Run: python benchmarks/bench_robust.py --grid torus --n 64 --count 200 --two-grid
     python benchmarks/bench_robust.py --pattern plane-wave --n 32 --count 200 [--line-tension 0.1]
     (the free-rim patterns with refine=True: how each case ends)
     python benchmarks/bench_robust.py --grid disk --n 32 --count 200 --two-grid
     python benchmarks/bench_robust.py --grid tube --n 16 --count 200 --two-grid (TubeGrid(n, 2n), C = H = 2π)
     python benchmarks/bench_robust.py --grid tube --n 32 --levels strong --refine --max-grid 64 [--start K]
     python benchmarks/bench_robust.py --grid tube --n 32 --continuation 7,8,34 (the anisotropy ramped up)
     python benchmarks/bench_robust.py --total-curvature (∫|K| dA of the generators' strong draws)
     python benchmarks/bench_robust.py --grid tube --n 32 --axial-ramps (both rims' hoop stress, axisymmetric)
     python benchmarks/bench_robust.py --grid tube --n 32 --levels strong --tube-pattern polynomial (low-degree)
     (the tube with TubeOptions(refine=True) up to 64×128)
(``--two-grid-count N`` limits the two-grid check to the first N metrics of each level.)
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
from activesolid_jax.disk._equilibrium import disk_equilibrium  # noqa: E402  (the `initial` option)
from activesolid_jax._core.tolerances import SolveControls  # noqa: E402

B2, QUIET = asj.Material(bulk_modulus=2.0), SolveControls(throw=False)
from helpers import (independent_force_residual, plane_wave_disk_metric, polynomial_tube_metric,  # noqa: E402
                     random_disk_metric, random_torus_metric, random_tube_metric)

TUBE_PATTERN = "modes"  # --tube-pattern: `random_tube_metric` or the polynomials `polynomial_tube_metric`


def make_grid(kind, n):
    if kind == "tube":
        return asj.tube.TubeGrid(n, 2 * n)
    return asj.PeriodicGrid(n) if kind == "torus" else asj.DiskGrid(n, 2 * n)


def metric(kind, grid, seed, mm, lam):
    """The same smooth function on every grid: the torus helper scales μ by its maximum over
    the nodes, so it is built on a 256² reference grid and subsampled (the disk helper
    already scales over a fixed fine polar sample)."""
    if kind == "disk":
        return random_disk_metric(grid, seed, mm, lam_amp=lam)
    if kind == "tube":
        gen = polynomial_tube_metric if TUBE_PATTERN == "polynomial" else random_tube_metric
        return gen(grid, seed, mm, lam_amp=lam)
    ref = asj.PeriodicGrid(256, grid.length)
    step = 256 // grid.n
    return random_torus_metric(ref, seed, mm, lam_amp=lam)[::step, ::step]


def two_grid_error(kind, grid, e, seed, mm, lam):
    fine = make_grid(kind, 2 * grid.shape[0])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ef = asj.equilibrium(fine, metric(kind, fine, seed, mm, lam), bulk_modulus=2.0, throw=False)
    if not bool(ef.converged):
        return float("nan")
    if kind == "torus":
        wf = ef.w.values[::2, ::2]
    elif kind == "tube":
        wf = ef.w.interpolate(grid.xi.ravel()).reshape(grid.shape)
    else:
        wf = ef.w.interpolate(grid.xi.ravel()).reshape(grid.shape)
    return float(jnp.max(jnp.abs(e.w.values - wf)) / jnp.max(jnp.abs(ef.w.values)))


def run(kind, n, count, two_grid, levels, two_grid_count=None, verbose=False, start=0, rims="free", bending=0.0):
    grid = make_grid(kind, n)
    options = None
    if bending and rims == "free":  # free rims carrying a bending cable Free(bending=K)
        options = (asj.tube.TubeOptions(asj.Free(bending=bending)) if kind == "tube"
                   else asj.DiskOptions(boundary=asj.Free(bending=bending)))
    if rims == "clamped":  # the tube held between two rings at its own circumference and length
        options = asj.tube.TubeOptions(rims=(asj.tube.Clamped(grid.circumference),
                                             asj.tube.Clamped(grid.circumference, 1j * grid.length)))
    rng = np.random.default_rng(12345)
    rows = []
    for level in levels:
        lo, hi = (0.0, 0.6) if level == "mild" else (0.6, 0.9)
        stats = dict(map_ok=0, eq_ok=0, silent=0, fallback=0, agree=0, compared=0, t_plain=[], t_all=[])
        fails = []
        verdicts = {}  # how each case ended, with the rim diagnosis (disk and tube)
        for i in range(start + count):
            seed = 1000 * (level == "strong") + i
            mm = float(rng.uniform(lo, hi)) if lo > 0 else float(rng.uniform(0.02, hi))
            lam = float(rng.uniform(0.0, 0.3))
            if i < start:  # the same draws for case i whatever `start`
                continue
            g = metric(kind, grid, seed, mm, lam)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                try:
                    asj.isothermal_coordinates(grid, g)
                    stats["map_ok"] += 1
                except Exception as err:  # noqa: BLE001 - tallied and printed
                    fails.append((seed, mm, "map", type(err).__name__))
                t = time.perf_counter()
                try:
                    e = asj.equilibrium(grid, g, bulk_modulus=2.0, throw=False, options=options)
                    jax.block_until_ready(e.w.values)
                except Exception as err:  # noqa: BLE001 - a clear error is an allowed outcome
                    fails.append((seed, mm, "equilibrium raised", type(err).__name__))
                    continue
                dt = time.perf_counter() - t
            conv = bool(e.converged)
            finite = bool(jnp.all(jnp.isfinite(e.w.values)))
            d = getattr(e, "diagnosis", None)
            verdict = ("resolved" if conv and bool(e.resolved) else
                       "diagnosed crease" if conv and d is not None and d.creased else
                       "unresolved, other verdict" if conv else
                       "no equilibrium (rim crosses itself)" if d is not None and d.creased else "not converged")
            verdicts[verdict] = verdicts.get(verdict, 0) + 1
            if conv:
                stats["eq_ok"] += 1
                stats["t_all"].append(dt)
                if int(e.descent_steps) == 0:
                    stats["t_plain"].append(dt)
                else:
                    stats["fallback"] += 1
                r = independent_force_residual(grid, e)
                if not finite or not r <= 1e-8:
                    stats["silent"] += 1
                    fails.append((seed, mm, "SILENT", f"residual {r:.1e}"))
                if two_grid and (two_grid_count is None or i < two_grid_count):
                    err2 = two_grid_error(kind, grid, e, seed, mm, lam)
                    if np.isfinite(err2):
                        stats["compared"] += 1
                        agree = bool(e.resolved) == (err2 <= e.resolution_tol)
                        stats["agree"] += int(agree)
                        if not agree:
                            fails.append((seed, mm, "resolved disagrees with two-grid",
                                          f"estimate {float(e.resolution):.1e}, two-grid {err2:.1e}"))
            else:
                if not finite and bool(jnp.any(jnp.isnan(e.w.values))):
                    pass  # reported as not converged: not silent
                fails.append((seed, mm, "not converged", f"res {float(e.residual):.1e}"))
            if verbose:
                diag = "" if d is None else (f" [{verdict}: rim {d.rim} hoop {d.hoop_min:.2f} margin "
                                             f"{d.lopatinskii_min:.3f} overlap {bool(d.self_overlap)}]")
                print(f"    case {level} {i} seed {seed} max|μ| {mm:.2f} λ {lam:.2f}: "
                      f"{'converged' if conv else 'NOT converged'} residual {float(e.residual):.1e} "
                      f"estimate {float(e.resolution):.0e} descent {int(e.descent_steps)} {dt:.0f} s{diag}", flush=True)
        rows.append((level, stats, fails))
        t_plain = np.median(stats["t_plain"][1:]) if len(stats["t_plain"]) > 1 else float("nan")
        t_all = np.median(stats["t_all"][1:]) if len(stats["t_all"]) > 1 else float("nan")
        agree = f"{stats['agree']}/{stats['compared']}" if two_grid else "-"
        print(f"| {kind} {grid.shape[0]}×{grid.shape[1]} | {level} | {count} | {stats['map_ok']}/{count} | "
              f"{stats['eq_ok']}/{count} | {stats['fallback']} | {stats['silent']} | {agree} | "
              f"{t_plain:.2f} | {t_all:.2f} ({t_all / t_plain:.1f}×) |", flush=True)
        print("    how they ended:", ", ".join(f"{k} {v}" for k, v in sorted(verdicts.items())), flush=True)
        for f in fails:
            print("   ", f, flush=True)
    return rows


def run_refine(n, count, levels, line_tension=0.0, max_grid=(128, 256), lam_max=0.5, verbose=False, start=0, cases=None):
    """The plane-wave patterns of the free-rim issue (1-3 oscillations across the disk, log λ
    amplitude to `lam_max`) on the disk from ``n × 2n`` with ``refine=True``: how each ends
    (resolved at 1e-6, a diagnosed rim instability, stalled, grid limit, not converged, an
    error), whether every unresolved result carries a diagnosis, and the silent failures."""
    bc = asj.Free(line_tension=line_tension)
    for level in levels:
        rng = np.random.default_rng(2026 + (level == "strong"))  # case i is the same whatever start and count
        lo, hi = (0.02, 0.6) if level == "mild" else (0.6, 0.9)
        tally, fails, times, grids = {}, [], [], []
        undiagnosed = silent = 0
        draws = [(float(rng.uniform(lo, hi)), float(rng.uniform(0.05, lam_max))) for _ in range(start + count)]
        if cases is not None:
            draws = _draws(level, max(cases) + 1)
        for i in (range(start, start + count) if cases is None else cases):
            seed = 5000 + 1000 * (level == "strong") + i
            mm, lam = draws[i]
            g = (lambda xi, seed=seed, mm=mm, lam=lam: plane_wave_disk_metric(asj.DiskGrid(*xi.shape), seed, mm, lam))
            t = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                try:
                    e = asj.equilibrium(asj.DiskGrid(n, 2 * n), g, bulk_modulus=2.0, throw=False, options=asj.DiskOptions(refine=True, max_grid=max_grid, boundary=bc))
                except Exception as err:  # noqa: BLE001 - tallied: a clear error is an allowed outcome
                    tally["error"] = tally.get("error", 0) + 1
                    fails.append((seed, round(mm, 3), type(err).__name__, str(err)[:120]))
                    continue
            times.append(time.perf_counter() - t)
            stop = e.refinement_stop
            if stop == "cannot converge" and e.diagnosis is not None and e.diagnosis.creased:
                stop = "diagnosed rim crease" if bool(e.converged) else "diagnosed no equilibrium (rim crosses itself)"
            if verbose:
                steps = " ".join(f"{nr}:{res:.0e}{'' if ok else '!'}" for nr, _, res, ok in e.refinement)
                print(f"    case {level} {i} seed {seed} max|μ| {mm:.2f} λ {lam:.2f}: {stop} [{steps}] "
                      f"{times[-1]:.0f} s", flush=True)
            tally[stop] = tally.get(stop, 0) + 1
            grids.append(e.w.grid.shape[0])
            if bool(e.converged) and not bool(e.resolved) and e.diagnosis is None:
                undiagnosed += 1
            if bool(e.converged) and not bool(jnp.all(jnp.isfinite(e.w.values))):
                silent += 1
            if bool(e.converged):
                # against the tolerance the solve met: its roundoff floor 10 eps n_r⁴ is 6e-7 at 128×256
                r = independent_force_residual(e.w.grid, e)
                if not r <= max(1e-8, 2 * float(e.residual_tol)):
                    silent += 1
                    fails.append((seed, round(mm, 3), "SILENT", f"independent residual {r:.1e}"))
        ok = sum(v for k, v in tally.items() if k == "resolved" or k.startswith("diagnosed"))
        count = len(cases) if cases is not None else count
        split = ", ".join(f"{k} {v}" for k, v in sorted(tally.items()))
        print(f"| disk {n}×{2 * n} refine | {level} | Γ = {line_tension:g} | {count} | {ok}/{count} "
              f"({100 * ok / max(count, 1):.0f}%) | {split} | {undiagnosed} | {silent} | "
              f"{np.median(times) if times else float('nan'):.1f} | {np.median(grids) if grids else 0:.0f} |",
              flush=True)
        for f in fails:
            print("   ", f, flush=True)


def run_tube_refine(n, count, levels, max_grid, start=0, verbose=False):
    """The tube's table with ``TubeOptions(refine=True)`` from ``TubeGrid(n, 2n)`` up to
    `max_grid`: the same metrics and draws as :func:`run` (case i is the same whatever `start`
    and `count`), each solved as a user would who asks for refinement; how each ended, the
    final grid, and the independent residual of every converged result on its own grid."""
    for level in levels:
        rng = np.random.default_rng(12345)
        lo, hi = (0.0, 0.6) if level == "mild" else (0.6, 0.9)
        draws = []
        for i in range(start + count):
            mm = float(rng.uniform(lo, hi)) if lo > 0 else float(rng.uniform(0.02, hi))
            draws.append((mm, float(rng.uniform(0.0, 0.3))))
        tally, fails, times, finals = {}, [], [], []
        converged = resolved = silent = 0
        for i in range(start, start + count):
            seed = 1000 * (level == "strong") + i
            mm, lam = draws[i]
            g = (lambda xi, seed=seed, mm=mm, lam=lam:
                 random_tube_metric(asj.tube.TubeGrid(*xi.shape), seed, mm, lam_amp=lam))
            t = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                try:
                    e = asj.equilibrium(asj.tube.TubeGrid(n, 2 * n), g, bulk_modulus=2.0, throw=False,
                                        options=asj.tube.TubeOptions(refine=True, max_grid=max_grid))
                except Exception as err:  # noqa: BLE001 - tallied: a clear error is an allowed outcome
                    tally["error"] = tally.get("error", 0) + 1
                    fails.append((seed, round(mm, 3), type(err).__name__, str(err)[:100]))
                    continue
            times.append(time.perf_counter() - t)
            tally[e.refinement_stop] = tally.get(e.refinement_stop, 0) + 1
            if bool(e.converged):
                converged += 1
                resolved += int(bool(e.resolved))
                finals.append(e.w.grid.n_s)
                r = independent_force_residual(e.w.grid, e)  # against the tolerance the solve met (10 eps n_s⁴)
                if not (bool(jnp.all(jnp.isfinite(e.w.values))) and r <= max(1e-8, 2 * float(e.residual_tol))):
                    silent += 1
                    fails.append((seed, round(mm, 3), "SILENT", f"independent residual {r:.1e}"))
            else:
                fails.append((seed, round(mm, 3), "not converged", str(e.refinement)))
            if verbose:
                steps = " ".join(f"{ns}:{res:.0e}{'' if ok else '!'}" for ns, _, res, ok in e.refinement)
                print(f"    case {level} {i} seed {seed} max|μ| {mm:.2f} λ {lam:.2f}: {e.refinement_stop} [{steps}] "
                      f"{times[-1]:.0f} s", flush=True)
        split = ", ".join(f"{k} {v}" for k, v in sorted(tally.items()))
        print(f"| tube {n}×{2 * n} refine to {max_grid[0]}×{max_grid[1]} | {level} | cases {start}-{start + count - 1} "
              f"| {converged}/{count} ({100 * converged / max(count, 1):.1f}%) | {resolved} | {split} | {silent} | "
              f"{np.median(times) if times else float('nan'):.1f} | "
              f"{np.median(finals) if finals else 0:.0f} |", flush=True)
        for f in fails:
            print("   ", f, flush=True)


def total_curvature(g, u, v, mask=None):
    """∫|K| dA of a metric sampled on a uniform mesh (``g[iv, iu]``, spacings of `u`, `v`): K by
    Brioschi's formula with second-order differences, two rows dropped at each edge."""
    g = np.asarray(g)
    E, F, G = g[..., 0, 0], g[..., 0, 1], g[..., 1, 1]
    du, dv = u[1] - u[0], v[1] - v[0]

    def d(f, axis):
        return np.gradient(f, du if axis == 1 else dv, axis=axis)

    Eu, Ev, Fu, Fv, Gu, Gv = d(E, 1), d(E, 0), d(F, 1), d(F, 0), d(G, 1), d(G, 0)
    Evv, Guu, Fuv = d(Ev, 0), d(Gu, 1), d(Fu, 0)
    m1 = np.stack([np.stack([-Evv / 2 + Fuv - Guu / 2, Eu / 2, Fu - Ev / 2], -1),
                   np.stack([Fv - Gu / 2, E, F], -1), np.stack([Gv / 2, F, G], -1)], -2)
    m2 = np.stack([np.stack([0 * E, Ev / 2, Gu / 2], -1), np.stack([Ev / 2, E, F], -1),
                   np.stack([Gu / 2, F, G], -1)], -2)
    det = E * G - F**2
    w = np.abs((np.linalg.det(m1) - np.linalg.det(m2)) / det**2) * np.sqrt(det) * du * dv
    w = w if mask is None else w * mask
    return float(w[2:-2, 2:-2].sum())


def run_total_curvature(count=30):
    """∫|K| dA of the strong draws (max|μ| in (0.6, 0.9], the `run` draws) of the disk's and the
    tube's generators: how much structure each puts into the tissue."""

    class Mesh:  # the generators read only these attributes
        pass

    rng = np.random.default_rng(12345)
    draws = [(1000 + i, float(rng.uniform(0.6, 0.9)), float(rng.uniform(0.0, 0.3))) for i in range(count)]
    u = np.linspace(-1, 1, 257)
    U, V = np.meshgrid(u, u)
    disk = Mesh()
    disk.xi = jnp.asarray(U + 1j * V)
    inside = np.abs(U + 1j * V) < 0.99
    t = np.linspace(0, 2 * np.pi, 193)
    T, S = np.meshgrid(t, t)
    tube = Mesh()
    tube.circumference = tube.length = 2 * np.pi
    tube.xi = jnp.asarray(T + 1j * S)
    gens = [("disk, `random_disk_metric` (degree ≤ 3)", lambda sd, m, l: total_curvature(
                random_disk_metric(disk, sd, m, lam_amp=l), u, u, inside)),
            ("disk, `plane_wave_disk_metric`", lambda sd, m, l: total_curvature(
                plane_wave_disk_metric(disk, sd, m, lam_amp=l), u, u, inside)),
            ("tube, `random_tube_metric` (≤ 3 modes around)", lambda sd, m, l: total_curvature(
                random_tube_metric(tube, sd, m, lam_amp=l), t, t)),
            ("tube, `polynomial_tube_metric` (1 mode around, degree ≤ 3 along)", lambda sd, m, l: total_curvature(
                polynomial_tube_metric(tube, sd, m, lam_amp=l), t, t))]
    print(f"| generator ({count} strong draws) | ∫\\|K\\| dA, median (10–90%) |")
    print("|---|---|")
    for name, f in gens:
        vals = np.array([f(*dr) for dr in draws])
        print(f"| {name} | {np.median(vals):.1f} ({np.percentile(vals, 10):.1f}–{np.percentile(vals, 90):.1f}) |",
              flush=True)


def run_tube_axial_ramps(n, amps=(0.1, 0.2, 0.3, 0.45, 0.6)):
    """Why the tube's free rims are compressed: axisymmetric patterns, ``log λ = a s`` (μ = 0) and
    ``μ = a s`` (λ = 1), ``s = 2ξ2/H - 1``, on ``TubeGrid(n, 2n)`` with free rims. Every ring of a
    tube shares one period P, so a pattern that varies along the axis leaves one rim compressed
    around and the other stretched. Prints, per amplitude, whether it converged, the estimate,
    |P|, each rim's hoop stress σ_tt/p (mean over the rim; uniform here) and smallest margin."""
    from activesolid_jax._rims.diagnosis import _moduli
    from activesolid_jax._core.stress import MaterialField
    from activesolid_jax.tube._diagnosis import rim_stats

    grid = make_grid("tube", n)
    s = 2 * grid.xi.imag / grid.length - 1
    print("| pattern | a | converged | estimate | abs(P)/C | rim 0: hoop σ_tt/p, margin | rim 1: hoop σ_tt/p, margin |")
    print("|---|---|---|---|---|---|---|")
    for kind in ("log λ = a s", "μ = a s"):
        for a in amps:
            mu, lam = (jnp.zeros_like(s) + 0j, jnp.exp(a * s)) if kind.startswith("log") else (a * s + 0j, jnp.ones_like(s))
            g = asj.metric_from_beltrami(mu, lam)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                e = asj.equilibrium(grid, g, bulk_modulus=2.0, throw=False)
            mat = MaterialField.from_arguments(grid, g, 1.0, 2.0)
            A = np.asarray(_moduli(e.w.jacobian(), mat.g, jnp.ones(grid.shape), mat.eos, jnp.asarray(mat.p0)))
            rims = []
            for r in (0, 1):
                hoop, _, _, margin = rim_stats(grid, e, A, r)
                rims.append(f"{float(np.mean(hoop)):+.3f}, {float(np.min(margin)):.3f}")
            print(f"| {kind} | {a} | {bool(e.converged)} | {float(e.resolution):.0e} | "
                  f"{abs(complex(e.w.period)) / grid.circumference:.4f} | {rims[0]} | {rims[1]} |", flush=True)


def run_tube_continuation(n, cases, ds0=0.25, ds_min=1 / 64):
    """Strong tube cases followed in the strength of their anisotropy, ``μ → sμ``,
    ``λ → λ^s`` (s from 0 to 1, each solve from the last converged one, the step halved on a
    failure down to `ds_min`): at each converged ``s`` the resolution estimate and, for both
    rims, the strongest hoop compression, the smallest Lopatinskii margin and the largest
    curvature × |P|/2π, and whether it crosses itself (:func:`activesolid_jax.tube._diagnosis.rim_stats`)."""
    from activesolid_jax._core.geometry import beltrami_coefficient, det2, metric_from_beltrami
    from activesolid_jax._core.stress import MaterialField
    from activesolid_jax._rims.diagnosis import _moduli
    from activesolid_jax.tube._diagnosis import rim_stats
    from activesolid_jax.tube._equilibrium import tube_equilibrium

    rng = np.random.default_rng(12345)
    draws = [(float(rng.uniform(0.6, 0.9)), float(rng.uniform(0.0, 0.3))) for _ in range(max(cases) + 1)]
    grid = asj.tube.TubeGrid(n, 2 * n)
    for i in cases:
        mm, lam = draws[i]
        g = random_tube_metric(grid, 1000 + i, mm, lam_amp=lam)
        mu = beltrami_coefficient(g)
        scale = det2(g) ** 0.25 / jnp.sqrt(1 - jnp.abs(mu) ** 2)
        s, ds, prev, last = 0.0, ds0, None, "reached s = 1"
        print(f"  case strong {i} seed {1000 + i} max|μ| {mm:.2f} λ {lam:.2f}", flush=True)
        while s < 1.0:
            t = min(1.0, s + ds)
            gs = metric_from_beltrami(t * mu, scale ** t)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                e = tube_equilibrium(grid, gs, B2, None, SolveControls(throw=False, fallback=False),
                                     initial=None if prev is None else prev.w)
            if bool(e.converged):
                mat = MaterialField.from_arguments(grid, gs, 1.0, 2.0)
                A = np.asarray(_moduli(e.w.jacobian(), mat.g, jnp.broadcast_to(mat.density, grid.shape), mat.eos, mat.p0))
                rows = []
                for r in (0, 1):  # both rims, whichever the diagnosis picks
                    hoop, curv, over, lop = rim_stats(grid, e, A, r)
                    rows.append(f"rim {r}: hoop {hoop.min():+.2f} margin {lop.min():.3f} curvature "
                                f"{np.abs(curv).max():.1f} overlap {bool(over)}")
                print(f"    s {t:.3f}: converged, estimate {float(e.resolution):.0e}; " + "; ".join(rows), flush=True)
                s, prev, ds = t, e, min(1.5 * ds, 0.5)
            else:
                print(f"    s {t:.3f}: not converged", flush=True)
                ds /= 2
                if ds < ds_min:
                    last = f"the branch ends at s = {s:.3f}"
                    break
        print(f"    {last}", flush=True)


def _draws(level, count):
    """The (max|μ|, log λ amplitude) draws of :func:`run_refine`'s cases 0..count-1."""
    lo, hi = (0.02, 0.6) if level == "mild" else (0.6, 0.9)
    rng = np.random.default_rng(2026 + (level == "strong"))
    return [(float(rng.uniform(lo, hi)), float(rng.uniform(0.05, 0.5))) for _ in range(count)]


def run_cable_threshold(n, count, levels, gammas, start=0, max_grid=(128, 256), cases=None):
    """The rim cable's threshold on the creasing cases of :func:`run_refine` (the same draws):
    each case is solved bare on ``n × 2n``; a diagnosed crease is re-solved with
    ``Free(line_tension=Γ)`` and ``refine=True`` for each Γ of `gammas` (descending; the
    ladder stops at the first Γ that does not resolve; the cases whose bare solve fails with a
    rim that crossed itself are included and marked "no equilibrium"). A Γ *resolves spectrally* when the
    refinement ends resolved at 1e-6 and the two-grid check agrees: the solution on the
    grid before the last, against the last at its nodes, differs by at most 10× that grid's
    estimate and by at most 1e-4. One line per case: the bare rim's hoop stress σ_tt/p,
    Lopatinskii margin, curvature, and per Γ the estimates and the two-grid error."""
    grid = asj.DiskGrid(n, 2 * n)
    summary = {gam: [0, 0] for gam in gammas}
    for level in levels:
        draws = _draws(level, start + count if cases is None else max(cases) + 1)
        for i in (range(start, start + count) if cases is None else cases):
            seed = 5000 + 1000 * (level == "strong") + i
            mm, lam = draws[i]

            def g(xi, seed=seed, mm=mm, lam=lam):
                return plane_wave_disk_metric(asj.DiskGrid(*xi.shape), seed, mm, lam)

            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                e0 = asj.equilibrium(grid, g, bulk_modulus=2.0, throw=False)
            d = e0.diagnosis
            if d is None or not d.creased:
                continue
            line = [f"case {level} {i} seed {seed} max|μ| {mm:.2f} λ {lam:.2f}: "
                    f"{'crease' if bool(e0.converged) else 'no equilibrium'} hoop {d.hoop_min:.2f} "
                    f"lop {d.lopatinskii_min:.3f} curv {d.curvature_max:.0f} overlap {bool(d.self_overlap)}"]
            t = time.perf_counter()
            for gam in gammas:
                bc = asj.Free(line_tension=gam)
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    try:
                        e = asj.equilibrium(grid, g, bulk_modulus=2.0, throw=False, options=asj.DiskOptions(refine=True, boundary=bc, max_grid=max_grid))
                    except Exception as err:  # noqa: BLE001 - recorded
                        line.append(f"Γ {gam:g}: {type(err).__name__}")
                        summary[gam][1] += 1
                        break
                    steps = e.refinement
                    two = float("nan")
                    if e.refinement_stop == "resolved" and len(steps) >= 2:
                        prev = asj.DiskGrid(steps[-2][0], steps[-2][1])
                        start_w = e.w.interpolate(prev.xi.ravel()).reshape(prev.shape)
                        ep = disk_equilibrium(prev, g, B2, asj.DiskOptions(boundary=bc), QUIET, initial=start_w)
                        if bool(ep.converged):
                            two = float(jnp.max(jnp.abs(ep.w.values - start_w)) / jnp.max(jnp.abs(e.w.values)))
                ok = (e.refinement_stop == "resolved" and (len(steps) < 2 or (two <= 10 * steps[-2][2]
                                                                                  and two <= 1e-4)))
                summary[gam][0] += int(ok)
                summary[gam][1] += 1
                est = " ".join(f"{nr}:{r:.0e}{'' if c else '!'}" for nr, _, r, c in steps)
                line.append(f"Γ {gam:g}: {'spectral' if ok else e.refinement_stop} [{est}] two-grid {two:.1e}")
                if not ok:
                    break
            print("    " + "; ".join(line) + f" ({time.perf_counter() - t:.0f} s)", flush=True)
    for gam, (ok, tried) in summary.items():
        print(f"| Γ = {gam:g} | creasing cases tried {tried} | resolved spectrally {ok} |", flush=True)


def run_cable_two_grid(n, levels, gammas, cases, kind="line_tension"):
    """The cheap form of :func:`run_cable_threshold` (one doubling): for each case of `cases`
    (indices of :func:`run_refine`'s draws; pass the creasing ones) and each Γ of `gammas`
    (ascending from the first that passes: the ladder descends while Γ passes and ascends
    while it fails), solve on ``n × 2n`` and, from that solution interpolated, on the doubled
    grid. Γ *converges spectrally* when the estimate falls by at least 10× on the doubling
    and the two-grid error (coarse against fine, at the coarse nodes, relative to max|w|)
    agrees with the coarse estimate within 10× either way. Prints per case the bare rim's
    hoop stress and the smallest Γ that passed. `kind` "bending": the ladder is over the
    cable's bending stiffness K (``Free(bending=K)``, no line tension) instead of Γ."""
    grid, fine = asj.DiskGrid(n, 2 * n), asj.DiskGrid(2 * n, 4 * n)
    gammas = sorted(gammas)
    passed = {gam: [0, 0] for gam in gammas}
    for level in levels:
        draws = _draws(level, max(cases) + 1)
        for i in cases:
            seed = 5000 + 1000 * (level == "strong") + i
            mm, lam = draws[i]
            gc, gf = plane_wave_disk_metric(grid, seed, mm, lam), plane_wave_disk_metric(fine, seed, mm, lam)
            t = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                e0 = asj.equilibrium(grid, gc, bulk_modulus=2.0, throw=False)
                d = e0.diagnosis
                hoop = float("nan") if d is None else d.hoop_min

                def check(gam):
                    bc = asj.Free(**{kind: gam})
                    ec = asj.equilibrium(grid, gc, bulk_modulus=2.0, throw=False, options=asj.DiskOptions(boundary=bc))
                    if not bool(ec.converged):
                        return False, "coarse not converged"
                    if bool(ec.resolved):
                        return True, f"resolved on {n}×{2 * n} ({float(ec.resolution):.0e})"
                    start_w = ec.w.interpolate(fine.xi.ravel()).reshape(fine.shape)
                    ef = disk_equilibrium(fine, gf, B2, asj.DiskOptions(boundary=bc), QUIET, initial=start_w)
                    if not bool(ef.converged):
                        return False, "fine not converged"
                    wf = ef.w.interpolate(grid.xi.ravel()).reshape(grid.shape)
                    two = float(jnp.max(jnp.abs(ec.w.values - wf)) / jnp.max(jnp.abs(ef.w.values)))
                    rc, rf = float(ec.resolution), float(ef.resolution)
                    ok = rf <= 0.1 * rc and 0.1 * rc <= two <= 10 * rc
                    return ok, f"{rc:.0e} -> {rf:.0e}, two-grid {two:.0e}"

                results, k = {}, gammas.index(0.05) if 0.05 in gammas else 0
                while 0 <= k < len(gammas) and gammas[k] not in results:
                    results[gammas[k]] = check(gammas[k])
                    k = k - 1 if results[gammas[k]][0] else k + 1
            for gam, (ok, _) in results.items():
                passed[gam][0] += int(ok)
                passed[gam][1] += 1
            good = [gam for gam, (ok, _) in results.items() if ok]
            gmin = min(good) if good else float("nan")
            print(f"    case {level} {i} seed {seed} max|μ| {mm:.2f}: bare "
                  f"{'converged' if bool(e0.converged) else 'no equilibrium'}, hoop {hoop:.2f}; smallest Γ that "
                  f"passed {gmin:g}; " + "; ".join(f"Γ {gam:g}: {'ok' if ok else 'FAIL'} ({why})"
                                                  for gam, (ok, why) in sorted(results.items()))
                  + f" ({time.perf_counter() - t:.0f} s)", flush=True)
    for gam, (ok, tried) in passed.items():
        print(f"| Γ = {gam:g} | tried {tried} | converged spectrally {ok} |", flush=True)


def run_verdict_check(n, count, levels, start=0, max_grid=(128, 256)):
    """Are the crease verdicts right? For each case of :func:`run_refine` whose bare ``n × 2n``
    solve converges with a crease verdict, solve on the doubled grids anyway (each from the
    interpolated coarser solution, ignoring the verdict) up to `max_grid`. A verdict is
    *false* when the estimate then falls below 1e-6, or falls by more than 10× on every
    doubling (a spectrally converging solution). One line per case."""
    false = checked = 0
    for level in levels:
        draws = _draws(level, start + count)
        for i in range(start, start + count):
            seed = 5000 + 1000 * (level == "strong") + i
            mm, lam = draws[i]
            grid = asj.DiskGrid(n, 2 * n)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                e = asj.equilibrium(grid, plane_wave_disk_metric(grid, seed, mm, lam), bulk_modulus=2.0, throw=False)
                d = e.diagnosis
                if not bool(e.converged) or d is None or not d.creased:
                    continue
                t = time.perf_counter()
                ests = [float(e.resolution)]
                while 2 * grid.n_r <= max_grid[0]:
                    fine = asj.DiskGrid(2 * grid.n_r, 2 * grid.n_theta)
                    start_w = e.w.interpolate(fine.xi.ravel()).reshape(fine.shape)
                    e = disk_equilibrium(fine, plane_wave_disk_metric(fine, seed, mm, lam), B2, None, QUIET,
                                         initial=start_w)
                    grid = fine
                    ests.append(float(e.resolution) if bool(e.converged) else float("nan"))
                    if not bool(e.converged):
                        break
            falls = all(b < a / 10 for a, b in zip(ests, ests[1:]))
            wrong = (np.isfinite(ests[-1]) and ests[-1] <= 1e-6) or (len(ests) > 1 and falls)
            checked += 1
            false += int(wrong)
            why = "overlap" if bool(d.self_overlap) else f"lop {d.lopatinskii_min:.3f} curv {d.curvature_max:.0f}"
            print(f"    case {level} {i} seed {seed} max|μ| {mm:.2f}: verdict ({why}, hoop {d.hoop_min:.2f}) "
                  f"estimates {' '.join(f'{x:.0e}' for x in ests)}: {'FALSE' if wrong else 'confirmed'} "
                  f"({time.perf_counter() - t:.0f} s)", flush=True)
    print(f"| crease verdicts checked | {checked} | false | {false} |", flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--grid", choices=["torus", "disk", "tube"], default="torus")
    ap.add_argument("--n", type=int, default=64)
    ap.add_argument("--count", type=int, default=200)
    ap.add_argument("--levels", default="mild,strong")
    ap.add_argument("--two-grid", action="store_true")
    ap.add_argument("--two-grid-count", type=int, default=None,
                    help="run the two-grid check on the first N metrics of each level only")
    ap.add_argument("--pattern", choices=["polynomial", "plane-wave"], default="polynomial",
                    help="plane-wave: the free-rim patterns (disk, refine=True)")
    ap.add_argument("--line-tension", type=float, default=0.0)
    ap.add_argument("--max-grid", type=int, default=128, help="largest n_r of the refinement")
    ap.add_argument("--continuation", default="", help="tube: strong case indices (e.g. 7,8,34) followed in the "
                    "strength of their anisotropy, with the rims' hoop stress, margin and curvature")
    ap.add_argument("--rims", choices=["free", "clamped"], default="free",
                    help="tube: free rims (the default) or both rims clamped to rings at C and H")
    ap.add_argument("--total-curvature", action="store_true",
                    help="∫|K| dA of the strong draws of the disk's and the tube's generators")
    ap.add_argument("--axial-ramps", action="store_true",
                    help="tube: the hoop stress of both free rims under axisymmetric ramps of log λ and μ")
    ap.add_argument("--tube-pattern", choices=["modes", "polynomial"], default="modes",
                    help="tube: random_tube_metric (<= 3 modes around, 2 waves along) or polynomial_tube_metric "
                         "(the disk's low-degree class: one mode around, degree <= 3 along)")
    ap.add_argument("--refine", action="store_true", help="tube: TubeOptions(refine=True) up to --max-grid")
    ap.add_argument("--start", type=int, default=0, help="plane-wave, tube --refine: first case index (to split a "
                    "table over runs)")
    ap.add_argument("--verbose", action="store_true", help="one line per case")
    ap.add_argument("--cases", default=None, help="plane-wave: only these case indices (comma-separated)")
    ap.add_argument("--rim-bending", type=float, default=0.0, help="the table with free rims that carry a bending "
                    "cable Free(bending=K) (disk, tube)")
    ap.add_argument("--bending", action="store_true", help="--cable-two-grid: the ladder is over the cable's bending "
                    "stiffness K (Free(bending=K)) instead of its line tension")
    ap.add_argument("--cable-two-grid", default=None,
                    help="plane-wave: the cable threshold with one doubling on the --cases, a list of Γ "
                         "(e.g. 0.02,0.05,0.1)")
    ap.add_argument("--check-verdicts", action="store_true",
                    help="plane-wave: re-solve the crease verdicts on finer grids anyway (are they right?)")
    ap.add_argument("--cable-threshold", default=None,
                    help="plane-wave: the rim cable's threshold on the creasing cases, a descending list of Γ "
                         "(e.g. 0.1,0.05,0.02)")
    a = ap.parse_args()
    global TUBE_PATTERN
    TUBE_PATTERN = a.tube_pattern
    cases = None if a.cases is None else [int(x) for x in a.cases.split(",")]
    if a.pattern == "plane-wave" and a.cable_two_grid:
        t0 = time.perf_counter()
        run_cable_two_grid(a.n, a.levels.split(","), [float(x) for x in a.cable_two_grid.split(",")], cases,
                           "bending" if a.bending else "line_tension")
        print(f"total wall time {time.perf_counter() - t0:.0f} s", flush=True)
        return
    if a.pattern == "plane-wave" and a.check_verdicts:
        t0 = time.perf_counter()
        run_verdict_check(a.n, a.count, a.levels.split(","), a.start, (a.max_grid, 2 * a.max_grid))
        print(f"total wall time {time.perf_counter() - t0:.0f} s", flush=True)
        return
    if a.pattern == "plane-wave" and a.cable_threshold:
        t0 = time.perf_counter()
        run_cable_threshold(a.n, a.count, a.levels.split(","), [float(x) for x in a.cable_threshold.split(",")],
                            a.start, (a.max_grid, 2 * a.max_grid), cases)
        print(f"total wall time {time.perf_counter() - t0:.0f} s", flush=True)
        return
    if a.total_curvature:
        run_total_curvature()
        return
    if a.grid == "tube" and a.axial_ramps:
        run_tube_axial_ramps(a.n)
        return
    if a.grid == "tube" and a.continuation:
        run_tube_continuation(a.n, [int(c) for c in a.continuation.split(",")])
        return
    if a.grid == "tube" and a.refine:
        t0 = time.perf_counter()
        print("| grid | level | cases | converged | resolved | how they ended | silent failures | median wall [s] "
              "| median final n_s |")
        print("|---|---|---|---|---|---|---|---|---|")
        run_tube_refine(a.n, a.count, a.levels.split(","), (a.max_grid, 2 * a.max_grid), a.start, a.verbose)
        print(f"total wall time {time.perf_counter() - t0:.0f} s", flush=True)
        return
    if a.pattern == "plane-wave":
        print("| grid | level | rim | metrics | resolved or diagnosed crease | how they ended | unresolved without "
              "diagnosis | silent failures | median wall [s] | median final n_r |")
        print("|---|---|---|---|---|---|---|---|---|---|")
        t0 = time.perf_counter()
        run_refine(a.n, a.count, a.levels.split(","), a.line_tension, (a.max_grid, 2 * a.max_grid),
                   verbose=a.verbose, start=a.start, cases=cases)
        print(f"total wall time {time.perf_counter() - t0:.0f} s", flush=True)
        return
    print("| grid | level | metrics | isothermal map | equilibrium converged | via fallback | silent failures | "
          "resolved agrees with two-grid | median warm solve, no fallback [s] | median, all converged [s] |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    t0 = time.perf_counter()
    if a.rims != "free" and a.grid != "tube":
        ap.error("--rims clamped applies to --grid tube")
    run(a.grid, a.n, a.count, a.two_grid, a.levels.split(","), a.two_grid_count, a.verbose, a.start, a.rims,
        a.rim_bending)
    print(f"total wall time {time.perf_counter() - t0:.0f} s", flush=True)


if __name__ == "__main__":
    main()
