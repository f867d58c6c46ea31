"""Where the cell-track inference's bias comes from (issue 41, item 4): fits of one cell run's
centroid tracks against fits of the continuum's own map at the cell labels, noise-free, with
the per-frame affine part of their difference removed or kept, and on the frames before the
first T1 only.

Input: an ``.npz`` with ``c`` (cells' centroids in the continuum's gauge, complex (C, T)),
``z`` (the continuum map at the cell labels, same shape), ``times`` and the true coefficients
``p``, as ``probe_cell_track_run.py 1000 RUN.npz`` writes them (the drive, the continuum run
and ``cells.simulate`` of ``bench_cell_inference.py``, 1000 requested cells). The fit is the benchmark's: a 12² torus, ``FourierRate(|k| ≤ 1)``,
force balance, B = 2, no T1 rate.

Run: ``python benchmarks/probe_cell_track_bias.py RUN.npz``; prints the relative L2 error of m
and the coefficients of each fit.
"""
import sys, time, numpy as np, jax, jax.numpy as jnp
jax.config.update("jax_enable_x64", True)
import activesolid_jax as asj
d = np.load(sys.argv[1])
c, z, times, p = d["c"], d["z"], d["times"], d["p"]
grid = asj.PeriodicGrid(12, length=2*np.pi)
basis = asj.FourierRate(grid, 1, t_span=(0.0, 2.0))
mask = np.ones(c.shape, bool)
disp = np.sqrt(np.mean(np.abs(z[:, 1:] - z[:, :1])**2))
np.set_printoptions(precision=4, suppress=True, linewidth=150)
print("p true", np.asarray(p).ravel())
for name, pos, sel in (("cells", c, slice(None)), ("control", z, slice(None)), ("cells t<=0.8", c, slice(0, 5)),
                       ("cells affine-corrected", None, slice(None))):
    if pos is None:
        # remove from c, per frame, the best affine map of z -> c beyond the identity (uniform deformation error)
        pos = np.empty_like(c)
        for k in range(c.shape[1]):
            A = np.stack([z[:, k].real, z[:, k].imag, np.ones(len(z))], 1)
            Bm = np.stack([c[:, k].real, c[:, k].imag], 1)
            F, *_ = np.linalg.lstsq(A, Bm, rcond=None)
            resid = Bm - A @ F
            zz = z[:, k] + resid[:, 0] + 1j * resid[:, 1]
            pos[:, k] = zz
    data = asj.ObservedTracks.from_arrays(times[sel], pos[:, sel], mask[:, sel])
    inf = asj.TrackInference(grid, basis, data, noise=1e-3 * disp, mechanics=True, material=asj.Material(bulk_modulus=2.0))
    res = inf.fit(max_iter=50)
    err = float(jnp.sqrt(basis.amplitude(jnp.asarray(res.params) - p) / basis.amplitude(jnp.asarray(p))))
    print(name, "err", f"{err:.3%}", "params", np.asarray(res.params).ravel(), flush=True)
