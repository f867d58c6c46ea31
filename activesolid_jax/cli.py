"""The ``activesolid`` command line (the edge of the package; physics never imports it).

Subcommands: ``demo`` (convergent extension of a disk tissue with and without T1s;
``--statics`` for the free curved disk statics example), ``run CONFIG.toml`` (a forward
simulation), ``design CONFIG.toml`` (inverse design or flow inference), ``sweep
CONFIG.toml`` (a batch sweep and phase diagram), ``examples`` (the shipped configs),
``plot`` (re-plot a saved result) and ``info``.

A result directory holds the data (netCDF through xarray, plus ``.npz``), the resolved
config (``config.json``), provenance (package version, git revision, JAX version and
devices) and the figures. Files are written atomically and an existing result is
never overwritten without ``--force``. Ctrl-C during ``run`` leaves a valid partial
result (the states saved so far), marked ``"partial": true`` in ``summary.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

import numpy as np

from ._atomic import atomic_path


def _enable_x64():
    """float64, and JAX's persistent compilation cache under the user's cache directory
    (``$XDG_CACHE_HOME/activesolid_jax/jax``, default ``~/.cache/...``; the environment variable
    ``ACTIVESOLID_JAX_CACHE`` names another directory, or switches it off when empty): a second
    run of the same command loads its compiled programs instead of compiling them again."""
    import jax

    jax.config.update("jax_enable_x64", True)
    default = os.path.join(os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"),
                           "activesolid_jax", "jax")
    cache = os.environ.get("ACTIVESOLID_JAX_CACHE", default)
    if cache:
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def _demo(args) -> int:
    if args.statics:
        return _demo_statics(args)
    return _demo_convergent_extension(args)


def _prepare_out(args):
    """The output directory, made if needed; None (after a one-line error) if it is a file,
    cannot be made or written, or already holds a result (without --force or --resume)."""
    out = os.path.abspath(args.out)
    if os.path.exists(out) and not os.path.isdir(out):
        print(f"error: --out {args.out}: is a file, not a directory", file=sys.stderr)
        return None
    resume = getattr(args, "resume", False)
    if os.path.exists(os.path.join(out, "summary.json")) and not (args.force or resume):
        hint = " or --resume to continue it" if any(
            os.path.exists(os.path.join(out, c)) for c in ("checkpoint.npz", "design_state.eqx")) else ""
        print(f"error: {out} already holds a result; pass --force to overwrite{hint}", file=sys.stderr)
        return None
    try:
        os.makedirs(out, exist_ok=True)
    except OSError as err:
        print(f"error: --out {args.out}: cannot create the directory ({err.strerror})", file=sys.stderr)
        return None
    if not os.access(out, os.W_OK | os.X_OK):
        print(f"error: --out {args.out}: the directory is not writable", file=sys.stderr)
        return None
    return out


def _demo_convergent_extension(args) -> int:
    """Convergent extension of a disk tissue with and without T1s (the default demo)."""
    _enable_x64()
    import numpy as np

    import activesolid_jax as asj
    from activesolid_jax.plotting import animate_boundary, plot_convergent_extension

    out = _prepare_out(args)
    if out is None:
        return 2
    nr, nt = (16, 32) if args.quick else (20, 40)
    t_end = 1.5 if args.quick else 3.0
    ts = np.linspace(0.0, t_end, 4 if args.quick else 7)
    grid = asj.DiskGrid(nr, nt)
    t0 = time.perf_counter()
    runs = {}
    for k, (name, gamma) in enumerate((("t1", 1.0), ("no_t1", 0.0))):
        print(f"[{k + 1}/3] convergent extension on a {nr}x{nt} disk, gamma_T1 = {gamma} ...", flush=True)
        g0, a0, model = asj.convergent_extension(grid, rate=0.5, gamma_t1=gamma)
        runs[name] = asj.simulate(grid, g0, a0, model=model, ts=ts, progress="bar")
        asj.save_trajectory(os.path.join(out, f"trajectory_{name}.npz"), runs[name])
        asj.save_trajectory_netcdf(os.path.join(out, f"trajectory_{name}.nc"), runs[name])
    print("[3/3] writing figures ...", flush=True)
    png = os.path.join(out, "convergent_extension.png")
    plot_convergent_extension(runs["t1"], runs["no_t1"], png)
    gif = os.path.join(out, "convergent_extension.gif")
    animate_boundary(runs["t1"], gif)
    elapsed = time.perf_counter() - t0
    aspect = asj.shape_aspect_ratio(np.asarray(runs["t1"].w[-1][0]))
    mu_t1 = float(np.max(np.abs(np.asarray(runs["t1"].mu_zeta_z[-1]))))
    mu_no = float(np.max(np.abs(np.asarray(runs["no_t1"].mu_zeta_z[-1]))))
    summary = {"grid": [nr, nt], "t_end": t_end, "aspect_ratio": aspect, "tension_anisotropy_with_t1": mu_t1,
               "tension_anisotropy_without_t1": mu_no, "steps": [int(x) for x in np.asarray(runs["t1"].num_steps)],
               "seconds": elapsed,
               "worst_resolution": max(float(r.worst_resolution) for r in runs.values())}
    _write_json(out, "summary.json", summary)
    print(f"done in {elapsed:.1f} s: final shape aspect ratio {aspect:.3f}; max tension anisotropy "
          f"{mu_t1:.3f} with T1s, {mu_no:.3f} without; wrote {png}, {gif}")
    return 0


def _demo_statics(args) -> int:
    _enable_x64()
    import jax.numpy as jnp
    import numpy as np

    import activesolid_jax as asj
    from activesolid_jax.plotting import plot_disk_statics

    out = _prepare_out(args)
    if out is None:
        return 2
    nr, nt = (16, 32) if args.quick else (24, 48)
    t0 = time.perf_counter()
    grid = asj.DiskGrid(nr, nt)
    xi = grid.xi
    # a curved tension manifold (spherical cap, K = 1/R²) with an anisotropic band along ξ1,
    # as in a germband: tension anisotropy s(ξ) = 0.3 exp(-(ξ2/0.6)²)
    R = 1.6

    def metric(xi):
        zeta = jnp.stack([xi.real, xi.imag], -1)
        g_cap = jnp.eye(2) + zeta[..., :, None] * zeta[..., None, :] / (R**2 - jnp.abs(xi) ** 2)[..., None, None]
        band = 0.3 * jnp.exp(-((xi.imag / 0.6) ** 2))
        S = jnp.stack([jnp.sqrt(1 + band), jnp.sqrt(1 - band)], -1)
        return S[..., :, None] * g_cap * S[..., None, :]

    g = metric(xi)
    print(f"[1/3] natural isothermal coordinates on a {nr}x{nt} disk grid ...", flush=True)
    z = asj.isothermal_coordinates(grid, g)
    print(f"      Beltrami residual {float(z.residual):.1e}", flush=True)
    print("[2/3] nonlinear force balance (B = 2, free boundary; refined until resolved) ...", flush=True)
    eq = asj.equilibrium(grid, metric, bulk_modulus=2.0, options=asj.DiskOptions(refine=True, max_grid=(4 * nr, 4 * nt)))
    for n_r, n_t, est, _ in eq.refinement:
        print(f"      {n_r}x{n_t} grid: resolution estimate {est:.1e}", flush=True)
    print(f"      {int(eq.num_steps)} Newton steps, force residual {float(eq.residual):.1e}, "
          f"traction residual {float(eq.boundary_residual):.1e} ({eq.refinement_stop})", flush=True)
    if eq.w.grid.shape != grid.shape:  # refined: the reference map on the final grid too
        grid = eq.w.grid
        xi, g = grid.xi, metric(grid.xi)
        z = asj.isothermal_coordinates(grid, g)
        nr, nt = grid.shape
    aspect = asj.shape_aspect_ratio(np.asarray(eq.w.boundary_curve(256)))
    print("[3/3] writing figure and arrays ...", flush=True)
    png = os.path.join(out, "statics.png")
    plot_disk_statics(z.values, eq.w.values, eq.pressure, eq.total_stress, png)
    with atomic_path(os.path.join(out, "statics.npz"), ".npz") as tmp:
        np.savez(tmp, z=np.asarray(z.values), w=np.asarray(eq.w.values), pressure=np.asarray(eq.pressure),
                 total_stress=np.asarray(eq.total_stress), g=np.asarray(g), xi=np.asarray(xi))
    elapsed = time.perf_counter() - t0
    summary = {"grid": [nr, nt], "aspect_ratio": aspect, "force_residual": float(eq.residual),
               "traction_residual": float(eq.boundary_residual), "newton_steps": int(eq.num_steps),
               "seconds": elapsed}
    _write_json(out, "summary.json", summary)
    print(f"done in {elapsed:.1f} s: final shape aspect ratio {aspect:.4f}; wrote {png}")
    return 0


def _provenance():
    import subprocess

    import jax

    import activesolid_jax as asj

    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=os.path.dirname(__file__), capture_output=True,
                             text=True, timeout=10).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):  # pragma: no cover
        rev = None
    return {"activesolid_jax": asj.__version__, "git_revision": rev, "jax": jax.__version__,
            "devices": [str(d) for d in jax.devices()], "x64": bool(jax.config.jax_enable_x64)}


def _load(args, command):
    from activesolid_jax._config import ConfigError, example_dir, load_config

    if args.config is None:
        print(f"error: `activesolid {command}` needs a CONFIG.toml; the shipped examples are in {example_dir()} "
              "(`activesolid examples` lists them; copy one and edit it)", file=sys.stderr)
        return None
    if not os.path.exists(args.config) and os.sep not in args.config:
        # a shipped example by name: `activesolid infer infer_disk_tracks`
        name = args.config if args.config.endswith(".toml") else args.config + ".toml"
        if os.path.exists(os.path.join(example_dir(), name)):
            args.config = os.path.join(example_dir(), name)
    try:
        cfg = load_config(args.config, command)
    except ConfigError as err:
        print(f"error: {args.config}: {err}", file=sys.stderr)
        return None
    if cfg.get("model", {}).get("boundary") == "clamped" and cfg.get("grid", {}).get("kind") != "disk":
        print(f"error: {args.config}: `model.boundary` = 'clamped' needs a grid with a boundary "
              "(`grid.kind` = 'disk'); the torus has none", file=sys.stderr)
        return None
    if cfg["precision"]["dtype"] == "float64":
        _enable_x64()
    dev = cfg["precision"]["device"]
    if dev != "default":
        import jax

        try:
            jax.config.update("jax_default_device", jax.devices(dev)[0])
        except RuntimeError:
            print(f"error: {args.config}: `precision.device` = {dev!r} is not available here "
                  f"(devices: {jax.devices()})", file=sys.stderr)
            return None
    return cfg


def _initial_metrics(cfg, grid):
    import jax.numpy as jnp

    m = cfg["metrics"]
    s = m["anisotropy"] if m["g0"] == "anisotropic" else 0.0
    g0 = jnp.broadcast_to(jnp.diag(jnp.array([1.0 + s, 1.0 - s])), grid.shape + (2, 2))
    a0 = g0 if m["a0"] == "same" else jnp.broadcast_to(jnp.eye(2), grid.shape + (2, 2))
    return g0, a0


def _out_dir(args, cfg, default):
    out = args.out or cfg["output"]["dir"] or default
    args.out = out
    return _prepare_out(args)


def _make_grid(cfg):
    import activesolid_jax as asj

    g = cfg["grid"]
    return asj.DiskGrid(g["n_r"], g["n_theta"]) if g["kind"] == "disk" else asj.PeriodicGrid(g["n"], g["length"])


def _make_model(cfg, grid, rate=None, gamma_t1=None):
    import jax.numpy as jnp

    import activesolid_jax as asj

    d, m = cfg["drive"], cfg["model"]
    rate = d["rate"] if rate is None else rate
    gamma = m["gamma_t1"] if gamma_t1 is None else gamma_t1
    if d["kind"] == "convergent_extension":
        band = jnp.exp(-((grid.xi.imag / d["band_width"]) ** 2))
        mfield = asj.rate_from_complex(2 * rate * band + 0j * grid.xi.real, 0.0)
    else:
        mfield = jnp.diag(jnp.stack([jnp.asarray(rate, float), -jnp.asarray(rate, float)]))
    from activesolid_jax._domain import domain_of

    return asj.ActiveSolid(m=mfield, gamma_t1=gamma, t1_yield=m["t1_yield"], t1_width=m["t1_width"],
                           passive_t1=m["passive_t1"], beta=m["beta"], bulk_modulus=m["bulk_modulus"], p0=m["p0"],
                           mechanics=m["mechanics"], options=domain_of(grid).options_from_config(m, grid))


def _write_json(out, name, obj):
    with atomic_path(os.path.join(out, name), ".json") as tmp, open(tmp, "w") as f:
        json.dump(obj, f, indent=2)


def _run(args) -> int:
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
               "seconds": time.perf_counter() - t0, "steps": [int(x) for x in np.asarray(traj.num_steps)]}
    summary["aspect_ratio"] = float(grid.aspect_ratio(np.asarray(traj.boundary[-1])))
    summary["max_tension_anisotropy"] = float(np.max(np.abs(np.asarray(traj.mu_zeta_z[-1]))))
    summary["worst_resolution"] = float(traj.worst_resolution)
    interrupted = False
    if cfg["cells"]["n_cells"] and not partial:
        summary["cells"] = _run_cells(cfg, grid, traj, out, files)
        interrupted = summary["cells"]["stop"] == "interrupted"
        summary["partial"] = interrupted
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

    c, m = cfg["cells"], cfg["model"]
    ts = np.asarray(traj.ts)
    drive = cells.metric_path(grid, ts, traj.g)
    bounded = grid.has_boundary
    # on the disk: the run's rim. A free rim's cable Γ is the cells' rim tension (Γ = 0: the
    # default, the tension the metric gives across the rim, which vanishes like the cell size);
    # a clamped rim holds the rim vertices on the unit circle, as the continuum's Clamped(ξ)
    rim_tension = m["line_tension"] if bounded and m["line_tension"] > 0 else None
    tissue = cells.Tissue.from_metric(grid, lambda xi: drive(xi, ts[0]), n_cells=c["n_cells"], p0=m["p0"],
                                      rim_tension=rim_tension)
    rim = ({"rim": m["boundary"], "rim_position": grid.xi[0] if m["boundary"] == "clamped" else None}
           if bounded else {})
    print(f"run: cells: {tissue.n_cells} cells follow g(t) at the {ts.size} saved times (T1s "
          f"{'on' if c['t1'] else 'off'}) ...", flush=True)
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ctr = cells.simulate(tissue, drive, ts, bulk_modulus=m["bulk_modulus"], t1=c["t1"],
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


def _design_cmd(args) -> int:
    cfg = _load(args, "design")
    if cfg is None:
        return 2
    if args.quick:
        _quick(cfg, "design")
    import equinox as eqx
    import numpy as np

    import activesolid_jax as asj
    from activesolid_jax.plotting import plot_design

    out = _out_dir(args, cfg, "activesolid-design")
    if out is None:
        return 2
    d = cfg["design"]
    grid = _make_grid(cfg)
    t0 = time.perf_counter()
    kw = dict(optimizer=d["optimizer"], learning_rate=d["learning_rate"], max_iter=d["max_iter"], ftol=d["ftol"],
              gtol=d["gtol"], checkpoint=os.path.join(out, "design_state.eqx"), log=True, log_every=5,
              resume=bool(args.resume) and os.path.exists(os.path.join(out, "design_state.eqx")))
    if d["problem"] == "shape":
        target = asj.ellipse_curve(d["aspect_ratio"]) if d["target"] == "ellipse" else \
            asj.bean_curve(d["dent"], d["elongation"])
        prob = asj.ShapeDesign(grid, target, max_order=d["max_order"], T=d["T"], n_steps=d["n_steps"],
                               rigid=d["rigid"])
        print(f"design: disk {grid.shape} -> {d['target']} by T = {d['T']}, {prob.basis.shape} coefficients ...",
              flush=True)
        res = asj.design(prob.loss, prob.basis.zeros(), **kw)
        err = prob.error(res.params)
        boundary = np.asarray(asj.upsample_closed_curve(eqx.filter_jit(prob.boundary)(res.params), 256))
        summary = {"problem": "shape", "target": d["target"], "boundary_error_over_diameter": err,
                   "aspect_ratio": asj.shape_aspect_ratio(boundary)}
        plot_design(boundary, np.asarray(target), os.path.join(out, "design.png"), rigid=d["rigid"],
                    title=f"{d['target']}: Hausdorff error {100 * err:.2f}% of the diameter",
                    m=_designed_m(prob, res.params), nodes=grid.xi)
    else:
        basis = asj.FourierRate(grid, d["max_order"])
        p_true = _twin_truth(basis)
        prob = asj.FlowInference(grid, basis, ts=[0.0, 0.5, 1.0], gamma_t1=cfg["model"]["gamma_t1"],
                                 bulk_modulus=cfg["model"]["bulk_modulus"], n_steps=d["n_steps"])
        prob = prob.with_twin_data(p_true, noise=d["noise"], seed=d["seed"])
        print(f"flow inference: torus {grid.shape}, {basis.shape} coefficients, noise {d['noise']} ...", flush=True)
        res = asj.design(prob.loss, basis.zeros(), **kw)
        m_err, u_err = prob.errors(res.params, p_true)
        summary = {"problem": "flow_inference", "relative_error_m": m_err, "relative_error_flow": u_err}
        plot_design(None, None, os.path.join(out, "design.png"), losses=res.losses,
                    title=f"flow inference: |m - m*|/|m*| = {100 * m_err:.1f}%",
                    m=np.asarray(basis(res.params, 0.0)), nodes=grid.xi)
    np.save(os.path.join(out, "params.npy"), np.asarray(res.params))
    summary.update({"partial": res.reason.startswith("interrupted"), "loss": res.loss,
                    "losses": [float(v) for v in np.asarray(res.losses)],
                    "iterations": int(len(res.losses)), "reason": res.reason,
                    "seconds": time.perf_counter() - t0})
    _write_json(out, "config.json", _resolved_config(cfg))
    _write_json(out, "provenance.json", _provenance())
    _write_json(out, "summary.json", summary)
    print("done: " + ", ".join(f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}"
                               for k, v in summary.items() if k != "losses"))
    return 0


def _twin_truth(basis):
    """The known drive of the twin experiment: a few low Fourier modes."""
    p = basis.zeros()
    idx = [(0, 0, 0.6), (1, 1, 0.3), (min(5, basis.n_modes - 1), 0, -0.25), (min(6, basis.n_modes - 1), 1, 0.2)]
    for mode, comp, v in idx:
        p = p.at[0, mode, comp].set(v)
    return p


def _sweep_cmd(args) -> int:
    cfg = _load(args, "sweep")
    if cfg is None:
        return 2
    if args.quick:
        _quick(cfg, "sweep")
    import jax.numpy as jnp
    import numpy as np

    import activesolid_jax as asj
    from activesolid_jax.plotting import plot_phase_diagram

    out = _out_dir(args, cfg, "activesolid-sweep")
    if out is None:
        return 2
    grid = _make_grid(cfg)
    t_end, rtol, atol = cfg["time"]["t_end"], cfg["time"]["rtol"], cfg["time"]["atol"]
    g0, a0 = _initial_metrics(cfg, grid)

    def observables(p):
        model = _make_model(cfg, grid, rate=p["rate"], gamma_t1=p["gamma_t1"])
        g, a = asj.integrate(grid, g0, a0, model=model, ts=jnp.array([0.0, t_end]), rtol=rtol, atol=atol)
        f = asj.derive_fields(grid, model, t_end, g[-1], a[-1])
        aspect = grid.aspect_ratio(f.boundary, n_points=128)
        return {"aspect_ratio": aspect, "max_tension_anisotropy": jnp.max(jnp.abs(f.mu_zeta_z)),
                "ok": f.ok.astype(float)}

    sw = cfg["sweep"]
    t0 = time.perf_counter()
    print(f"sweep: {len(sw['gamma_t1'])} x {len(sw['rate'])} runs on {grid.shape} ...", flush=True)
    ds = asj.sweep(observables, {"gamma_t1": sw["gamma_t1"], "rate": sw["rate"]}, chunk_size=sw["chunk_size"],
                   progress=True)
    with atomic_path(os.path.join(out, "sweep.nc"), ".nc") as tmp:
        ds.to_netcdf(tmp)
    png = os.path.join(out, "phase_diagram.png")
    plot_phase_diagram(ds, "max_tension_anisotropy", png, x="rate", y="gamma_t1",
                       label=f"max tension anisotropy |μ_ζ|z| at t = {t_end:g}")
    plot_phase_diagram(ds, "aspect_ratio", os.path.join(out, "phase_aspect_ratio.png"), x="rate", y="gamma_t1",
                       label=f"aspect ratio at t = {t_end:g}")
    _write_json(out, "config.json", _resolved_config(cfg))
    _write_json(out, "provenance.json", _provenance())
    summary = {"samples": int(ds["aspect_ratio"].size), "partial": bool(ds.attrs["partial"]),
               "seconds": time.perf_counter() - t0,
               "all_ok": bool(np.all(ds["ok"].values == 1)),
               "aspect_ratio": ds["aspect_ratio"].values.tolist()}
    _write_json(out, "summary.json", summary)
    print(f"done in {summary['seconds']:.1f} s: {summary['samples']} runs; wrote {png} and sweep.nc")
    return 0


def _examples(args) -> int:
    from activesolid_jax._config import example_dir, examples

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
                return _plot_run_file(os.path.join(src, name), out)
        if os.path.isfile(src) and (src.endswith(".npz") or src.endswith(".nc")):
            return _plot_run_file(src, out)
    except (OSError, KeyError, ValueError) as err:
        print(f"error: {args.result}: cannot be re-plotted ({err})", file=sys.stderr)
        return 2
    print(f"error: {args.result}: not a result of the command line (expected a result directory, a trajectory "
          ".npz/.nc, sweep.nc or inference.nc)", file=sys.stderr)
    return 2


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
    if traj.grid.has_boundary:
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
        g = cfg["grid"]
        grid = asj.PeriodicGrid(g["n"], g["length"])
        basis = asj.FourierRate(grid, d["max_order"])
        summary = json.load(open(os.path.join(src, "summary.json")))
        plot_design(None, None, png, losses=summary.get("losses", [summary.get("loss", np.nan)]),
                    title="flow inference", m=np.asarray(basis(jnp.asarray(params), 0.0)), nodes=grid.xi)
        print(f"wrote {png}")
        return 0
    g = cfg["grid"]
    grid = asj.DiskGrid(g["n_r"], g["n_theta"])
    target = asj.ellipse_curve(d["aspect_ratio"]) if d["target"] == "ellipse" else \
        asj.bean_curve(d["dent"], d["elongation"])
    prob = asj.ShapeDesign(grid, target, max_order=d["max_order"], T=d["T"], n_steps=d["n_steps"], rigid=d["rigid"])
    boundary = np.asarray(asj.upsample_closed_curve(eqx.filter_jit(prob.boundary)(jnp.asarray(params)), 256))
    plot_design(boundary, np.asarray(target), png, rigid=d["rigid"], m=_designed_m(prob, params), nodes=grid.xi)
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
        plot_inference(obs, pred, np.isfinite(obs), nodes, ds["m"].values[-1], ds["m_std"].values[-1], times, res,
                       png, length_unit=lu, rate_unit=f"1/{tu}", time_unit=tu, outline=outline, held_out=held,
                       holdout=holdout)
    else:
        pts = ds["point_x"].values + 1j * ds["point_y"].values
        obs = ds["observed_u"].values + 1j * ds["observed_v"].values
        pred = ds["predicted_u"].values + 1j * ds["predicted_v"].values
        res = np.hypot(ds["residual_u"].values, ds["residual_v"].values)
        plot_velocity_inference(pts, obs, pred, np.isfinite(obs), nodes, ds["m"].values[-1], ds["m_std"].values[-1],
                                times, res, png, length_unit=lu, velocity_unit=f"{lu}/{tu}", rate_unit=f"1/{tu}")
    print(f"wrote {png}")
    return 0


def _info(args) -> int:
    import jax

    import activesolid_jax as asj

    print(f"activesolid_jax {asj.__version__}")
    print(f"jax {jax.__version__}; devices: {jax.devices()}; x64 enabled: {jax.config.jax_enable_x64}")
    return 0


def _infer_cmd(args) -> int:
    """``activesolid infer CONFIG.toml``: fit the drive m(ξ, t) to observed cell tracks or a
    PIV field (the data's units in, the data's units out); the steps are in ``_cli_infer``."""
    t_start = time.perf_counter()
    print("infer: reading the config ...", file=sys.stderr, flush=True)
    cfg = _load(args, "infer")
    if cfg is None:
        return 2
    with _runtime_checks_as_nan():
        return _infer(args, cfg, t_start)


def _infer(args, cfg, t_start) -> int:
    from activesolid_jax._cli_infer import CommandError, Supervisor, load_data, write_partial_from_checkpoint

    if args.quick:
        _quick(cfg, "infer")
    grid = _make_grid(cfg)
    print("infer: reading and screening the data ...", file=sys.stderr, flush=True)
    try:
        prep = load_data(cfg, args.config, grid, drop_outliers=args.drop_outliers)
    except CommandError as err:
        print(f"error: {err}", file=sys.stderr)
        return err.code
    for note in prep.notes:
        print(f"infer: {note}", file=sys.stderr, flush=True)
    created = not os.path.exists(os.path.abspath(args.out or cfg["output"]["dir"] or "activesolid-infer"))
    out = _out_dir(args, cfg, "activesolid-infer")
    if out is None:
        return 2
    ck = os.path.join(out, "checkpoint.npz")
    if args.resume and not os.path.exists(ck):
        print(f"error: --resume: {out} holds no checkpoint.npz to resume from", file=sys.stderr)
        return 2
    if not args.resume and os.path.exists(ck):
        os.remove(ck)
        print(f"infer: discarded the checkpoint of an earlier fit in {out} (start over)", file=sys.stderr, flush=True)
    import activesolid_jax as asj
    from activesolid_jax._domain import domain_of

    d, b, f, m = cfg["data"], cfg["basis"], cfg["fit"], cfg["model"]
    data, units = prep.data, prep.units
    comps = ("shear",) if b["components"] == "shear" else ("shear", "trace")
    basis = domain_of(grid).rate_basis(grid, b["max_order"], n_time=b["n_time"],
                                       t_span=(0.0, float(data.times[-1])), components=comps)
    # noise: a length (tracks) or a velocity (PIV) in the data's units
    noise = None if d["noise"] is None else float(
        units.velocity(d["noise"]) if prep.piv else units.length(d["noise"]))
    cls = asj.VelocityInference if prep.piv else asj.TrackInference
    inf = cls(grid, basis, data, noise=noise, gamma_t1=m["gamma_t1"], mechanics=m["mechanics"],
              bulk_modulus=m["bulk_modulus"], smoothness=f["smoothness"], amplitude=f["amplitude"],
              rtol=f["rtol"], atol=f["atol"], g0=None if prep.shape is None else prep.shape.g0)
    if prep.shape is not None:
        print(f"infer: initial shape from the outline (Riemann map, {d['outline_modes']} modes): misfit "
              f"{prep.shape.misfit_rms * units.length_scale:.3g} {d['length_unit']} RMS, "
              f"{prep.shape.misfit_max * units.length_scale:.3g} max", file=sys.stderr, flush=True)
    n_tracks = int(np.asarray(data.positions).shape[0]) if not prep.piv else 0
    what = (f"{data.n_obs} PIV vectors x {data.times.size} frames" if prep.piv else
            f"{n_tracks} tracks x {data.times.size} frames ({data.n_obs} positions)")
    print(f"infer: {what} on a {cfg['grid']['kind']} grid {grid.shape}, {basis.shape} coefficients, "
          f"{f['method']} ...", flush=True)
    extra = {"screening": prep.screening}

    def on_stall(message):
        return write_partial_from_checkpoint(out, ck, message, extra)

    eta = _EtaMeter(f["max_iter"])
    with Supervisor(f["watchdog"], on_stall) as sup:
        sup.beat("compiling the model (first run only)")

        def progress(info):
            sup.beat(f"fitting (stage {info['stage']} of {info['n_stages']}, iteration {info['iteration']})",
                     eta.line(info))

        def stage_log(msg):
            sup.beat(msg, f"  {msg}")

        try:
            res = inf.fit(max_iter=f["max_iter"], method=f["method"], robust=f["robust"], checkpoint=ck,
                          resume=args.resume, callback=progress, on_stage=stage_log)
        except asj.FitError as err:
            sup.acknowledge()
            print(f"error: {prep.path}: {_name_failures(err, prep)}", file=sys.stderr)
            if created and os.path.isdir(out) and not os.listdir(out):
                os.rmdir(out)
            return 1
        except KeyboardInterrupt:
            sup.acknowledge()
            if os.path.exists(ck):  # between stages (e.g. compiling stage 2): the last checkpoint
                print(f"error: interrupted while {sup.stage}; " + on_stall(f"interrupted while {sup.stage}"),
                      file=sys.stderr)
                return 130
            print("error: interrupted before the first iteration; nothing to write", file=sys.stderr)
            if created and os.path.isdir(out) and not os.listdir(out):
                os.rmdir(out)
            return 130
        partial = bool(res.history.interrupted)
        if partial:
            sup.acknowledge()
        sup.beat("writing the results")
        try:
            summary = _write_inference(out, cfg, args, prep, inf, res, partial, t_start, extra)
        except KeyboardInterrupt:
            sup.acknowledge()
            print("error: interrupted while writing; " + on_stall("interrupted while writing"), file=sys.stderr)
            return 130
    if partial:
        print(f"partial result (interrupted): wrote summary.json, inference.nc; resume with "
              f"`activesolid infer {args.config} --out {out} --resume`", file=sys.stderr)
        return 130
    if os.path.exists(ck):
        os.remove(ck)
    unit = summary["unit"]
    print(f"done in {summary['seconds']:.1f} s: rms residual {summary['rms']:.3g} {unit} (noise "
          f"{summary['noise']:.3g}); wrote inference.nc, summary.json, inference.png")
    return 0


class _runtime_checks_as_nan:
    """Equinox's runtime checks (``eqx.error_if``, used by lineax and optimistix) return NaN
    inside this context instead of raising through a host callback. A compiled program that
    holds a host callback is never written to JAX's persistent compilation cache, so with the
    callbacks every ``infer`` compiled its model again; with NaNs the fit reports the failing
    tracks or frames by name (``FitError``). Equinox reads ``EQX_ON_ERROR`` once, at import,
    into ``equinox._errors.EQX_ON_ERROR``, which its checks consult when they are traced; the
    context sets and restores that value (``EQX_ON_ERROR`` set by the user wins). It covers the
    whole command: equinox caches its compiled check per shape, so a check traced before the
    switch (e.g. by the Riemann map of the outline) would keep its callback."""

    def __enter__(self):
        import equinox._errors as errors

        self.errors = errors
        self.old = getattr(errors, "EQX_ON_ERROR", None)
        if self.old == "raise" and "EQX_ON_ERROR" not in os.environ:
            errors.EQX_ON_ERROR = "nan"
        return self

    def __exit__(self, *exc):
        if self.old is not None:
            self.errors.EQX_ON_ERROR = self.old
        return False


class _EtaMeter:
    """One progress line per iteration: loss, step, time per iteration and an estimate of
    the time left in the stage (from the geometric decay of the loss decrease)."""

    def __init__(self, max_iter):
        self.max_iter, self.prev, self.dprev, self.t_prev, self.stage = max_iter, None, None, None, None

    def line(self, info):
        if info["stage"] != self.stage:
            self.stage, self.prev, self.dprev, self.t_prev = info["stage"], None, None, None
        loss, t = info["loss"], info["seconds"]
        per = None if self.t_prev is None else t - self.t_prev
        eta = ""
        if self.prev is not None and info["accepted"]:
            dec = self.prev - loss
            if self.dprev is not None and 0 < dec < self.dprev and per:
                q = dec / self.dprev
                n_left = min(self.max_iter - info["iteration"], max(1, int(np.ceil(
                    np.log(max(1e-10 * loss, 1e-300) / dec) / np.log(q)))))
                eta = f", stage ETA ~{n_left * per:.0f} s"
            self.dprev = dec if dec > 0 else self.dprev
        if info["accepted"]:
            self.prev = loss
        self.t_prev = t
        rate = f", {per:.1f} s/iter" if per else ""
        return (f"  stage {info['stage']}/{info['n_stages']} iter {info['iteration']:3d}  loss {loss:.6e}  "
                f"step {info['step']:.2e}{'' if info['accepted'] else ' (rejected)'}  ({t:.0f} s{rate}{eta})")


def _name_failures(err, prep):
    """The FitError's message, with data rows turned into track ids and times into the data's."""
    det = getattr(err, "details", {}) or {}
    msg = str(err)
    if det.get("tracks") and prep.tracks is not None:
        ids = np.asarray(prep.tracks.ids)
        rows = [int(i) for i in det["tracks"] if i < ids.size]
        msg += f"; tracks {', '.join(str(int(ids[i])) for i in rows[:10])}{' ...' if len(rows) > 10 else ''}"
    if det.get("times"):
        t0 = float(prep.tracks.frames[0]) if prep.tracks is not None else float(prep.piv_field.t[0])
        msg += f"; from t = {prep.units.to_time(det['times'][0]) + t0:g} {prep.units.time_unit}"
    return msg + "; nothing written"


def _write_inference(out, cfg, args, prep, inf, res, partial, t_start, extra):
    """Step 3 of ``_cli_infer``: the data files, the summary and the figure."""
    import equinox as eqx
    import jax.numpy as jnp
    import xarray as xr

    from activesolid_jax.plotting import plot_inference, plot_velocity_inference

    d = cfg["data"]
    units, data, grid, origin = prep.units, prep.data, inf.grid, prep.origin
    lu, tu = d["length_unit"], d["time_unit"]
    rate_unit, vu = f"1/{tu}", f"{lu}/{tu}"
    frame0 = float(prep.piv_field.t[0]) if prep.piv else float(prep.tracks.frames[0])
    times = units.to_time(np.asarray(data.times)) + frame0
    nodes = np.asarray(grid.xi if prep.shape is None else prep.shape.values) * units.length_scale + origin
    xi = np.asarray(grid.xi)
    comps = ["Re m_zz", "Im m_zz"] + (["tr m"] if res.params.shape[-1] == 3 else [])
    coords = {
        "t": ("t", times, {"units": tu, "long_name": "frame time"}),
        "i": ("i", np.arange(grid.shape[0]), {"long_name": "grid index 0 (disk: ring, 0 at the rim)"}),
        "j": ("j", np.arange(grid.shape[1]), {"long_name": "grid index 1 (disk: angle)"}),
        "a": ("a", ["x", "y"]), "b": ("b", ["x", "y"]),
        "label_x": (("i", "j"), xi.real, {"long_name": "Lagrangian label ξ_x of the node (simulation units)"}),
        "label_y": (("i", "j"), xi.imag, {"long_name": "Lagrangian label ξ_y of the node (simulation units)"}),
        "node_x": (("i", "j"), nodes.real, {"units": lu, "long_name": "initial lab position of the node"}),
        "node_y": (("i", "j"), nodes.imag, {"units": lu, "long_name": "initial lab position of the node"}),
        "time_mode": ("time_mode", np.arange(res.params.shape[0]), {"long_name": "Legendre degree in time"}),
        "mode": ("mode", np.arange(res.params.shape[1]), {"long_name": "spatial basis mode"}),
        "component": ("component", comps[:res.params.shape[-1]]),
    }
    fields = {
        "m": (("t", "i", "j", "a", "b"), units.to_rate(res.m), {"units": rate_unit,
                                                               "long_name": "inferred tension rate tensor m"}),
        "m_std": (("t", "i", "j", "a", "b"), units.to_rate(res.m_std), {"units": rate_unit,
                                                                       "long_name": "standard deviation of m"}),
        "coefficients": (("time_mode", "mode", "component"), res.params, {"units": f"1/({d['time_scale']:g} {tu})"}),
        "coefficient_std": (("time_mode", "mode", "component"), res.std, {"units": f"1/({d['time_scale']:g} {tu})"})}
    attrs = {"grid": json.dumps(grid.metadata()), "length_unit": lu, "time_unit": tu, "partial": int(partial),
             "length_scale": d["length_scale"], "time_scale": d["time_scale"], "data": os.path.basename(prep.path)}
    to_vel = units.to_length(1.0) / units.to_time(1.0)  # simulation velocity -> data units
    summary_extra, resid_abs = {}, None
    unit = vu if prep.piv else lu
    if not partial:
        if prep.piv:
            pred, _, raw = eqx.filter_jit(lambda s, p: s.predict_and_residuals(p))(inf, jnp.asarray(res.params))
            pred, raw, mask = np.asarray(pred), np.asarray(raw), np.asarray(data.mask)
            obs_v = np.where(mask, np.asarray(data.velocities) * to_vel, np.nan)
            pred_v = pred * to_vel
            res_v = np.where(mask, raw * to_vel, np.nan)
            pts = units.to_length(np.asarray(data.points).real) + origin.real + 1j * (
                units.to_length(np.asarray(data.points).imag) + origin.imag)
            for key, val in (("observed", obs_v), ("predicted", pred_v), ("residual", res_v)):
                fields[f"{key}_u"] = (("t", "point"), val.real, {"units": vu})
                fields[f"{key}_v"] = (("t", "point"), val.imag, {"units": vu})
            coords["point_x"] = (("point",), pts.real, {"units": lu})
            coords["point_y"] = (("point",), pts.imag, {"units": lu})
            coords["point"] = ("point", np.arange(pts.size))
            resid_abs = np.abs(res_v)
        else:
            predicted = res.predicted
            if predicted is None:  # e.g. L-BFGS: one more compiled evaluation
                predicted = eqx.filter_jit(lambda s, p: s.predict(p))(inf, jnp.asarray(res.params))
            pred, labels, ok = (np.asarray(a) for a in predicted)
            obs_all, mask_all = np.asarray(data.positions), np.asarray(data.mask)
            train = ~prep.held_rows if prep.held_rows is not None else np.ones(mask_all.shape[0], bool)
            raw = _gauge_residuals(pred, obs_all, mask_all, train)
            obs = np.where(mask_all, obs_all, np.nan)

            def to_data(z):
                return units.to_length(np.real(z)) + origin.real, units.to_length(np.imag(z)) + origin.imag

            ox, oy = to_data(obs)
            px, py = to_data(pred)
            rx, ry = (np.where(mask_all, units.to_length(c), np.nan) for c in (raw.real, raw.imag))
            for key, val in (("observed_x", ox), ("observed_y", oy), ("predicted_x", px), ("predicted_y", py),
                             ("residual_x", rx), ("residual_y", ry)):
                fields[key] = (("track", "t"), val, {"units": lu})
            lx, ly = to_data(labels)
            ids = np.asarray(prep.tracks.ids)
            coords["track"] = ("track", ids, {"long_name": "track id of the data file"})
            coords["label_track_x"] = (("track",), np.asarray(labels).real, {"long_name": "fitted label ξ_x"})
            coords["label_track_y"] = (("track",), np.asarray(labels).imag, {"long_name": "fitted label ξ_y"})
            coords["held_out"] = (("track",), ~train, {"long_name": "held out of the fit (predictive check)"})
            resid_abs = np.hypot(rx, ry)[train]
            if prep.held_rows is not None:
                # no drive: the tissue does not move, and each label's best prediction is the
                # mean of its track's observations
                n_k = np.maximum(mask_all.sum(axis=1, keepdims=True), 1)
                base_pred = np.broadcast_to(np.sum(np.where(mask_all, obs_all, 0.0), axis=1, keepdims=True) / n_k,
                                            obs_all.shape)
                base_raw = _gauge_residuals(base_pred, obs_all, mask_all, train)
                summary_extra["holdout"] = _holdout_summary(raw, base_raw, mask_all, train, units, res, lu,
                                                            cfg["fit"]["holdout"])
    if prep.outline is not None:
        ol = np.asarray(prep.outline.vertices[0], complex)
        coords["outline_vertex"] = ("outline_vertex", np.arange(ol.size))
        fields["outline_x"] = (("outline_vertex",), ol.real, {"units": lu, "long_name": "first tissue outline"})
        fields["outline_y"] = (("outline_vertex",), ol.imag, {"units": lu})
    ds = xr.Dataset(fields, coords=coords, attrs=attrs)
    from activesolid_jax._atomic import atomic_path

    with atomic_path(os.path.join(out, "inference.nc"), ".nc") as tmp:
        ds.to_netcdf(tmp)
    noise_out = float(res.noise * to_vel if prep.piv else units.to_length(res.noise))
    counts = ({"piv_vectors": data.n_obs} if prep.piv else
              {"tracks": int(np.asarray(data.positions).shape[0]), "positions_fitted": data.n_obs})
    if prep.shape is not None:
        counts[f"outline_misfit_rms_{lu}"] = prep.shape.misfit_rms * units.length_scale
        counts[f"outline_misfit_max_{lu}"] = prep.shape.misfit_max * units.length_scale
        counts[f"centre_{lu}"] = [origin.real, origin.imag]
    rms = float(np.sqrt(np.nanmean(resid_abs**2))) if resid_abs is not None else float("nan")
    h = res.history
    summary = {"partial": partial, **counts, "frames": int(data.times.size),
               "coefficients": res.params.tolist(), "coefficient_std": res.std.tolist(),
               f"noise_{unit}": noise_out, f"rms_residual_{unit}": rms, "loss": res.loss,
               "method": cfg["fit"]["method"], "robust": cfg["fit"]["robust"], "iterations": int(h.iterations),
               "stages": int(h.stages), "stopped": h.reason, "converged": bool(h.converged),
               "seconds": time.perf_counter() - t_start, **extra, **summary_extra}
    _write_json(out, "summary.json", summary)
    _write_json(out, "config.json", _resolved_config(cfg))
    _write_json(out, "provenance.json", _provenance())
    if not partial:
        png = os.path.join(out, "inference.png")
        if prep.piv:
            plot_velocity_inference(pts, obs_v, pred_v, np.asarray(data.mask), nodes, units.to_rate(res.m[-1]),
                                    units.to_rate(res.m_std[-1]), times, np.abs(res_v), png, length_unit=lu,
                                    velocity_unit=vu, rate_unit=rate_unit)
        else:
            outline = None
            if prep.outline is not None:
                outline = np.asarray(prep.outline.vertices[0], complex)
            plot_inference(ox + 1j * oy, px + 1j * py, mask_all, nodes, units.to_rate(res.m[-1]),
                           units.to_rate(res.m_std[-1]), times, np.hypot(rx, ry), png, length_unit=lu,
                           rate_unit=rate_unit, time_unit=tu, outline=outline, held_out=~train,
                           holdout=summary_extra.get("holdout"))
    summary["unit"], summary["rms"], summary["noise"] = unit, rms, noise_out
    return summary


def _gauge_residuals(pred, obs, mask, train):
    """``x̂ - x`` with the per-frame mean over the fitted (`train`) tracks removed (the gauge of
    the fit), zero where unobserved."""
    r = np.where(mask, pred - obs, 0.0)
    w = mask & train[:, None]
    n = np.maximum(w.sum(axis=0), 1)
    return np.where(mask, r - np.sum(np.where(w, r, 0.0), axis=0) / n, 0.0)


def _holdout_summary(raw, base_raw, mask, train, units, res, lu, fraction):
    """The predictive check: the RMS prediction error per coordinate on the held-out tracks
    (each track's label fitted to its own observations, 2 degrees of freedom per track
    discounted), against the fit's noise and a no-drive baseline (m = 0)."""
    held = ~train
    m = mask & held[:, None]
    n_obs, n_tr = int(m.sum()), int(held.sum())
    dof = max(2 * n_obs - 2 * n_tr, 1)

    def rms(r):
        return float(units.to_length(np.sqrt(np.sum(np.abs(np.where(m, r, 0.0)) ** 2) / dof)))

    err, base = rms(raw), rms(base_raw)
    noise = float(units.to_length(res.noise))
    return {"fraction": fraction, "tracks": n_tr, "positions": n_obs, f"rms_prediction_error_{lu}": err,
            f"rms_no_drive_baseline_{lu}": base, f"noise_{lu}": noise, "error_over_noise": err / noise,
            "error_over_baseline": err / base if base > 0 else float("nan")}


def _resolved_config(cfg):
    """The config as run, without the keys of the other domain (e.g. `grid.n` of a disk run)."""
    out = {k: dict(v) for k, v in cfg.items()}
    g = out.get("grid", {})
    drop = ("n", "length") if g.get("kind") == "disk" else ("n_r", "n_theta")
    for k in drop:
        g.pop(k, None)
    return out


def _quick(cfg, command):
    """``--quick``: a coarser, shorter version of a shipped example (minutes on a laptop)."""
    g = cfg["grid"]
    if g["kind"] == "disk":
        g["n_r"], g["n_theta"] = min(g["n_r"], 8), min(g["n_theta"], 16)
    else:
        g["n"] = min(g["n"], 8)
    if command == "infer":
        cfg["fit"]["max_iter"] = min(cfg["fit"]["max_iter"], 8)
    elif command == "design":
        cfg["design"]["max_iter"] = min(cfg["design"]["max_iter"], 10)
    elif command in ("run", "sweep"):
        cfg["time"]["t_end"] = 0.5 * cfg["time"]["t_end"]
    if cfg.get("cells", {}).get("n_cells"):
        cfg["cells"]["n_cells"] = min(cfg["cells"]["n_cells"], 100)
    sizes = "x".join(str(g[k]) for k in (("n_r", "n_theta") if g["kind"] == "disk" else ("n",)))
    print(f"{command}: --quick: grid {sizes}"
          f"{', at most ' + str(cfg['fit']['max_iter']) + ' iterations per stage' if command == 'infer' else ''}",
          file=sys.stderr, flush=True)


def main(argv=None) -> int:
    # XLA's own log lines (e.g. "Very slow compile?" alarms) are not for the terminal; the
    # commands say what they are doing ("compiling the model (first run only) ...")
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
    parser = argparse.ArgumentParser(prog="activesolid", description="activesolid_jax: simulate, design and sweep active solids")
    sub = parser.add_subparsers(dest="command", required=True)
    d = sub.add_parser("demo", help="run the built-in demo (convergent extension with/without T1s)")
    d.add_argument("--out", default="activesolid-demo", help="output directory")
    d.add_argument("--quick", action="store_true", help="small grid (16x32 instead of 24x48)")
    d.add_argument("--force", action="store_true", help="overwrite an existing result")
    d.add_argument("--statics", action="store_true", help="the statics demo instead (free curved disk)")
    d.set_defaults(func=_demo)
    for name, func, helptext in (("run", _run, "a forward simulation from a TOML config"),
                                 ("design", _design_cmd, "inverse design / flow inference from a TOML config"),
                                 ("sweep", _sweep_cmd, "a batch parameter sweep from a TOML config"),
                                 ("infer", _infer_cmd, "fit the tension dynamics m to observed cell tracks or PIV")):
        c = sub.add_parser(name, help=helptext)
        c.add_argument("config", nargs="?", default=None,
                       help="CONFIG.toml, or the name of a shipped example (see `activesolid examples`)")
        c.add_argument("--out", default=None, help="output directory (default: output.dir or activesolid-NAME)")
        c.add_argument("--force", action="store_true", help="overwrite an existing result (a checkpoint too)")
        c.add_argument("--resume", action="store_true", help="continue an interrupted run from its checkpoint")
        c.add_argument("--quick", action="store_true", help="a coarser, shorter version (for the shipped examples)")
        if name == "infer":
            c.add_argument("--drop-outliers", action="store_true",
                           help="drop the observations that fail screening instead of refusing the data")
        c.set_defaults(func=func)
    e = sub.add_parser("examples", help="list the example configs shipped with the package")
    e.set_defaults(func=_examples)
    pl = sub.add_parser("plot", help="re-plot any result: a result directory or a .npz/.nc file the CLI wrote")
    pl.add_argument("result", help="a result directory (demo, run, design, sweep, infer), a trajectory .npz/.nc, "
                    "sweep.nc or inference.nc")
    pl.add_argument("--out", default=None, help="where to write replot.png / replot.gif (default: beside it)")
    pl.set_defaults(func=_plot)
    i = sub.add_parser("info", help="version, JAX devices and precision")
    i.set_defaults(func=_info)
    args = parser.parse_args(argv)
    import warnings

    shown = warnings.showwarning

    def one_line(message, category, filename, lineno, file=None, line=None):
        """Warnings of the package (e.g. a ResolutionWarning) as one line on stderr."""
        if category.__module__.startswith("activesolid_jax"):
            print(f"warning: {message}", file=sys.stderr, flush=True)
        else:
            shown(message, category, filename, lineno, file, line)

    warnings.showwarning = one_line
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print("\ninterrupted", file=sys.stderr)
        return 130
    finally:
        warnings.showwarning = shown


if __name__ == "__main__":
    raise SystemExit(main())
