"""Make the shipped example dataset of ``activesolid infer``: cell tracks of an elliptic
tissue (330 × 275 µm, followed for 120 min) driven by a known tension-rate pattern, with
T1 rearrangements (γ_T1 = 1 per hour, force balance on).

The tissue starts in the shape of its first outline (``outline_disk_example.csv``, an
ellipse tilted by 20°): the initial metric is the flat metric of the Riemann map onto it
(:func:`riemann_map`). The tracks come from a finer grid (16×32) than the example fit
(10×20), integrated with adaptive steps; the cells sit at random off-grid positions, the
frames at irregular times, 20% of the samples are missing and each coordinate carries
Gaussian noise of 1% of the displacement RMS. Positions are in µm (tissue centre at
(250, 180) µm), times in minutes from 5 min. The true coefficients are written beside the
data (``*_truth.json``).

Run from the repository root: ``python benchmarks/make_example_tracks.py``.
"""

import json
import os
import warnings

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)
import activesolid_jax as asj  # noqa: E402
from make_twin_tracks import write_tracks_csv  # noqa: E402  (the scripts' folder is on sys.path)

OUT = os.path.join(os.path.dirname(__file__), "..", "activesolid_jax", "configs")
RADIUS_UM, MINUTES, TIME_SCALE = 150.0, 120.0, 60.0
CENTRE = 250.0 + 180.0j
GAMMA_T1 = 1.0
SEMI_AXES_UM, TILT = (165.0, 137.5), np.deg2rad(20.0)


def outline_um(n: int = 120) -> np.ndarray:
    th = 2 * np.pi * np.arange(n) / n
    return CENTRE + np.exp(1j * TILT) * (SEMI_AXES_UM[0] * np.cos(th) + 1j * SEMI_AXES_UM[1] * np.sin(th))


def main(seed: int = 0, n_tracks: int = 80, n_frames: int = 12):
    rng = np.random.default_rng(seed)
    fine = asj.DiskGrid(16, 32)
    T = MINUTES / TIME_SCALE
    basis = asj.ZernikeRate(fine, 2, t_span=(0.0, T))
    p_true = np.zeros(basis.shape)
    p_true[0, :, 0] = [0.0, 0.12, -0.08, 0.05, 0.0, 0.1]   # Re m_zz per Zernike mode (1/time)
    p_true[0, :, 1] = [0.05, 0.0, 0.03, -0.05, 0.08, 0.0]  # Im m_zz
    model = asj.ActiveSolid(m=basis.rate(jnp.asarray(p_true)), gamma_t1=GAMMA_T1, mechanics=True)
    times = np.sort(np.concatenate([[0.0], rng.uniform(0.03 * T, T, n_frames - 1)]))
    poly = outline_um()
    shape = asj.riemann_map(fine, (poly - CENTRE) / RADIUS_UM)
    g0 = shape.g0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", asj.ResolutionWarning)
        traj = asj.simulate(fine, g0, model=model, ts=times, rtol=1e-10, atol=1e-12)
    labels = 0.9 * np.sqrt(rng.uniform(size=n_tracks)) * np.exp(2j * np.pi * rng.uniform(size=n_tracks))
    pos = np.stack([np.asarray(fine.map(traj.w[k]).interpolate(jnp.asarray(labels))) for k in range(times.size)], 1)
    pos = pos + shape.centre  # the map is about the outline's centroid
    mask = rng.uniform(size=pos.shape) > 0.2
    mask[mask.sum(axis=1) < 2, :2] = True
    rms = np.sqrt(np.mean(np.abs(pos[:, 1:] - pos[:, :1]) ** 2))
    noise = 0.01 * rms
    obs = pos + noise * (rng.standard_normal(pos.shape) + 1j * rng.standard_normal(pos.shape))
    obs_um = RADIUS_UM * obs + CENTRE
    write_tracks_csv(os.path.join(OUT, "tracks_disk_example.csv"), obs_um, mask, TIME_SCALE * times + 5.0)
    with open(os.path.join(OUT, "outline_disk_example.csv"), "w") as fh:
        fh.write("t,x,y\n" + "".join(f"{5.0:.4f},{z.real:.5f},{z.imag:.5f}\n" for z in poly))
    with open(os.path.join(OUT, "tracks_disk_example_truth.json"), "w") as fh:
        json.dump({"coefficients": p_true.tolist(), "basis": "ZernikeRate(max_order=2, n_time=1)",
                   "t_span_min": [5.0, 5.0 + MINUTES], "noise_um": float(RADIUS_UM * noise), "gamma_t1": GAMMA_T1,
                   "mechanics": True, "outline_misfit_um": RADIUS_UM * shape.misfit_max,
                   "grid": fine.metadata()}, fh, indent=1)
    print(f"wrote {int(mask.sum())} positions of {n_tracks} tracks; noise {RADIUS_UM * noise:.3f} µm per coordinate; "
          f"outline misfit on the data grid {RADIUS_UM * shape.misfit_max:.2e} µm")


if __name__ == "__main__":
    main()
