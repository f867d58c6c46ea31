"""Probe (issue 40 item 5, session 30): does a centroidal-Voronoi (Lloyd) relaxation of the
lattice, with the ring held, even out the label areas next to the rim, and so lower the
per-cell floor of the disk cells' error against the continuum? Uniform metric (labels = the
isothermal frame up to scale), free rim, B = 2, continuum on 16×32.

    python benchmarks/probe_cells_disk_cvt.py CELLS[,CELLS...] ITERATIONS[,ITERATIONS...]
"""
import dataclasses
import sys
import warnings

warnings.simplefilter("ignore")
import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from scipy.spatial import Voronoi  # noqa: E402

from activesolid_jax import cells  # noqa: E402
from activesolid_jax.cells._disk import disk_label_density, disk_tiling  # noqa: E402
from activesolid_jax.disk import DiskGrid  # noqa: E402


def lloyd(lab, ring, iters):
    """Lloyd steps on the non-ring points: each moves to the centroid of its Voronoi cell, the
    cells closed by the points' images in the unit circle (ξ/|ξ|²)."""
    p = lab.copy()
    move = np.ones(len(p), bool)
    move[ring] = False
    for _ in range(iters):
        r2 = np.sum(p ** 2, axis=1)
        near = r2 > 0.25  # the images of the points near the rim close their cells
        img = p[near] / r2[near, None]
        far = 3 * np.stack([np.cos(t), np.sin(t)], -1) if (t := np.linspace(0, 2 * np.pi, 16, endpoint=False)).size else None
        vor = Voronoi(np.concatenate([p, img, far]))
        for i in np.flatnonzero(move):
            reg = vor.regions[vor.point_region[i]]
            if -1 in reg or not reg:
                continue
            P = vor.vertices[reg]
            x, y = P[:, 0], P[:, 1]
            cr = x * np.roll(y, -1) - np.roll(x, -1) * y
            A = 0.5 * cr.sum()
            c = np.array([((x + np.roll(x, -1)) * cr).sum(), ((y + np.roll(y, -1)) * cr).sum()]) / (6 * A)
            if np.hypot(*c) < 1 - 1e-3:
                p[i] = c
    return p


def label_areas(til):
    Q = np.asarray(til.vertex_labels())[np.asarray(til.cell_vertices)]
    x, y = Q[..., 0], Q[..., 1]
    return 0.5 * np.sum(x * np.roll(y, -1, -1) - np.roll(x, -1, -1) * y, axis=-1)


grid = DiskGrid(16, 32)
g = jnp.broadcast_to(jnp.eye(2), grid.shape + (2, 2))
for n in (int(x) for x in sys.argv[1].split(",")):
    base = cells.Tissue.from_metric(grid, g, n_cells=n)
    for iters in (int(x) for x in sys.argv[2].split(",")):
        lab0 = np.asarray(base.tiling.labels)
        ring = np.asarray(base.tiling.ring)
        lab = lloyd(lab0, ring, iters) if iters else lab0
        til = disk_tiling(lab, ring, embedding=base.reference) if iters else base.tiling
        tis = dataclasses.replace(base, tiling=til, density=disk_label_density(til, grid)).with_metric(g)
        A = label_areas(til)
        depth = (1 - np.hypot(lab[:, 0], lab[:, 1])) / np.sqrt(np.pi / len(lab))
        spread = [np.std(A[(depth >= lo) & (depth < hi)]) / np.mean(A) for lo, hi in ((0, 0.8), (0.8, 1.6), (1.6, 3))]
        eq = cells.equilibrium(tis, bulk_modulus=2.0, rim="free")
        w = np.asarray(eq.continuum.w.interpolate(jnp.asarray(lab[:, 0] + 1j * lab[:, 1])))
        w = np.stack([w.real, w.imag], -1)
        c = np.asarray(eq.centroids)
        ac, bc = c - c.mean(0), w - w.mean(0)
        U, _, Vt = np.linalg.svd(ac.T @ bc)
        c = ac @ (U @ Vt) + w.mean(0)
        outline = np.asarray(eq.continuum.w.boundary_curve(512))
        diam = np.max(np.abs(outline[:, None] - outline[None, :]))
        e = np.linalg.norm(c - w, axis=1) / diam
        print(f"{len(lab)} cells, Lloyd {iters}: label-area spread by depth (0-0.8, 0.8-1.6, 1.6-3 spacings) "
              f"{', '.join(f'{x:.3f}' for x in spread)}; error max {e.max():.2e} rms {np.sqrt(np.mean(e ** 2)):.2e}; "
              f"{len(eq.t1_events)} T1s, converged {bool(eq.converged)}", flush=True)
