"""``activesolid demo``: convergent extension of a disk tissue with and without T1s; ``--statics``."""

from __future__ import annotations

import os
import time


from .._results.atomic import atomic_path
from ._common import _enable_x64, _prepare_out, _write_json


def _demo(args) -> int:
    if args.statics:
        return _demo_statics(args)
    return _demo_convergent_extension(args)


def _demo_convergent_extension(args) -> int:
    """Convergent extension of a disk tissue with and without T1s (the default demo)."""
    _enable_x64()
    import numpy as np

    import activesolid_jax as asj
    from activesolid_jax.plotting import animate_boundary, plot_convergent_extension

    out = _prepare_out(args)
    if out is None:
        return 2
    nr, nt = (16, 32) if args.quick else (20, 40)
    t_end = 1.5 if args.quick else 3.0
    ts = np.linspace(0.0, t_end, 4 if args.quick else 7)
    grid = asj.DiskGrid(nr, nt)
    t0 = time.perf_counter()
    runs = {}
    for k, (name, gamma) in enumerate((("t1", 1.0), ("no_t1", 0.0))):
        print(f"[{k + 1}/3] convergent extension on a {nr}x{nt} disk, gamma_T1 = {gamma} ...", flush=True)
        g0, a0, model = asj.convergent_extension(grid, rate=0.5, gamma_t1=gamma)
        runs[name] = asj.simulate(grid, g0, a0, model=model, ts=ts, progress="bar")
        asj.save_trajectory(os.path.join(out, f"trajectory_{name}.npz"), runs[name])
        asj.save_trajectory_netcdf(os.path.join(out, f"trajectory_{name}.nc"), runs[name])
    print("[3/3] writing figures ...", flush=True)
    png = os.path.join(out, "convergent_extension.png")
    plot_convergent_extension(runs["t1"], runs["no_t1"], png)
    gif = os.path.join(out, "convergent_extension.gif")
    animate_boundary(runs["t1"], gif)
    elapsed = time.perf_counter() - t0
    aspect = asj.shape_aspect_ratio(np.asarray(runs["t1"].w[-1][0]))
    mu_t1 = float(np.max(np.abs(np.asarray(runs["t1"].mu_zeta_z[-1]))))
    mu_no = float(np.max(np.abs(np.asarray(runs["no_t1"].mu_zeta_z[-1]))))
    summary = {"grid": [nr, nt], "t_end": t_end, "aspect_ratio": aspect, "tension_anisotropy_with_t1": mu_t1,
               "tension_anisotropy_without_t1": mu_no, "steps": [int(x) for x in np.asarray(runs["t1"].num_steps)],
               "seconds": elapsed,
               "worst_resolution": max(float(r.worst_resolution) for r in runs.values())}
    _write_json(out, "summary.json", summary)
    print(f"done in {elapsed:.1f} s: final shape aspect ratio {aspect:.3f}; max tension anisotropy "
          f"{mu_t1:.3f} with T1s, {mu_no:.3f} without; wrote {png}, {gif}")
    return 0


def _demo_statics(args) -> int:
    _enable_x64()
    import jax.numpy as jnp
    import numpy as np

    import activesolid_jax as asj
    from activesolid_jax.plotting import plot_disk_statics

    out = _prepare_out(args)
    if out is None:
        return 2
    nr, nt = (16, 32) if args.quick else (24, 48)
    t0 = time.perf_counter()
    grid = asj.DiskGrid(nr, nt)
    xi = grid.xi
    # a curved tension manifold (spherical cap, K = 1/R²) with an anisotropic band along ξ1,
    # as in a germband: tension anisotropy s(ξ) = 0.3 exp(-(ξ2/0.6)²)
    R = 1.6

    def metric(xi):
        zeta = jnp.stack([xi.real, xi.imag], -1)
        g_cap = jnp.eye(2) + zeta[..., :, None] * zeta[..., None, :] / (R**2 - jnp.abs(xi) ** 2)[..., None, None]
        band = 0.3 * jnp.exp(-((xi.imag / 0.6) ** 2))
        S = jnp.stack([jnp.sqrt(1 + band), jnp.sqrt(1 - band)], -1)
        return S[..., :, None] * g_cap * S[..., None, :]

    g = metric(xi)
    print(f"[1/3] natural isothermal coordinates on a {nr}x{nt} disk grid ...", flush=True)
    z = asj.isothermal_coordinates(grid, g)
    print(f"      Beltrami residual {float(z.residual):.1e}", flush=True)
    print("[2/3] nonlinear force balance (B = 2, free boundary; refined until resolved) ...", flush=True)
    eq = asj.equilibrium(grid, metric, asj.Material(bulk_modulus=2.0), options=asj.DiskOptions(refine=True, max_grid=(4 * nr, 4 * nt)))
    for n_r, n_t, est, _ in eq.refinement:
        print(f"      {n_r}x{n_t} grid: resolution estimate {est:.1e}", flush=True)
    print(f"      {int(eq.num_steps)} Newton steps, force residual {float(eq.residual):.1e}, "
          f"traction residual {float(eq.boundary_residual):.1e} ({eq.refinement_stop})", flush=True)
    if eq.w.grid.shape != grid.shape:  # refined: the reference map on the final grid too
        grid = eq.w.grid
        xi, g = grid.xi, metric(grid.xi)
        z = asj.isothermal_coordinates(grid, g)
        nr, nt = grid.shape
    aspect = asj.shape_aspect_ratio(np.asarray(eq.w.boundary_curve(256)))
    print("[3/3] writing figure and arrays ...", flush=True)
    png = os.path.join(out, "statics.png")
    plot_disk_statics(z.values, eq.w.values, eq.pressure, eq.total_stress, png)
    with atomic_path(os.path.join(out, "statics.npz"), ".npz") as tmp:
        np.savez(tmp, z=np.asarray(z.values), w=np.asarray(eq.w.values), pressure=np.asarray(eq.pressure),
                 total_stress=np.asarray(eq.total_stress), g=np.asarray(g), xi=np.asarray(xi))
    elapsed = time.perf_counter() - t0
    summary = {"grid": [nr, nt], "aspect_ratio": aspect, "force_residual": float(eq.residual),
               "traction_residual": float(eq.boundary_residual), "newton_steps": int(eq.num_steps),
               "seconds": elapsed}
    _write_json(out, "summary.json", summary)
    print(f"done in {elapsed:.1f} s: final shape aspect ratio {aspect:.4f}; wrote {png}")
    return 0
