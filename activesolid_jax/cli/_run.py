"""``activesolid run CONFIG``: a forward simulation, and the cell model alongside it (``[cells]``)."""

from __future__ import annotations

import dataclasses
import os
import sys
import time

import numpy as np

from ._common import _initial_metrics, _load, _make_grid, _make_model, _material, _out_dir, _provenance, _quick, _resolved_config, _write_json


def _run(args) -> int:
    t_command = time.perf_counter()  # "done in" is the whole command's wall time
    cfg = _load(args, "run")
    if cfg is None:
        return 2
    if args.quick:
        _quick(cfg, "run")
    import numpy as np

    import activesolid_jax as asj
    from activesolid_jax.plotting import animate_boundary, plot_state, plot_trajectory

    out = _out_dir(args, cfg, "activesolid-run")
    if out is None:
        return 2
    grid = _make_grid(cfg)
    model = _make_model(cfg, grid)
    t = cfg["time"]
    ts = np.linspace(0.0, t["t_end"], t["n_saves"])
    g0, a0 = _initial_metrics(cfg, grid)
    ck = os.path.join(out, "checkpoint.npz")
    t0 = time.perf_counter()
    partial = False
    print(f"run: {cfg['grid']['kind']} grid {grid.shape}, t_end = {t['t_end']} ...", flush=True)
    try:
        resume = bool(args.resume) and os.path.exists(ck)
        if args.resume and not resume:
            print(f"run: --resume: no checkpoint in {out}; starting from t = 0", file=sys.stderr, flush=True)
        traj = asj.simulate(grid, g0, a0, model=model, ts=ts, rtol=t["rtol"], atol=t["atol"], checkpoint=ck,
                            resume=resume,
                            progress="bar")
    except KeyboardInterrupt:
        partial = True
        print("interrupted: writing the states saved so far", file=sys.stderr, flush=True)
        if not os.path.exists(ck):
            print("error: interrupted before the first saved time; nothing to write", file=sys.stderr)
            return 130
        traj = asj.simulate(grid, g0, a0, model=model, ts=ts, checkpoint=ck, resume=True, max_segments=0,
                            progress=False)
    except asj.SimulationError as err:
        partial = True
        print(f"error: {err}", file=sys.stderr)
        traj = err.trajectory
    asj.save_trajectory_netcdf(os.path.join(out, "trajectory.nc"), traj, {"partial": int(partial)})
    asj.save_trajectory(os.path.join(out, "trajectory.npz"), traj)
    _write_json(out, "config.json", _resolved_config(cfg))
    _write_json(out, "provenance.json", _provenance())
    png = os.path.join(out, "trajectory.png")
    plot_trajectory(traj, png)
    state_png = os.path.join(out, "state.png")
    plot_state(traj, state_png)
    files = [png, state_png]
    if cfg["output"]["animation"]:
        gif = os.path.join(out, "boundary.gif")
        animate_boundary(traj, gif)
        files.append(gif)
    if os.path.exists(ck) and not partial:
        os.remove(ck)
    summary = {"partial": partial, "t_reached": float(np.asarray(traj.ts)[-1]),
               "continuum_seconds": time.perf_counter() - t0, "steps": [int(x) for x in np.asarray(traj.num_steps)]}
    summary["aspect_ratio"] = float(grid.aspect_ratio(np.asarray(traj.boundary[-1])))
    summary["max_tension_anisotropy"] = float(np.max(np.abs(np.asarray(traj.mu_zeta_z[-1]))))
    summary["worst_resolution"] = float(traj.worst_resolution)
    interrupted = False
    if cfg["cells"]["n_cells"] and not partial:
        summary["cells"] = _run_cells(cfg, grid, traj, out, files)
        interrupted = summary["cells"]["stop"] == "interrupted"
        summary["partial"] = interrupted
    summary["seconds"] = time.perf_counter() - t_command  # the command's wall time, every stage included
    _write_json(out, "summary.json", summary)
    if interrupted:
        print(f"interrupted during the cells stage: wrote the continuum result and the {summary['cells']['saved']} "
              "cell states saved before it (partial: true)", file=sys.stderr)
        return 130
    print(f"{'partial result' if partial else 'done'} in {summary['seconds']:.1f} s: aspect ratio "
          f"{summary['aspect_ratio']:.3f}; wrote {', '.join(files)} and trajectory.nc")
    return 130 if partial and not os.path.exists(os.path.join(out, "trajectory.nc")) else (1 if partial else 0)


def _run_cells(cfg, grid, traj, out, files) -> dict:
    """The ``[cells]`` stage of ``run``: a tissue of about ``cells.n_cells`` cells whose
    tensions follow the continuum run's ``g(t)`` at every saved time (``cells.simulate``,
    quasi-static, with T1s), against the continuum's aspect ratio; writes ``cells.npz``,
    ``cell_tracks.csv`` (centroid tracks, the CSV ``activesolid infer`` reads) and ``cells.png``."""
    import warnings

    from activesolid_jax import cells
    from activesolid_jax.plotting import plot_cell_trajectory

    c = cfg["cells"]
    ts = np.asarray(traj.ts)
    drive = cells.metric_path(grid, ts, traj.g)
    # where the domain has a rim: the run's. A free rim is the run's condition, its cable Γ and
    # bending K included (the rim edges pull with half the metric's tension across the rim plus Γ);
    # a clamped rim holds the rim vertices where the continuum's Clamped does
    rim, rim_tension = cells.rim_from_options(grid, _make_model(cfg, grid).options)
    material = _material(cfg)
    tissue = cells.Tissue.from_metric(grid, lambda xi: drive(xi, ts[0]), n_cells=c["n_cells"], p0=material.p0,
                                      rim_tension=rim_tension)
    print(f"run: cells: {tissue.n_cells} cells follow g(t) at the {ts.size} saved times (T1s "
          f"{'on' if c['t1'] else 'off'}) ...", flush=True)
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ctr = cells.simulate(tissue, drive, ts, material, t1=c["t1"],
                             t1_threshold=c["t1_threshold"], progress=True, **rim)
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr, flush=True)
    cells.save_trajectory(os.path.join(out, "cells.npz"), ctr)
    tracks = os.path.join(out, "cell_tracks.csv")
    if ctr.times.size:
        cells.write_tracks(tracks, ctr, length_scale=c["track_length_scale"], time_scale=c["track_time_scale"])
    cont = [float(grid.aspect_ratio(np.asarray(traj.boundary[k]))) for k in range(ts.size)]
    aspect = [float(a) for a in ctr.aspect_ratio()]
    png = os.path.join(out, "cells.png")
    if ctr.times.size:
        tau = dataclasses.replace(tissue, tiling=ctr.tiling).with_metric(lambda xi: drive(xi, ctr.times[-1])).tensions
        plot_cell_trajectory(ctr, png, tensions=tau, continuum_times=ts, continuum_aspect=cont)
        files.append(png)
    k = ctr.times.size - 1
    res = {"n_cells": tissue.n_cells, "stop": ctr.stop, "saved": int(ctr.times.size), "t_reached": float(ctr.times[-1]) if k >= 0 else None,
           "t1_count": int(ctr.t1_count[-1]) if k >= 0 else 0, "seconds": time.perf_counter() - t0,
           "aspect_ratio": aspect[-1] if k >= 0 else None,
           "aspect_ratio_continuum": cont[k] if k >= 0 else None,
           "aspect_ratio_relative_difference": abs(aspect[-1] / cont[k] - 1) if k >= 0 else None}
    t_txt = "none" if res["t_reached"] is None else f"{res['t_reached']:g}"
    print(f"run: cells: {res['stop']} at t = {t_txt}, {res['t1_count']} T1s, aspect ratio "
          f"{res['aspect_ratio']} (continuum {res['aspect_ratio_continuum']}); wrote cells.npz, cell_tracks.csv",
          flush=True)
    return res
