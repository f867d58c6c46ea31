"""Probes of the free rim's strong creases (issue 23), the figures in RESULTS.md "The free rim
(issue 23, session 14)": a continuation in the tension pattern's amplitude with a rim cable, and
a rim cable with a bending stiffness (not in the package: its force is patched into the cable's
here, from autodiff of the quadrature of ½K∮κ² ds).

    python benchmarks/probe_rim.py --case 9 --gamma 0.1 --steps 5 --grids 3
    python benchmarks/probe_rim.py --case 9 --gamma 0.05 --bending 1e-3 --steps 3 --grids 2
"""

import argparse
import sys
import time
import warnings
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import activesolid_jax as asj  # noqa: E402
import activesolid_jax.disk._equilibrium as eqm  # noqa: E402
from activesolid_jax._core.tolerances import SolveControls  # noqa: E402
from activesolid_jax.disk import _cable_force as eqm_cable_force
from bench_robust import _draws  # noqa: E402
from helpers import plane_wave_disk_metric  # noqa: E402


def patch_bending(K):
    """Add ½K∮κ² ds to the rim cable's energy and its variation to the cable's force."""
    force0, energy0 = eqm_cable_force.cable_force, eqm_cable_force.cable_energy

    def bend(grid, w_b):
        z = w_b[:, 0] + 1j * w_b[:, 1]
        zt = eqm_cable_force._rim_theta_derivative(grid, z)
        ztt = eqm_cable_force._rim_theta_derivative(grid, zt)
        return (2 * np.pi / z.shape[0]) * jnp.sum(0.5 * K * jnp.imag(jnp.conj(zt) * ztt) ** 2 / jnp.abs(zt) ** 5)

    eqm_cable_force.cable_force = lambda grid, w_b, gam: force0(grid, w_b, gam) - jax.grad(lambda w: bend(grid, w))(w_b) / (
        2 * np.pi / w_b.shape[0])
    eqm_cable_force.cable_energy = lambda grid, w_b, gam: energy0(grid, w_b, gam) + bend(grid, w_b)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--level", default="strong")
    ap.add_argument("--case", type=int, default=9)
    ap.add_argument("--gamma", type=float, default=0.1)
    ap.add_argument("--bending", type=float, default=0.0)
    ap.add_argument("--steps", type=int, default=5, help="continuation steps in the amplitude")
    ap.add_argument("--grids", type=int, default=2, help="grids from 32×64, doubling")
    a = ap.parse_args()
    if a.bending:
        patch_bending(a.bending)
    seed = 5000 + 1000 * (a.level == "strong") + a.case
    mm, lam = _draws(a.level, a.case + 1)[a.case]
    bc = asj.Free(line_tension=a.gamma)
    warnings.simplefilter("ignore")
    t0 = time.perf_counter()
    grid, w = asj.DiskGrid(32, 64), None
    for s in np.linspace(1.0 / a.steps, 1.0, a.steps):
        e = eqm.disk_equilibrium(grid, plane_wave_disk_metric(grid, seed, s * mm, s * lam),
                                 asj.Material(bulk_modulus=2.0), asj.DiskOptions(boundary=bc),
                                 SolveControls(throw=False), initial=w)
        print(f"  s {s:.2f}: converged {bool(e.converged)}, estimate {float(e.resolution):.1e}", flush=True)
        if not bool(e.converged):
            print(f"case {a.level} {a.case} (max|μ| {mm:.2f}): the continuation fails at s = {s:.2f}")
            return
        w = e.w.values
    prev = e
    for k in range(a.grids):
        d = prev.diagnosis
        curv = "-" if d is None else f"{float(d.curvature_max):.0f}"
        print(f"  {prev.w.grid.n_r}×{prev.w.grid.n_theta}: estimate {float(prev.resolution):.1e}, curvature × radius "
              f"{curv} ({time.perf_counter() - t0:.0f} s)", flush=True)
        if k == a.grids - 1:
            break
        fine = asj.DiskGrid(2 * prev.w.grid.n_r, 2 * prev.w.grid.n_theta)
        start = prev.w.interpolate(fine.xi.ravel()).reshape(fine.shape)
        ef = eqm.disk_equilibrium(fine, plane_wave_disk_metric(fine, seed, mm, lam), asj.Material(bulk_modulus=2.0),
                                  asj.DiskOptions(boundary=bc), SolveControls(throw=False), initial=start)
        if not bool(ef.converged):
            print(f"  {fine.n_r}×{fine.n_theta}: not converged")
            break
        g0 = prev.w.grid
        wf = ef.w.interpolate(g0.xi.ravel()).reshape(g0.shape)
        two = float(jnp.max(jnp.abs(prev.w.values - wf)) / jnp.max(jnp.abs(ef.w.values)))
        print(f"  two-grid {g0.n_r}→{fine.n_r}: {two:.1e}", flush=True)
        prev = ef


if __name__ == "__main__":
    main()
