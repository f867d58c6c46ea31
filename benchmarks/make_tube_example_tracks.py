"""Make the shipped tube example of ``activesolid infer``: cell tracks on a cylindrical
pull-back of a tube (300 µm around, 300 µm long, followed for 120 min) driven by a known
tension-rate pattern, as a germband tracking gives them.

The tracks come from a finer grid (12×24) than the example fit (8×16), integrated with
adaptive steps; the cells sit at random off-grid positions away from the rims, the frames at
irregular times, 20% of the samples are missing and each coordinate carries Gaussian noise of
1% of the displacement RMS. Positions are in µm: ``x`` the arclength around the tube from the
pull-back's seam, in ``[0, P(t))`` with ``P(t)`` the tissue's circumference at that frame
(a cell that crosses the seam jumps by ``P``), ``y`` along the axis from 20 µm; times in
minutes from 0. The true coefficients are written beside the data (``*_truth.json``).

Run from the repository root: ``python benchmarks/make_tube_example_tracks.py``.
"""

import json
import os
import warnings

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)
import activesolid_jax as asj  # noqa: E402
from activesolid_jax import tube  # noqa: E402
from make_twin_tracks import write_tracks_csv  # noqa: E402  (the scripts' folder is on sys.path)

OUT = os.path.join(os.path.dirname(__file__), "..", "activesolid_jax", "configs")
C = H = 2 * np.pi
LENGTH_SCALE = 300.0 / C  # µm per simulation length: 300 µm around
MINUTES, TIME_SCALE, ORIGIN_Y = 120.0, 60.0, 20.0


def make(seed: int = 0, n_tracks: int = 80, n_frames: int = 8, noise_level: float = 0.01, out=OUT,
         name: str = "tube_example", fine=(12, 24)):
    """Write ``tracks_<name>.csv`` and ``tracks_<name>_truth.json`` into `out`."""
    rng = np.random.default_rng(seed)
    grid = tube.TubeGrid(fine[0], fine[1], C, H)
    T = MINUTES / TIME_SCALE
    basis = tube.TubeRate(grid, 1, t_span=(0.0, T))
    p_true = 0.2 * np.random.default_rng(11).standard_normal(basis.shape)
    times = np.sort(np.concatenate([[0.0], rng.uniform(0.05 * T, T, n_frames - 1)]))
    g0 = jnp.broadcast_to(jnp.eye(2), grid.shape + (2, 2))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", asj.ResolutionWarning)
        traj = asj.simulate(grid, g0, model=asj.ActiveSolid(m=basis.rate(jnp.asarray(p_true))), ts=times,
                            rtol=1e-10, atol=1e-12, progress=False)
    labels = C * rng.uniform(size=n_tracks) + 1j * H * rng.uniform(0.1, 0.9, n_tracks)
    maps = [grid.map(traj.w[k]) for k in range(times.size)]
    P = np.array([float(m.period.real) for m in maps])
    pos = np.stack([np.asarray(m.interpolate(jnp.asarray(labels))) for m in maps], 1)
    mask = rng.uniform(size=pos.shape) > 0.2
    mask[mask.sum(axis=1) < 2, :2] = True
    noise = noise_level * np.sqrt(np.mean(np.abs(pos[:, 1:] - pos[:, :1]) ** 2))
    obs = pos + noise * (rng.standard_normal(pos.shape) + 1j * rng.standard_normal(pos.shape))
    obs = np.mod(obs.real, P) + 1j * obs.imag  # the pull-back's seam at the labels' angle 0
    obs_um = LENGTH_SCALE * obs + 1j * ORIGIN_Y
    os.makedirs(out, exist_ok=True)
    write_tracks_csv(os.path.join(out, f"tracks_{name}.csv"), obs_um, mask, TIME_SCALE * times)
    with open(os.path.join(out, f"tracks_{name}_truth.json"), "w") as fh:
        json.dump({"coefficients": p_true.tolist(), "basis": "TubeRate(max_order=1, n_time=1)",
                   "t_span_min": [0.0, MINUTES], "noise_um": float(LENGTH_SCALE * noise), "gamma_t1": 0.0,
                   "mechanics": False, "circumference_um": (LENGTH_SCALE * P).tolist(),
                   "grid": grid.metadata()}, fh, indent=1)
    crossed = int(np.sum(np.abs(np.diff(np.where(mask, obs.real, np.nan), axis=1)) > P.mean() / 2))
    return p_true, float(LENGTH_SCALE * noise), crossed


if __name__ == "__main__":
    p, noise_um, crossed = make()
    print(f"wrote the tube example: noise {noise_um:.3f} µm per coordinate; {crossed} steps across the seam")
