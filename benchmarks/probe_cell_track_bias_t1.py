"""The cell-track bias probe (probe_cell_track_bias.py) with a continuum T1 rate in the fit:
``python benchmarks/probe_cell_track_bias_t1.py RUN.npz 0.05 0.2`` prints the error in m per
``gamma_t1`` (noise-free tracks of the cells, the 12² torus model with force balance)."""
import sys, time, numpy as np, jax, jax.numpy as jnp
jax.config.update("jax_enable_x64", True)
import activesolid_jax as asj
d = np.load(sys.argv[1])
c, z, times, p = d["c"], d["z"], d["times"], d["p"]
grid = asj.PeriodicGrid(12, length=2*np.pi)
basis = asj.FourierRate(grid, 1, t_span=(0.0, 2.0))
mask = np.ones(c.shape, bool)
disp = np.sqrt(np.mean(np.abs(z[:, 1:] - z[:, :1])**2))
for gam in [float(x) for x in sys.argv[2:]]:
    data = asj.ObservedTracks.from_arrays(times, c, mask)
    inf = asj.TrackInference(grid, basis, data, noise=1e-3 * disp, mechanics=True, material=asj.Material(bulk_modulus=2.0), gamma_t1=gam)
    t0 = time.time()
    res = inf.fit(max_iter=50)
    err = float(jnp.sqrt(basis.amplitude(jnp.asarray(res.params) - p) / basis.amplitude(jnp.asarray(p))))
    print("gamma_t1", gam, "err", f"{err:.3%}", "loss", res.loss, "time", f"{time.time()-t0:.0f}", flush=True)
