"""Probe (issue 40 item 5, session 30): what the disk cells' centroid error against the continuum
is made of, as the cells refine. The cell equilibria are cached (``--cache DIR``), so that the
comparisons can be redone cheaply.

For each cell count and rim factor f (the continuum's ``Free(line_tension = f Γ_cells)``), the
error of the cells against the continuum ``w``, over the diameter, after the rigid alignment:

- ``lab``: each centroid against ``w`` at the cell's label (bench_cells_disk's measure);
- ``poly``: each centroid against the centroid of the polygon ``w(vertex labels)``, the
  continuum's image of the cell (equal to ``lab`` to O(h²) where the cell is centred on its label);
- ``rimv``: the rim vertices against ``w`` at their labels on the unit circle;

each as max / rms over the ring cells and over the others, and the affine scale ``A − I``.

    python benchmarks/probe_cells_disk_order.py CELLS F[,F...] [--mode none|lam|mu|lam,mu] [--norm] [--cache DIR]
"""
import argparse
import os
import sys
import tempfile
import warnings

warnings.simplefilter("ignore")
import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import activesolid_jax as asj  # noqa: E402
from activesolid_jax import cells  # noqa: E402
from activesolid_jax.disk import DiskGrid  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("cells")
ap.add_argument("f")
ap.add_argument("--mode", default="none")
ap.add_argument("--norm", action="store_true")
ap.add_argument("--cache", default=os.path.join(tempfile.gettempdir(), "cells_disk_cache"))
ap.add_argument("--grid", default="16,32")
ap.add_argument("--bulk", type=float, default=2.0)
ap.add_argument("--depth", action="store_true", help="the error against the depth below the rim")
ap.add_argument("--fitdens", type=int, default=0, help="the continuum's density fitted to the cells' label areas")
ap.add_argument("--circum", action="store_true", help="poly: the label polygons' corners at the triangles' circumcentres")
args = ap.parse_args()
grid = DiskGrid(*(int(x) for x in args.grid.split(",")))
MODE = args.mode


def metric(xi):
    x, y = jnp.real(xi), jnp.imag(xi)
    lam = jnp.exp(0.2 * x + 0.1 * jnp.sin(2 * y)) if "lam" in MODE else jnp.ones_like(x)
    mu = 0.15 * jnp.exp(0.5j * y) if "mu" in MODE else 0.0 * x
    if "wave" in MODE:  # a few oscillations across the tissue
        lam = lam * jnp.exp(0.1 * jnp.sin(3 * x + 1) * jnp.cos(2 * y))
        mu = mu + 0.1 * jnp.exp(2j * x) * jnp.cos(y)
    return asj.metric_from_beltrami(mu * jnp.ones_like(x), lam)


def polygon_centroid(P):
    """Centroids of polygons P (C, K, 2), padded by repeating the first corner (zero-area pieces)."""
    x, y = P[..., 0], P[..., 1]
    xn, yn = np.roll(x, -1, -1), np.roll(y, -1, -1)
    cr = x * yn - xn * y
    A = 0.5 * cr.sum(-1)
    cx = ((x + xn) * cr).sum(-1) / (6 * A)
    cy = ((y + yn) * cr).sum(-1) / (6 * A)
    return np.stack([cx, cy], -1)


os.makedirs(args.cache, exist_ok=True)
g = metric(grid.xi)
fs = [float(x) for x in args.f.split(",")]
print(f"mode {MODE}, density {'normalised to C' if args.norm else 'as built'}, grid {args.grid}")
for n in [int(x) for x in args.cells.split(",")]:
    tis = cells.Tissue.from_metric(grid, g, n_cells=n)
    til = tis.tiling
    key = os.path.join(args.cache, f"{MODE}_{n}_{args.bulk}.npz")
    if not os.path.exists(key):
        eq = cells.equilibrium(tis, bulk_modulus=args.bulk, rim="free")
        np.savez(key, verts=np.asarray(eq.cells.vertices), cv=np.asarray(eq.tiling.cell_vertices),
                 vl=np.asarray(eq.tiling.vertex_labels()), T=eq.tiling.n_triangles, n_t1=len(eq.t1_events),
                 vc=np.asarray(eq.tiling.vertex_cells))
    d = np.load(key)
    verts, cv, vl, T = d["verts"], d["cv"], d["vl"], int(d["T"])
    if args.circum:  # the tension triangles' circumcentres (the labels' Voronoi vertices) for the polygons
        from activesolid_jax.cells._disk import disk_tiling as _dt  # noqa: F401
        til_eq = tis.tiling  # the equilibrium's tiling has the same triangles up to the flips: rebuild from vl
        lab0 = np.asarray(tis.tiling.labels)
        vc = np.asarray(d["vc"]) if "vc" in d.files else None
        if vc is not None:
            P = lab0[vc]
            ax, ay, bx, by, cx, cy = P[:, 0, 0], P[:, 0, 1], P[:, 1, 0], P[:, 1, 1], P[:, 2, 0], P[:, 2, 1]
            D = 2 * (ax * (by - cy) + bx * (cy - ay) + cx * (ay - by))
            ux = ((ax**2 + ay**2) * (by - cy) + (bx**2 + by**2) * (cy - ay) + (cx**2 + cy**2) * (ay - by)) / D
            uy = ((ax**2 + ay**2) * (cx - bx) + (bx**2 + by**2) * (ax - cx) + (cx**2 + cy**2) * (bx - ax)) / D
            vl = vl.copy()
            vl[:T] = np.stack([ux, uy], -1)
    ring = np.asarray(til.ring)
    is_ring = np.zeros(til.n_cells, bool)
    is_ring[ring] = True
    cen = polygon_centroid(verts[cv])
    Gam = np.asarray(cells.rim_line_tension(tis))
    lab = np.asarray(til.labels)
    dn = tis.density / grid.mean(tis.density) if args.norm else tis.density
    if args.fitdens:  # the cells' own label density: 1/(label polygon area), fitted by polynomials of degree D
        Q = vl[cv]
        x, y = Q[..., 0], Q[..., 1]
        A_lab = 0.5 * (x * np.roll(y, -1, -1) - np.roll(x, -1, -1) * y).sum(-1)
        D = args.fitdens
        pw = [(i, j) for i in range(D + 1) for j in range(D + 1 - i)]
        X = np.stack([lab[:, 0] ** i * lab[:, 1] ** j for i, j in pw], 1)
        wts = np.sqrt(A_lab)
        coef, *_ = np.linalg.lstsq(X * wts[:, None], (np.pi / til.n_cells / A_lab) * wts, rcond=None)
        xg, yg = np.asarray(grid.xi.real), np.asarray(grid.xi.imag)
        dfit = sum(c_ * xg ** i * yg ** j for c_, (i, j) in zip(coef, pw))
        dn = jnp.asarray(dfit) / grid.mean(jnp.asarray(dfit))
    line = []
    for f in fs:
        cont = asj.equilibrium(grid, g, density=dn, bulk_modulus=args.bulk,
                               options=asj.DiskOptions(boundary=asj.Free(line_tension=jnp.asarray(f * Gam))))

        def W(p):
            w = np.asarray(cont.w.interpolate(jnp.asarray(p[..., 0] + 1j * p[..., 1])))
            return np.stack([w.real, w.imag], -1)

        outline = np.asarray(cont.w.boundary_curve(512))
        diam = np.max(np.abs(outline[:, None] - outline[None, :]))
        wl = W(lab)
        wv = W(vl)
        wp = polygon_centroid(wv[cv])
        # one rigid motion for everything: the cells' vertices onto the continuum's images of their labels
        ac, bc = verts - verts.mean(0), wv - wv.mean(0)
        U, _, Vt = np.linalg.svd(ac.T @ bc)
        R = U @ Vt
        move = lambda a: (a - verts.mean(0)) @ R + wv.mean(0)  # noqa: E731
        c = move(cen)
        rv = move(verts[T:])
        e_lab = np.linalg.norm(c - wl, axis=1) / diam
        e_pol = np.linalg.norm(c - wp, axis=1) / diam
        e_rim = np.linalg.norm(rv - wv[T:], axis=1) / diam
        A, *_ = np.linalg.lstsq(wp - wp.mean(0), c - c.mean(0), rcond=None)

        # the smooth part of the error (its least-squares fit by polynomials of degree 6 in the labels)
        pw6 = [(i, j) for i in range(7) for j in range(7 - i)]
        X6 = np.stack([lab[:, 0] ** i * lab[:, 1] ** j for i, j in pw6], 1)
        ev = c - wl
        sm = X6 @ np.linalg.lstsq(X6, ev, rcond=None)[0]
        e_sm = np.linalg.norm(sm, axis=1) / diam
        e_fl = np.linalg.norm(ev - sm, axis=1) / diam

        def mr(e, m):
            return f"{e[m].max():.2e}/{np.sqrt(np.mean(e[m] ** 2)):.2e}"

        if args.depth:  # the error against the depth below the rim, in spacings (labels' radius)
            s_lab = np.sqrt(np.pi / til.n_cells)  # the mean label spacing (area per cell π/C)
            depth = (1 - np.hypot(lab[:, 0], lab[:, 1])) / s_lab
            rhat = wl - wl.mean(0)
            rhat /= np.linalg.norm(rhat, axis=1, keepdims=True)
            er = np.sum((c - wl) * rhat, axis=1) / diam
            for lo, hi in [(0, 0.8), (0.8, 1.6), (1.6, 3), (3, 6), (6, 12), (12, 1e9)]:
                m = (depth >= lo) & (depth < hi)
                if m.any():
                    print(f"    f={f} depth {lo}-{hi} s: {m.sum()} cells, |e| max {e_lab[m].max():.2e} rms "
                          f"{np.sqrt(np.mean(e_lab[m] ** 2)):.2e}, radial mean {er[m].mean():+.2e}")
        line.append(f"f={f}: lab ring {mr(e_lab, is_ring)} in {mr(e_lab, ~is_ring)} | poly ring {mr(e_pol, is_ring)} "
                    f"in {mr(e_pol, ~is_ring)} | rimv {e_rim.max():.2e}/{np.sqrt(np.mean(e_rim ** 2)):.2e} | "
                    f"A-I {0.5 * (A[0, 0] + A[1, 1]) - 1:+.5f} | smooth part max/rms {e_sm.max():.2e}/{np.sqrt(np.mean(e_sm ** 2)):.2e}, "
                    f"rest: ring {mr(e_fl, is_ring)} in {mr(e_fl, ~is_ring)}")
    print(f"{til.n_cells} cells, B {til.n_rim}, mean Γ {Gam.mean():.4f}\n  " + "\n  ".join(line), flush=True)
