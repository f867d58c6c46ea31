"""``activesolid plot RESULT``, ``examples`` and ``info``."""

from __future__ import annotations

import json
import os
import sys

import numpy as np

from ._common import _enable_x64, _make_grid


def _examples(args) -> int:
    from activesolid_jax._results.config import example_dir, examples

    d = example_dir()
    print(f"example configs in {d}:")
    for name in examples():
        with open(os.path.join(d, name)) as f:
            first = f.readline().lstrip("# ").strip()
        print(f"  {name:32s} {first}")
    print("run one with e.g. `activesolid run <path>/run_convergent_extension.toml --out DIR`")
    return 0


def _plot(args) -> int:
    """Re-plot any result the command line writes: a result directory of ``demo``, ``run``,
    ``design``, ``sweep`` or ``infer``, or one of their files (``trajectory*.npz``/``.nc``,
    ``sweep.nc``, ``inference.nc``); disk and torus runs alike."""
    _enable_x64()
    src = os.path.abspath(args.result)
    if not os.path.exists(src):
        print(f"error: {args.result}: no such file or directory", file=sys.stderr)
        return 2
    out = os.path.abspath(args.out) if args.out else (src if os.path.isdir(src) else os.path.dirname(src))
    try:
        os.makedirs(out, exist_ok=True)
    except OSError as err:
        print(f"error: --out {args.out}: cannot create the directory ({err.strerror})", file=sys.stderr)
        return 2

    def has(name):
        return os.path.isdir(src) and os.path.exists(os.path.join(src, name))

    try:
        if has("trajectory_t1.npz") and has("trajectory_no_t1.npz"):
            return _plot_demo(src, out)
        if has("inference.nc") or (src.endswith(".nc") and _nc_kind(src) == "inference"):
            return _plot_inference_file(os.path.join(src, "inference.nc") if os.path.isdir(src) else src, out)
        if has("sweep.nc") or (src.endswith(".nc") and _nc_kind(src) == "sweep"):
            return _plot_sweep_file(os.path.join(src, "sweep.nc") if os.path.isdir(src) else src, out)
        if has("params.npy") and has("config.json"):
            return _plot_design_dir(src, out)
        for name in ("trajectory.npz", "trajectory.nc"):
            if has(name):
                status = _plot_run_file(os.path.join(src, name), out)
                if status == 0 and has("cells.npz"):  # a run with a [cells] stage: its cells too
                    status = _plot_cells_file(os.path.join(src, "cells.npz"), out)
                return status
        if os.path.isfile(src) and src.endswith(".npz") and _is_cell_run(src):
            return _plot_cells_file(src, out)
        if os.path.isfile(src) and (src.endswith(".npz") or src.endswith(".nc")):
            return _plot_run_file(src, out)
    except (OSError, KeyError, ValueError) as err:
        print(f"error: {args.result}: cannot be re-plotted ({err})", file=sys.stderr)
        return 2
    print(f"error: {args.result}: not a result of the command line (expected a result directory, a trajectory "
          ".npz/.nc, sweep.nc or inference.nc)", file=sys.stderr)
    return 2


def _is_cell_run(path) -> bool:
    """Whether an ``.npz`` is a cell run (``cells.save_trajectory``: vertices and centroids,
    no continuum grid)."""
    with np.load(path) as z:
        return "vertices" in z.files and "centroids" in z.files and "grid" not in z.files


def _plot_cells_file(path, out):
    """``cells.npz`` (a cell run of ``run``'s ``[cells]`` stage, or ``cells.save_trajectory``):
    the tiling at the last saved time and the T1 count and aspect ratio over time."""
    from activesolid_jax import cells
    from activesolid_jax.plotting import plot_cell_trajectory

    run = cells.load_trajectory(path)
    png = os.path.join(out, os.path.splitext(os.path.basename(path))[0] + ".png")
    plot_cell_trajectory(run, png)
    print(f"wrote {png}")
    return 0


def _nc_kind(path):
    import xarray as xr

    with xr.open_dataset(path) as ds:
        if "m" in ds and ("observed_x" in ds or "observed_u" in ds):
            return "inference"
        if "g" in ds and ("w_re" in ds or "w" in ds):
            return "trajectory"
    return "sweep"


def _plot_demo(src, out):
    import activesolid_jax as asj
    from activesolid_jax.plotting import animate_boundary, plot_convergent_extension

    trajs = [asj.load_trajectory(os.path.join(src, f"trajectory_{k}.npz")) for k in ("t1", "no_t1")]
    png, gif = os.path.join(out, "replot.png"), os.path.join(out, "replot.gif")
    plot_convergent_extension(trajs[0], trajs[1], png)
    animate_boundary(trajs[0], gif)
    print(f"wrote {png} and {gif}")
    return 0


def _plot_run_file(path, out):
    import activesolid_jax as asj
    from activesolid_jax.plotting import animate_boundary, plot_state, plot_trajectory

    traj = asj.load_trajectory(path) if path.endswith(".npz") else asj.load_trajectory_netcdf(path)
    png, state = os.path.join(out, "replot.png"), os.path.join(out, "replot_state.png")
    plot_trajectory(traj, png)
    plot_state(traj, state)
    files = [png, state]
    if traj.grid.n_rims:  # the animation follows the tissue's edge
        gif = os.path.join(out, "replot.gif")
        animate_boundary(traj, gif)
        files.append(gif)
    print(f"wrote {', '.join(files)}")
    return 0


def _plot_sweep_file(path, out):
    import xarray as xr

    from activesolid_jax.plotting import plot_phase_diagram

    with xr.open_dataset(path) as ds:
        ds = ds.load()
    var = "max_tension_anisotropy" if "max_tension_anisotropy" in ds else next(iter(ds.data_vars))
    dims = [d for d in ds[var].dims]
    png = os.path.join(out, "replot.png")
    plot_phase_diagram(ds, var, png, x=dims[-1] if len(dims) > 1 else None, y=dims[0] if len(dims) > 1 else None)
    print(f"wrote {png}")
    return 0


def _plot_design_dir(src, out):
    with open(os.path.join(src, "config.json")) as f:
        cfg = json.load(f)
    params = np.load(os.path.join(src, "params.npy"))
    import equinox as eqx
    import jax.numpy as jnp

    import activesolid_jax as asj
    from activesolid_jax.plotting import plot_design

    d = cfg["design"]
    png = os.path.join(out, "replot.png")
    if d["problem"] != "shape":
        grid = _make_grid(cfg)
        basis = asj.FourierRate(grid, d["max_order"])
        summary = json.load(open(os.path.join(src, "summary.json")))
        plot_design(None, None, png, losses=summary.get("losses", [summary.get("loss", np.nan)]),
                    title="flow inference", m=np.asarray(basis(jnp.asarray(params), 0.0)), nodes=grid.xi)
        print(f"wrote {png}")
        return 0
    grid = _make_grid(cfg)
    target = asj.ellipse_curve(d["aspect_ratio"]) if d["target"] == "ellipse" else \
        asj.bean_curve(d["dent"], d["elongation"])
    prob = asj.ShapeDesign(grid, target, max_order=d["max_order"], T=d["T"], n_steps=d["n_steps"], rigid=d["rigid"])
    boundary = np.asarray(asj.upsample_closed_curve(eqx.filter_jit(prob.boundary)(jnp.asarray(params)), 256))
    plot_design(boundary, np.asarray(target), png, rigid=d["rigid"], drive=(_designed_m(prob, params), grid.xi))
    print(f"wrote {png}")
    return 0


def _designed_m(prob, params):
    """The designed drive ``m`` on the grid at the start (for the map in ``design.png``)."""
    import jax.numpy as jnp

    return np.asarray(prob.basis(jnp.asarray(params), 0.0))


def _plot_inference_file(path, out):
    import xarray as xr

    from activesolid_jax.plotting import plot_inference, plot_velocity_inference

    with xr.open_dataset(path) as ds:
        ds = ds.load()
    lu, tu = ds.attrs.get("length_unit", ""), ds.attrs.get("time_unit", "")
    nodes = ds["node_x"].values + 1j * ds["node_y"].values
    times = ds["t"].values
    png = os.path.join(out, "replot.png")
    summary_path = os.path.join(os.path.dirname(path), "summary.json")
    holdout = json.load(open(summary_path)).get("holdout") if os.path.exists(summary_path) else None
    if "observed_x" in ds:
        obs = ds["observed_x"].values + 1j * ds["observed_y"].values
        pred = ds["predicted_x"].values + 1j * ds["predicted_y"].values
        res = np.hypot(ds["residual_x"].values, ds["residual_y"].values)
        outline = (ds["outline_x"].values + 1j * ds["outline_y"].values) if "outline_x" in ds else None
        held = ds["held_out"].values if "held_out" in ds.coords else None
        plot_inference((obs, pred, np.isfinite(obs), res), (nodes, ds["m"].values[-1], ds["m_std"].values[-1], times),
                       png, units=(lu, f"1/{tu}", tu), outline=outline, held_out=held, holdout=holdout)
    else:
        pts = ds["point_x"].values + 1j * ds["point_y"].values
        obs = ds["observed_u"].values + 1j * ds["observed_v"].values
        pred = ds["predicted_u"].values + 1j * ds["predicted_v"].values
        res = np.hypot(ds["residual_u"].values, ds["residual_v"].values)
        plot_velocity_inference(pts, (obs, pred, np.isfinite(obs), res),
                                (nodes, ds["m"].values[-1], ds["m_std"].values[-1], times), png,
                                units=(lu, f"{lu}/{tu}", f"1/{tu}"))
    print(f"wrote {png}")
    return 0


def _info(args) -> int:
    import jax

    import activesolid_jax as asj

    print(f"activesolid_jax {asj.__version__}")
    print(f"jax {jax.__version__}; devices: {jax.devices()}; x64 enabled: {jax.config.jax_enable_x64}")
    return 0
