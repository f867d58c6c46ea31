"""Held-back twin data for ``activesolid infer``: tracks made on a finer disk grid than the
fit, with T1s and force balance, the way field data look (off-grid cells out to radius
0.95, irregular frames, 20% of the samples missing, Gaussian noise per coordinate in µm).

``make_twin(out_dir, ...)`` writes ``tracks.csv``, ``truth.json`` and ``twin.toml`` (a config
that fits the data on a coarser grid). Defaults: data on 32×64, 500 tracks × 31 frames over
120 min, 1.5 µm noise, a tissue of radius 150 µm centred at (250, 180) µm; fit on 16×32.

Run from the repository root: ``python benchmarks/make_twin_tracks.py OUT_DIR [--fine 32 64]
[--tracks 500] [--frames 31] [--noise 1.5] [--seed 0]``.
"""

from __future__ import annotations

import argparse
import json
import os
import warnings

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)
import activesolid_jax as asj  # noqa: E402

RADIUS_UM, MINUTES, TIME_SCALE = 150.0, 120.0, 60.0
CENTRE = 250.0 + 180.0j
#: Re and Im m_zz per Zernike mode (n ≤ 2), 1/time_scale: a few times the shipped example's drive
TRUE_RE = [0.0, 0.3, -0.2, 0.12, 0.0, 0.25]
TRUE_IM = [0.12, 0.0, 0.08, -0.12, 0.2, 0.0]


def write_tracks_csv(path, obs_um, mask, t_min):
    """The observed positions (µm, ``(n_tracks, n_frames)``, where `mask`) as ``track_id,t,x,y`` rows
    (times in minutes; the header declares the units)."""
    lines = ["track_id,t [min],x [um],y [um]"]
    for i, k in zip(*np.nonzero(mask)):
        lines.append(f"{i + 1},{t_min[k]:.4f},{obs_um[i, k].real:.5f},{obs_um[i, k].imag:.5f}")
    with open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")


def make_twin(out_dir, *, fine=(32, 64), coarse=(16, 32), n_tracks=500, n_frames=31, radius=0.95,
              noise_um=1.5, missing=0.2, gamma_t1=1.0, seed=0, scale=1.0):
    """Write the twin (module docs); returns the path of its config."""
    os.makedirs(out_dir, exist_ok=True)
    rng = np.random.default_rng(seed)
    grid = asj.DiskGrid(*fine)
    T = MINUTES / TIME_SCALE
    basis = asj.ZernikeRate(grid, 2, t_span=(0.0, T))
    p_true = np.zeros(basis.shape)
    p_true[0, :, 0] = scale * np.asarray(TRUE_RE)
    p_true[0, :, 1] = scale * np.asarray(TRUE_IM)
    model = asj.ActiveSolid(m=basis.rate(jnp.asarray(p_true)), gamma_t1=gamma_t1, mechanics=True)
    times = np.sort(np.concatenate([[0.0], rng.uniform(0.02 * T, T, n_frames - 1)]))
    g0 = jnp.broadcast_to(jnp.eye(2), grid.shape + (2, 2))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", asj.ResolutionWarning)
        traj = asj.simulate(grid, g0, model=model, ts=times, rtol=1e-9, atol=1e-11)
    labels = radius * np.sqrt(rng.uniform(size=n_tracks)) * np.exp(2j * np.pi * rng.uniform(size=n_tracks))
    pos = np.stack([np.asarray(grid.map(traj.w[k]).interpolate(jnp.asarray(labels))) for k in range(times.size)], 1)
    mask = rng.uniform(size=pos.shape) > missing
    mask[mask.sum(axis=1) < 2, :2] = True
    noise = noise_um / RADIUS_UM
    obs = pos + noise * (rng.standard_normal(pos.shape) + 1j * rng.standard_normal(pos.shape))
    obs_um = RADIUS_UM * obs + CENTRE
    write_tracks_csv(os.path.join(out_dir, "tracks.csv"), obs_um, mask, TIME_SCALE * times + 5.0)
    disp = float(RADIUS_UM * np.sqrt(np.mean(np.abs(pos[:, -1] - pos[:, 0]) ** 2)))
    truth = {"coefficients": p_true.tolist(), "basis": "ZernikeRate(max_order=2, n_time=1)", "noise_um": noise_um,
             "gamma_t1": gamma_t1, "mechanics": True, "grid": grid.metadata(), "rms_displacement_um": disp,
             "max_radius_observed": float(np.max(np.abs(pos))), "seed": seed}
    with open(os.path.join(out_dir, "truth.json"), "w") as fh:
        json.dump(truth, fh, indent=1)
    cfg = os.path.join(out_dir, "twin.toml")
    with open(cfg, "w") as fh:
        fh.write(f"""# a held-back twin: data made on a {fine[0]}x{fine[1]} disk (benchmarks/make_twin_tracks.py)
[grid]
kind = "disk"
n_r = {coarse[0]}
n_theta = {coarse[1]}
[data]
tracks = "tracks.csv"
length_unit = "um"
time_unit = "min"
length_scale = {RADIUS_UM}
time_scale = {TIME_SCALE}
origin_x = {CENTRE.real}
origin_y = {CENTRE.imag}
[basis]
max_order = 2
[model]
gamma_t1 = {gamma_t1}
mechanics = true
[fit]
max_iter = 50
""")
    return cfg


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--fine", type=int, nargs=2, default=(32, 64))
    ap.add_argument("--coarse", type=int, nargs=2, default=(16, 32))
    ap.add_argument("--tracks", type=int, default=500)
    ap.add_argument("--frames", type=int, default=31)
    ap.add_argument("--noise", type=float, default=1.5)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    cfg = make_twin(a.out, fine=tuple(a.fine), coarse=tuple(a.coarse), n_tracks=a.tracks, n_frames=a.frames,
                    noise_um=a.noise, seed=a.seed)
    truth = json.load(open(os.path.join(a.out, "truth.json")))
    print(f"wrote {cfg}: RMS displacement {truth['rms_displacement_um']:.3g} um, noise {a.noise} um, "
          f"largest observed radius {truth['max_radius_observed']:.3f}")


if __name__ == "__main__":
    main()
