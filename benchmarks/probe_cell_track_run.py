"""The run behind the cell-track bias probes (issue 41, item 4): the drive, the continuum run
and the cell run of ``bench_cell_inference.py`` for N requested cells; writes ``c`` (the
cells' centroids in the continuum's gauge), ``z`` (the continuum map at the cell labels),
``times`` and the true coefficients ``p`` to an ``.npz``, and prints per frame how far the
centroids are from the continuum map (RMS, relative to the RMS displacement) and the affine
map from one to the other at three frames.

Run: ``python benchmarks/probe_cell_track_run.py 1000 RUN.npz [AMPLITUDE]`` (about a minute;
the drive's amplitude, default 0.2), then
``probe_cell_track_bias.py RUN.npz``.
"""
import os, sys, time, json
import numpy as np, jax, jax.numpy as jnp
jax.config.update("jax_enable_x64", True)
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import bench_cell_inference as b
import activesolid_jax as asj
from activesolid_jax import cells
n_cells = int(sys.argv[1]) if len(sys.argv) > 1 else 100
amplitude = float(sys.argv[3]) if len(sys.argv) > 3 else 0.2
grid, basis, p = b.drive(amplitude, 0)
times = np.linspace(0.0, b.T, 11)
gs, aspect_cont, maps = b.continuum_run(grid, basis, p, times)
g_t = cells.metric_path(grid, times, gs)
tis = cells.Tissue.from_metric(grid, lambda xi: g_t(xi, 0.0), n_cells=n_cells)
lab = jnp.asarray(tis.tiling.labels[:, 0] + 1j * tis.tiling.labels[:, 1])
z = np.stack([np.asarray(m.interpolate(lab)) for m in maps], 1)
t0 = time.time()
tr = cells.simulate(tis, g_t, times, bulk_modulus=b.B)
print("cell run", time.time() - t0, "stop", tr.stop, "T1", tr.t1_count[-1])
pos = np.transpose(b.continuum_gauge(tr), (1, 0, 2))
c = pos[..., 0] + 1j * pos[..., 1]
np.savez(sys.argv[2] if len(sys.argv) > 2 else f"cell_run_{n_cells}.npz", c=c, z=z, times=times, p=np.asarray(p), lab=np.asarray(lab))
# per frame: remove translation; the offset at frame 0 (centroid - label image) carried by the deformation
d = (c - c.mean(0)) - (z - z.mean(0))
disp = np.sqrt(np.mean(np.abs((z - z.mean(0)) - (z[:, :1] - z[:, :1].mean(0)))**2, axis=0))
for k in range(len(times)):
    rel = np.sqrt(np.mean(np.abs(d[:, k] - d[:, 0])**2)) / max(disp[k], 1e-300)
    print(f"t={times[k]:.2f} |c-z| rms {np.sqrt(np.mean(np.abs(d[:,k])**2)):.3e}  change since t0 rel to disp {rel:.3%}  disp {disp[k]:.3e}")
# best affine map from z to c at each frame (linear part): a uniform deformation difference?
for k in (0, 5, 10):
    A = np.stack([(z[:, k]-z[:, k].mean()).real, (z[:, k]-z[:, k].mean()).imag], 1)
    Bm = np.stack([(c[:, k]-c[:, k].mean()).real, (c[:, k]-c[:, k].mean()).imag], 1)
    F, *_ = np.linalg.lstsq(A, Bm, rcond=None)
    print("frame", k, "affine z->c\n", F)
