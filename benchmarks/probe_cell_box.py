"""The cells' box against the continuum's macroscopic deformation (issue 41, item 4): the drive
and runs of ``bench_cell_inference.py`` for N requested cells and a drive amplitude; prints,
at t = 1 and t = 2, the continuum's period matrix over L, the cells' box rotated into the
continuum's gauge (its polar rotation removed) and their difference.

Run: ``python benchmarks/probe_cell_box.py 1000 0.1``.
"""
import os, sys, numpy as np, jax, jax.numpy as jnp
jax.config.update("jax_enable_x64", True)
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import bench_cell_inference as b
import activesolid_jax as asj
from activesolid_jax import cells
n_cells = int(sys.argv[1]); amp = float(sys.argv[2])
grid, basis, p = b.drive(amp, 0)
times = np.linspace(0.0, b.T, 11)
g0 = jnp.broadcast_to(jnp.eye(2), grid.shape + (2, 2))
model = asj.ActiveSolid(m=basis.rate(p), mechanics=True, bulk_modulus=b.B)
traj = asj.simulate(grid, g0, model=model, ts=jnp.asarray(times), rtol=1e-9, atol=1e-11, progress=False)
gs = np.asarray(traj.g)
g_t = cells.metric_path(grid, times, gs)
tis = cells.Tissue.from_metric(grid, lambda xi: g_t(xi, 0.0), n_cells=n_cells)
tr = cells.simulate(tis, g_t, times, bulk_modulus=b.B)
print("T1", tr.t1_count[-1])
for k in (5, 10):
    P = np.asarray(traj.boundary[k])  # (P1, P2) complex
    Fc = np.array([[P[0].real, P[1].real], [P[0].imag, P[1].imag]]) / b.L
    box = np.asarray(tr.boxes[k]) / b.L
    u, s, vt = np.linalg.svd(box); R = u @ vt
    Fcell = R.T @ box
    print(f"t={times[k]}: continuum F\n{Fc}\ncells R^T B/L\n{Fcell}\ndiff\n{Fcell - Fc}\ncontinuum antisym {0.5*(Fc[1,0]-Fc[0,1]):.2e}")
