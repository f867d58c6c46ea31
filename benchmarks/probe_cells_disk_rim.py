"""Probe (issue 40, session 27): the disk cells' centroid error against the continuum, split into its affine part,
for a continuum whose rim line tension is the cells' rim-edge tension times f, and whose density is the lattice's or
normalised to the cell count.

    python benchmarks/probe_cells_disk_rim.py CELLS F[,F...] MODE     (MODE: none|lam|mu|lam,mu, optionally ,norm)

e.g. ``python benchmarks/probe_cells_disk_rim.py 100,400,1600,6400 0,0.5,1 none,norm``.
"""
import sys, time, warnings
warnings.simplefilter("ignore")
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp, numpy as np
import os
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import activesolid_jax as asj
from activesolid_jax import cells
from activesolid_jax.disk import DiskGrid
from bench_cells_disk import metric, rigid_align
grid = DiskGrid(16, 32)
import bench_cells_disk as B
MODE = sys.argv[3]
def metric2(xi):
    x, y = jnp.real(xi), jnp.imag(xi)
    lam = jnp.exp(0.2 * x) if "lam" in MODE else jnp.ones_like(x)
    mu = (0.15 * jnp.exp(0.5j * y) if "mu" in MODE else 0.0 * x)
    return asj.metric_from_beltrami(mu * jnp.ones_like(x), lam)
g = metric2(grid.xi)
fs = [float(x) for x in sys.argv[2].split(",")]
for n in [int(x) for x in sys.argv[1].split(",")]:
    tis = cells.Tissue.from_metric(grid, g, n_cells=n)
    eq = cells.equilibrium(tis, bulk_modulus=2.0, rim="free")
    til = tis.tiling
    lab = np.asarray(til.labels); r = np.hypot(lab[:, 0], lab[:, 1])
    c0 = np.asarray(eq.centroids)
    Gam = np.asarray(cells.rim_line_tension(tis))
    row = []
    for f in fs:
        dn = tis.density / grid.mean(tis.density) if "norm" in sys.argv[-1] else tis.density
        cont = asj.equilibrium(grid, g, density=dn, bulk_modulus=2.0, options=asj.DiskOptions(boundary=asj.Free(line_tension=jnp.asarray(f * Gam))))
        w = np.asarray(cont.w.interpolate(jnp.asarray(lab[:, 0] + 1j * lab[:, 1]))); w = np.stack([w.real, w.imag], -1)
        c = rigid_align(c0, w)
        outline = np.asarray(cont.w.boundary_curve(512)); diam = np.max(np.abs(outline[:, None] - outline[None, :]))
        err = np.linalg.norm(c - w, axis=1) / diam
        wc, cc = w - w.mean(0), c - c.mean(0)
        A, *_ = np.linalg.lstsq(wc, cc, rcond=None)
        row.append(f"f={f}: max {err.max():.2e} rms {np.sqrt(np.mean(err**2)):.2e} inner {np.sqrt(np.mean(err[r<0.6]**2)):.2e} A-I {A[0,0]-1:+.4f} {A[1,1]-1:+.4f}")
    print(tis.n_cells, "mean Gamma", Gam.mean(), "\n  " + "\n  ".join(row), flush=True)
