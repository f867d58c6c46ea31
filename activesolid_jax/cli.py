"""The ``activesolid`` command line (the edge of the package; physics never imports it).

Subcommands: ``demo`` (the richest statics example until the dynamics land) and
``info``.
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
    _enable_x64()
    import jax.numpy as jnp
    import numpy as np

    import activesolid_jax as asj
    from activesolid_jax.plotting import plot_statics

    out = os.path.abspath(args.out)
    if os.path.exists(os.path.join(out, "summary.json")) and not args.force:
        print(f"error: {out} already holds a result; pass --force to overwrite", file=sys.stderr)
        return 2
    os.makedirs(out, exist_ok=True)
    n = 32 if args.quick else 64
    t0 = time.perf_counter()
    grid = asj.PeriodicGrid(n)
    X, Y = grid.xi.real, grid.xi.imag
    # curved, anisotropic tension metric: a smooth shear field times a curved conformal factor
    mu = 0.35 * jnp.exp(1j * jnp.sin(X)) * (1 + 0.3 * jnp.cos(Y))
    lam = jnp.exp(0.15 * jnp.cos(X) * jnp.sin(Y))
    g = asj.metric_from_beltrami(mu, lam)
    print(f"[1/3] isothermal coordinates on a {n}x{n} torus ...", flush=True)
    z = asj.isothermal_coordinates(grid, g)
    print(f"      converged in {int(z.num_steps)} steps, residual {float(z.residual):.1e}", flush=True)
    print("[2/3] nonlinear force balance (B = 2, free periods) ...", flush=True)
    eq = asj.equilibrium(grid, g, bulk_modulus=2.0)
    print(f"      {int(eq.num_steps)} Newton steps, force residual {float(eq.residual):.1e}", flush=True)
    F = np.asarray(eq.w.affine_matrix)
    sv = np.linalg.svd(F, compute_uv=False)
    aspect = float(sv[0] / sv[1])
    print("[3/3] writing figure and arrays ...", flush=True)
    png = os.path.join(out, "statics.png")
    plot_statics(z.values, eq.w.values, eq.pressure, eq.total_stress, png)
    fd, tmp = tempfile.mkstemp(dir=out, suffix=".npz")
    os.close(fd)
    np.savez(tmp, z=np.asarray(z.values), w=np.asarray(eq.w.values), pressure=np.asarray(eq.pressure),
             total_stress=np.asarray(eq.total_stress), g=np.asarray(g))
    os.replace(tmp, os.path.join(out, "statics.npz"))
    elapsed = time.perf_counter() - t0
    summary = {"n": n, "cell_aspect_ratio": aspect, "force_residual": float(eq.residual),
               "beltrami_steps": int(z.num_steps), "newton_steps": int(eq.num_steps), "seconds": elapsed}
    with open(os.path.join(out, "summary.json.tmp"), "w") as f:
        json.dump(summary, f, indent=2)
    os.replace(os.path.join(out, "summary.json.tmp"), os.path.join(out, "summary.json"))
    print(f"done in {elapsed:.1f} s: periodic cell aspect ratio {aspect:.4f}; wrote {png}")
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
    d = sub.add_parser("demo", help="run the built-in statics demo and write a figure")
    d.add_argument("--out", default="activesolid-demo", help="output directory")
    d.add_argument("--quick", action="store_true", help="small grid (32x32)")
    d.add_argument("--force", action="store_true", help="overwrite an existing result")
    d.set_defaults(func=_demo)
    i = sub.add_parser("info", help="version, JAX devices and precision")
    i.set_defaults(func=_info)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
