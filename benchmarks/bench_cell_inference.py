"""Inference on cells (issue 24): centroid tracks of a discrete ATN run, fitted by
``activesolid infer``, the recovered drive against the one that made them, as N grows.

The drive: a tension rate ``m`` in :class:`FourierRate` (``|k| ≤ 1``, shear, constant in time,
random coefficients of size `--amplitude`), integrated by the continuum on a 16² torus with
force balance (B = 2, no T1 rate) for 120 min (two time units). Its ``g(t)`` sets the cells'
tensions ``τ_ij(t) = p0 |ξ_j − ξ_i|_{g(t)}`` at every frame (``cells.simulate``, quasi-static,
T1s on). The centroid tracks go out as the data of a microscope would:
- rotated into the continuum's gauge (the cells' box is upper triangular, the continuum's
  macroscopic deformation symmetric; a rigid rotation of each frame);
- in µm and minutes (a 300 µm window, 60 min per time unit), `--tracked` of the cells only, a
  fifth of the samples missing, Gaussian noise of `--noise` × the RMS displacement per
  coordinate, a few spots that belong to no track;
- as TrackMate's spot table (its three header rows, units "(micron)" and "(min)").

The fit is ``activesolid infer`` (a subprocess, on a 12² torus, the same basis, force balance,
noise estimated) on a config written next to the data; its coefficients against the truth
(relative L2, and the fraction within 2σ).

    python benchmarks/bench_cell_inference.py --cells 100,1000,10000 --out DIR
    python benchmarks/bench_cell_inference.py --cells 1000 --control --out DIR   # the fit's floor

With ``--control`` the tracks are the continuum run's own map at the cell labels (same noise,
gaps and format): the error of the fit without the cells, to tell the two apart.
"""

import argparse
import json
import os
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import activesolid_jax as asj  # noqa: E402
from activesolid_jax import cells  # noqa: E402

L = 2 * np.pi
B = 2.0
T = 2.0
LENGTH_SCALE = 300.0 / L  # µm per simulation length: the window is 300 µm
TIME_SCALE = 60.0  # minutes per simulation time


def drive(amplitude, seed, n=16):
    grid = asj.PeriodicGrid(n, length=L)
    basis = asj.FourierRate(grid, 1, t_span=(0.0, T))
    p = amplitude * np.random.default_rng(seed).standard_normal(basis.shape)
    return grid, basis, jnp.asarray(p)


def continuum_run(grid, basis, p, times):
    """The continuum run: ``g`` at the frames and the aspect ratio ``|P1|/|P2|`` of its periods."""
    g0 = jnp.broadcast_to(jnp.eye(2), grid.shape + (2, 2))
    model = asj.ActiveSolid(m=basis.rate(p), mechanics=True, bulk_modulus=B)
    traj = asj.simulate(grid, g0, model=model, ts=jnp.asarray(times), rtol=1e-9, atol=1e-11)
    aspect = np.array([float(grid.aspect_ratio(np.asarray(traj.boundary[k]))) for k in range(len(times))])
    maps = [grid.map(traj.w[k], periods=traj.boundary[k]) for k in range(len(times))]
    return np.asarray(traj.g), aspect, maps


def continuum_gauge(traj):
    """The centroids of each frame rotated so that the box, over its reference ``L·1``, is
    symmetric (the polar rotation removed): the torus continuum's gauge."""
    out = []
    for box, c in zip(traj.boxes, traj.centroids):
        u, _, vt = np.linalg.svd(box / L)
        R = u @ vt
        out.append(c @ R)  # R^T applied to each row
    return np.stack(out)


def write_trackmate(path, pos_um, mask, t_min, n_untracked, rng):
    head = ["LABEL", "ID", "TRACK_ID", "QUALITY", "POSITION_X", "POSITION_Y", "POSITION_Z", "POSITION_T", "FRAME"]
    rows = [",".join(head), "Label,Spot ID,Track ID,Quality,X,Y,Z,T,Frame",
            "Label,Spot ID,Track ID,Quality,X,Y,Z,T,Frame",  # TrackMate's names and short names
            ",,,,(micron),(micron),(micron),(min),"]
    sid = 0
    for i, k in zip(*np.nonzero(mask)):
        rows.append(f"ID{sid},{sid},{i},1.0,{float(pos_um[i, k, 0])!r},{float(pos_um[i, k, 1])!r},0.0,{float(t_min[k])!r},{k}")
        sid += 1
    for _ in range(n_untracked):  # spots that TrackMate found but linked to no track
        k = int(rng.integers(len(t_min)))
        x, y = rng.uniform(0, 300.0, 2)
        rows.append(f"ID{sid},{sid},None,0.2,{float(x)!r},{float(y)!r},0.0,{float(t_min[k])!r},{k}")
        sid += 1
    with open(path, "w") as fh:
        fh.write("\n".join(rows) + "\n")


CONFIG = """# cell-track inference (benchmarks/bench_cell_inference.py): tracks of {n_cells} cells
[grid]
kind = "torus"
n = {fit_n}

[data]
tracks = "tracks.csv"
length_unit = "um"
time_unit = "min"
length_scale = {length_scale!r}
time_scale = {time_scale!r}

[basis]
max_order = 1
n_time = 1
components = "shear"

[model]
gamma_t1 = 0.0
mechanics = true
bulk_modulus = {bulk!r}

[fit]
max_iter = 100
"""


def one(n_cells, a, out):
    os.makedirs(out, exist_ok=True)
    rng = np.random.default_rng(a.seed + 1)
    grid, basis, p = drive(a.amplitude, a.seed)
    times = np.linspace(0.0, T, a.frames)
    t0 = time.perf_counter()
    gs, aspect_cont, maps = continuum_run(grid, basis, p, times)
    g_t = cells.metric_path(grid, times, gs)
    tis = cells.Tissue.from_metric(grid, lambda xi: g_t(xi, 0.0), n_cells=n_cells)
    if a.control:  # the continuum's own map at the cell labels: the fit's floor without the cells
        lab = jnp.asarray(tis.tiling.labels[:, 0] + 1j * tis.tiling.labels[:, 1])
        z = np.stack([np.asarray(m.interpolate(lab)) for m in maps], 1)  # (C, T)
        pos = np.stack([z.real, z.imag], -1)
        aspect, n_t1, t_cells = aspect_cont, "control", time.perf_counter() - t0
    else:
        tr = cells.simulate(tis, g_t, times, bulk_modulus=B, progress=a.verbose)
        t_cells = time.perf_counter() - t0
        if tr.stop != "t_end":
            print(f"| {tis.n_cells} | the cell run stopped: {tr.stop} at t = {tr.times[-1] if tr.times.size else 0} |")
            return
        aspect = np.array([np.linalg.norm(b[:, 0]) / np.linalg.norm(b[:, 1]) for b in tr.boxes])
        cells.save_trajectory(os.path.join(out, "cells.npz"), tr)
        n_t1 = tr.t1_count[-1]
        pos = continuum_gauge(tr)  # (T, C, 2)
        pos = np.transpose(pos, (1, 0, 2))  # (C, T, 2)
    C = pos.shape[0]
    # the cells against the continuum map at their labels, at the last frame (translation removed)
    lab = jnp.asarray(tis.tiling.labels[:, 0] + 1j * tis.tiling.labels[:, 1])
    zl, z0 = (np.asarray(maps[k].interpolate(lab)) for k in (-1, 0))
    cl = pos[:, -1, 0] + 1j * pos[:, -1, 1]
    pos_err = np.sqrt(np.mean(np.abs((cl - cl.mean()) - (zl - zl.mean())) ** 2))
    pos_disp = np.sqrt(np.mean(np.abs((zl - zl.mean()) - (z0 - z0.mean())) ** 2))
    keep = np.sort(rng.choice(C, size=min(C, a.tracked), replace=False))
    pos = pos[keep]
    disp = np.sqrt(np.mean(np.sum((pos - pos[:, :1]) ** 2, -1)[:, 1:]))
    sigma = a.noise * disp
    obs = pos + sigma * rng.standard_normal(pos.shape)
    mask = rng.uniform(size=pos.shape[:2]) > 0.2
    mask[mask.sum(axis=1) < 2, :2] = True
    write_trackmate(os.path.join(out, "tracks.csv"), obs * LENGTH_SCALE, mask, times * TIME_SCALE, 20, rng)
    cfg = os.path.join(out, "cells.toml")
    with open(cfg, "w") as fh:
        fh.write(CONFIG.format(n_cells=tis.n_cells, fit_n=a.fit_n, length_scale=LENGTH_SCALE, time_scale=TIME_SCALE,
                               bulk=B))
    t1 = time.perf_counter()
    res = subprocess.run([sys.executable, "-m", "activesolid_jax.cli", "infer", cfg, "--out", os.path.join(out, "fit"),
                          "--force"], capture_output=True, text=True)
    t_fit = time.perf_counter() - t1
    if res.returncode != 0:
        print(res.stdout[-2000:], res.stderr[-2000:])
        raise SystemExit(f"activesolid infer failed ({res.returncode})")
    s = json.load(open(os.path.join(out, "fit", "summary.json")))
    q = np.asarray(s["coefficients"])  # in 1/time_scale: simulation units
    sd = np.asarray(s["coefficient_std"])
    pt = np.asarray(p)
    err = float(np.sqrt(basis.amplitude(jnp.asarray(q - pt)) / basis.amplitude(jnp.asarray(pt))))
    within = float(np.mean(np.abs(q - pt) < 2 * sd))
    dev = np.max(np.abs(aspect / aspect_cont - 1))
    print(f"| {tis.n_cells} | {n_t1} | {aspect[-1]:.4f} ({aspect_cont[-1]:.4f}), {dev:.1e} | "
          f"{pos_err / pos_disp:.2%} | "
          f"{len(keep)} × {a.frames} ({int(mask.sum())} positions) | "
          f"{sigma * LENGTH_SCALE:.2f} µm | {err:.2%} | {within:.2f} | {s.get('iterations')} | {t_cells:.0f} | "
          f"{t_fit:.0f} |", flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cells", default="100,1000")
    ap.add_argument("--out", required=True)
    ap.add_argument("--amplitude", type=float, default=0.2)
    ap.add_argument("--frames", type=int, default=11)
    ap.add_argument("--tracked", type=int, default=1000, help="cells whose tracks are kept")
    ap.add_argument("--noise", type=float, default=0.01, help="noise per coordinate, × the RMS displacement")
    ap.add_argument("--fit-n", type=int, default=12)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--verbose", action="store_true")
    ap.add_argument("--control", action="store_true", help="tracks from the continuum map at the cell labels instead")
    a = ap.parse_args()
    print("| cells N | T1s | aspect ratio at the end (continuum), largest relative difference | cells against the "
          "continuum map at the end, RMS / RMS displacement | tracks × frames (positions) | noise σ | error in m (L2) | "
          "within 2σ | iterations | cell run [s] | fit [s] |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for n in (int(x) for x in a.cells.split(",")):
        one(n, a, os.path.join(a.out, f"cells_{n}"))


if __name__ == "__main__":
    main()
