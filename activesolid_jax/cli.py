"""The ``activesolid`` command line (the edge of the package; physics never imports it).

Subcommands: ``demo`` (convergent extension of a disk tissue with and without T1s;
``--statics`` for the free curved disk statics example), ``plot`` (re-plot a saved
result) and ``info``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time


def _enable_x64():
    import jax

    jax.config.update("jax_enable_x64", True)


def _demo(args) -> int:
    if args.statics:
        return _demo_statics(args)
    return _demo_convergent_extension(args)


def _prepare_out(args):
    out = os.path.abspath(args.out)
    if os.path.exists(os.path.join(out, "summary.json")) and not args.force:
        print(f"error: {out} already holds a result; pass --force to overwrite", file=sys.stderr)
        return None
    os.makedirs(out, exist_ok=True)
    return out


def _write_summary(out, summary):
    with open(os.path.join(out, "summary.json.tmp"), "w") as f:
        json.dump(summary, f, indent=2)
    os.replace(os.path.join(out, "summary.json.tmp"), os.path.join(out, "summary.json"))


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
        runs[name] = asj.simulate(grid, g0, a0, model=model, ts=ts, progress=True)
        asj.save_trajectory(os.path.join(out, f"trajectory_{name}.npz"), runs[name])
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
               "seconds": elapsed}
    _write_summary(out, summary)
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
    zeta = jnp.stack([xi.real, xi.imag], -1)
    g_cap = jnp.eye(2) + zeta[..., :, None] * zeta[..., None, :] / (R**2 - jnp.abs(xi) ** 2)[..., None, None]
    band = 0.3 * jnp.exp(-((xi.imag / 0.6) ** 2))
    S = jnp.stack([jnp.sqrt(1 + band), jnp.sqrt(1 - band)], -1)
    g = S[..., :, None] * g_cap * S[..., None, :]
    print(f"[1/3] natural isothermal coordinates on a {nr}x{nt} disk grid ...", flush=True)
    z = asj.isothermal_coordinates(grid, g)
    print(f"      Beltrami residual {float(z.residual):.1e}", flush=True)
    print("[2/3] nonlinear force balance (B = 2, free boundary) ...", flush=True)
    eq = asj.equilibrium(grid, g, bulk_modulus=2.0)
    print(f"      {int(eq.num_steps)} Newton steps, force residual {float(eq.residual):.1e}, "
          f"traction residual {float(eq.boundary_residual):.1e}", flush=True)
    aspect = asj.shape_aspect_ratio(np.asarray(eq.w.boundary_curve(256)))
    print("[3/3] writing figure and arrays ...", flush=True)
    png = os.path.join(out, "statics.png")
    plot_disk_statics(z.values, eq.w.values, eq.pressure, eq.total_stress, png)
    fd, tmp = tempfile.mkstemp(dir=out, suffix=".npz")
    os.close(fd)
    np.savez(tmp, z=np.asarray(z.values), w=np.asarray(eq.w.values), pressure=np.asarray(eq.pressure),
             total_stress=np.asarray(eq.total_stress), g=np.asarray(g), xi=np.asarray(xi))
    os.replace(tmp, os.path.join(out, "statics.npz"))
    elapsed = time.perf_counter() - t0
    summary = {"grid": [nr, nt], "aspect_ratio": aspect, "force_residual": float(eq.residual),
               "traction_residual": float(eq.boundary_residual), "newton_steps": int(eq.num_steps),
               "seconds": elapsed}
    _write_summary(out, summary)
    print(f"done in {elapsed:.1f} s: final shape aspect ratio {aspect:.4f}; wrote {png}")
    return 0


def _plot(args) -> int:
    """Re-plot a saved trajectory (``trajectory_*.npz``) or a demo directory."""
    _enable_x64()
    import activesolid_jax as asj
    from activesolid_jax.plotting import animate_boundary, plot_convergent_extension

    src = os.path.abspath(args.result)
    if os.path.isdir(src):
        files = [os.path.join(src, f"trajectory_{k}.npz") for k in ("t1", "no_t1")]
    else:
        files = [src]
    missing = [f for f in files if not os.path.exists(f)]
    if missing:
        print(f"error: no saved trajectory at {missing[0]} (give a trajectory .npz or a demo output "
              "directory)", file=sys.stderr)
        return 2
    trajs = [asj.load_trajectory(f) for f in files]
    if not isinstance(trajs[0].grid, asj.DiskGrid):
        print("error: `plot` draws disk trajectories; this one lives on a torus", file=sys.stderr)
        return 2
    out = os.path.abspath(args.out) if args.out else (src if os.path.isdir(src) else os.path.dirname(src))
    os.makedirs(out, exist_ok=True)
    png = os.path.join(out, "replot.png")
    plot_convergent_extension(trajs[0], trajs[-1], png,
                              labels=("with T1s", "without T1s") if len(trajs) == 2 else ("run", "run"))
    gif = os.path.join(out, "replot.gif")
    animate_boundary(trajs[0], gif)
    print(f"wrote {png} and {gif}")
    return 0


def _info(args) -> int:
    import jax

    import activesolid_jax as asj

    print(f"activesolid_jax {asj.__version__}")
    print(f"jax {jax.__version__}; devices: {jax.devices()}; x64 enabled: {jax.config.jax_enable_x64}")
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="activesolid", description="Active-solid statics with JAX")
    sub = parser.add_subparsers(dest="command", required=True)
    d = sub.add_parser("demo", help="run the built-in demo (convergent extension with/without T1s)")
    d.add_argument("--out", default="activesolid-demo", help="output directory")
    d.add_argument("--quick", action="store_true", help="small grid (16x32 instead of 24x48)")
    d.add_argument("--force", action="store_true", help="overwrite an existing result")
    d.add_argument("--statics", action="store_true", help="the statics demo instead (free curved disk)")
    d.set_defaults(func=_demo)
    pl = sub.add_parser("plot", help="re-plot a saved trajectory (.npz) or a demo output directory")
    pl.add_argument("result", help="trajectory_*.npz written by save_trajectory, or a demo directory")
    pl.add_argument("--out", default=None, help="where to write replot.png / replot.gif (default: beside it)")
    pl.set_defaults(func=_plot)
    i = sub.add_parser("info", help="version, JAX devices and precision")
    i.set_defaults(func=_info)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
