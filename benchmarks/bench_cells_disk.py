"""Cells on the disk against the continuum (issue "Cells and continuum"): the centroid error
of the cell equilibrium against the continuum map at the cell labels, for a free and a
clamped rim, as the cell number grows, with the measured order; and the cost of the cell
solve against the continuum disk solve of the same run.

    python benchmarks/bench_cells_disk.py --cells 100,400,1600,6400,10000 --rim free,clamped

The metric has a conformal factor and a shear that vary across the disk (curvature and a
density gradient): ``λ = exp(0.2 x + 0.1 sin 2y)``, ``μ = 0.15 e^{iy/2}``; ``B = 2``. The
error is the largest distance between a cell's centroid and the continuum ``w(ξ_i)``, over
the tissue's diameter (free rim: after the least-squares rigid alignment, since the two fix
the rigid motions differently). The smooth part of the error is its fit by polynomials of
degree 6 in the labels (:func:`smooth_part`), the part that a continuum describes.
"""

import argparse
import time

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import activesolid_jax as asj  # noqa: E402
from activesolid_jax import cells  # noqa: E402
from activesolid_jax.disk import DiskGrid  # noqa: E402


def metric(xi):
    x, y = jnp.real(xi), jnp.imag(xi)
    lam = jnp.exp(0.2 * x + 0.1 * jnp.sin(2 * y))
    mu = 0.15 * jnp.exp(0.5j * y)
    return asj.metric_from_beltrami(mu, lam)


def rigid_align(a, b):
    """``a`` rotated and translated onto ``b`` (least squares)."""
    ac, bc = a - a.mean(0), b - b.mean(0)
    U, _, Vt = np.linalg.svd(ac.T @ bc)
    R = U @ Vt
    if np.linalg.det(R) < 0:
        U[:, -1] *= -1
        R = U @ Vt
    return ac @ R + b.mean(0)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cells", default="100,400,1600")
    ap.add_argument("--rim", default="free,clamped")
    ap.add_argument("--grid", default="16,32")
    args = ap.parse_args()
    n_r, n_t = (int(x) for x in args.grid.split(","))
    grid = DiskGrid(n_r, n_t)
    g = metric(grid.xi)
    for rim in args.rim.split(","):
        rows = []
        for n in (int(x) for x in args.cells.split(",")):
            t0 = time.perf_counter()
            tis = cells.Tissue.from_metric(grid, g, n_cells=n)
            t_build = time.perf_counter() - t0
            t0 = time.perf_counter()
            eq = cells.equilibrium(tis, bulk_modulus=2.0, rim=rim)
            t_total = time.perf_counter() - t0
            cont = eq.continuum
            t0 = time.perf_counter()
            asj.equilibrium(grid, g, density=tis.density, bulk_modulus=2.0, options=asj.DiskOptions(boundary=_boundary(tis, rim)))
            t_cont = time.perf_counter() - t0  # warm: the same program as inside cells.equilibrium
            lab = np.asarray(tis.tiling.labels)
            w = np.asarray(cont.w.interpolate(jnp.asarray(lab[:, 0] + 1j * lab[:, 1])))
            w = np.stack([w.real, w.imag], -1)
            c = np.asarray(eq.centroids)
            if rim == "free":
                c = rigid_align(c, w)
            outline = np.asarray(cont.w.boundary_curve(512))
            diam = np.max(np.abs(outline[:, None] - outline[None, :]))
            err = np.linalg.norm(c - w, axis=1)
            sm = np.linalg.norm(smooth_part(lab, c - w), axis=1)
            rows.append((tis.n_cells, err.max() / diam, np.sqrt(np.mean(err ** 2)) / diam, t_total, t_cont,
                         eq.cells.steps, float(eq.cells.force), t_build, float(cont.resolution),
                         sm.max() / diam, np.sqrt(np.mean(sm ** 2)) / diam))
            print(f"{rim}: {tis.n_cells} cells: max error {err.max() / diam:.3e} of the diameter, rms "
                  f"{np.sqrt(np.mean(err ** 2)) / diam:.3e} (smooth part: max {sm.max() / diam:.3e}, rms "
                  f"{np.sqrt(np.mean(sm ** 2)) / diam:.3e}); cells.equilibrium {t_total:.1f} s (first call, with "
                  f"its continuum solve), warm continuum {t_cont:.2f} s, steps {tuple(int(s) for s in eq.cells.steps)}"
                  f", force {float(eq.cells.force):.1e}, {len(eq.t1_events)} T1s; tiling {t_build:.1f} s; continuum resolution "
                  f"{float(cont.resolution):.1e}", flush=True)
        print(f"\n{rim} rim: | cells | max error / diameter | order | rms / diameter | order | smooth part: max "
              "| order | rms | order | cells.equilibrium [s] | ÷ warm continuum |")
        for k, r in enumerate(rows):
            o = [""] * 4
            if k:
                h = 0.5 * np.log(rows[k - 1][0] / r[0])  # log of the spacing ratio
                o = [f"{np.log(r[i] / rows[k - 1][i]) / h:.2f}" for i in (1, 2, 9, 10)]
            print(f"| {r[0]} | {r[1]:.3e} | {o[0]} | {r[2]:.3e} | {o[1]} | {r[9]:.3e} | {o[2]} | {r[10]:.3e} | {o[3]} "
                  f"| {r[3]:.1f} | {r[3] / r[4]:.0f}× |")
        print(flush=True)


def smooth_part(lab, err, degree: int = 6):
    """The smooth part of the per-cell errors `err` ``(C, 2)``: their least-squares fit by the
    polynomials of total degree `degree` in the labels `lab` (what a continuum can describe;
    the rest is each cell's own offset, from the irregular label areas next to the rim)."""
    X = np.stack([lab[:, 0] ** i * lab[:, 1] ** j for i in range(degree + 1) for j in range(degree + 1 - i)], 1)
    return X @ np.linalg.lstsq(X, err, rcond=None)[0]


def _boundary(tis, rim):
    from activesolid_jax import disk
    from activesolid_jax.cells._disk_model import _reference_rim

    if rim == "clamped":
        return disk.Clamped(position=_reference_rim(tis))
    return disk.Free(line_tension=jnp.asarray(cells.rim_line_tension(tis)))


if __name__ == "__main__":
    main()
