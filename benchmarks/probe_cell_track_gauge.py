"""The cell-track bias as a gauge leak (issue 41, item 4): fits of the continuum's own map at
the cell labels plus a scaled copy of the per-frame affine difference of the cells from it,
and plus the per-frame mean translation of that difference alone (noise-free, the 12² torus
model of ``bench_cell_inference.py``).

Run: ``python benchmarks/probe_cell_track_gauge.py RUN.npz`` (RUN from
``probe_cell_track_run.py``); prints the error in m of each fit.
"""
import sys, numpy as np, jax, jax.numpy as jnp
jax.config.update("jax_enable_x64", True)
import activesolid_jax as asj
d = np.load(sys.argv[1])
c, z, times, p = d["c"], d["z"], d["times"], d["p"]
grid = asj.PeriodicGrid(12, length=2*np.pi)
basis = asj.FourierRate(grid, 1, t_span=(0.0, 2.0))
mask = np.ones(c.shape, bool)
disp = np.sqrt(np.mean(np.abs(z[:, 1:] - z[:, :1])**2))
aff = np.empty_like(c)
for k in range(c.shape[1]):
    A = np.stack([z[:, k].real, z[:, k].imag, np.ones(len(z))], 1)
    Bm = np.stack([c[:, k].real, c[:, k].imag], 1)
    F, *_ = np.linalg.lstsq(A, Bm, rcond=None)
    fit = A @ F
    aff[:, k] = fit[:, 0] + 1j * fit[:, 1]
print("labels range", np.abs(z[:, 0]).max(), "mean pos", z[:, 0].mean())
for name, pos in [(f"z + {sc} (affine - z)", z + sc * (aff - z)) for sc in (0.0, 0.5, 2.0)] + [("affine, translation only", z + (aff - z).mean(0))]:
    data = asj.ObservedTracks.from_arrays(times, pos, mask)
    inf = asj.TrackInference(grid, basis, data, noise=1e-3 * disp, mechanics=True, material=asj.Material(bulk_modulus=2.0))
    res = inf.fit(max_iter=50)
    err = float(jnp.sqrt(basis.amplitude(jnp.asarray(res.params) - p) / basis.amplitude(jnp.asarray(p))))
    print(name, f"{err:.3%}")
