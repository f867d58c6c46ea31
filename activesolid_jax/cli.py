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
import json
import os
import sys
import time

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
    out = os.path.abspath(args.out)
    if os.path.exists(os.path.join(out, "summary.json")) and not args.force:
        print(f"error: {out} already holds a result; pass --force to overwrite", file=sys.stderr)
        return None
    os.makedirs(out, exist_ok=True)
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
    zeta = jnp.stack([xi.real, xi.imag], -1)
    g_cap = jnp.eye(2) + zeta[..., :, None] * zeta[..., None, :] / (R**2 - jnp.abs(xi) ** 2)[..., None, None]
    band = 0.3 * jnp.exp(-((xi.imag / 0.6) ** 2))
    S = jnp.stack([jnp.sqrt(1 + band), jnp.sqrt(1 - band)], -1)
    g = S[..., :, None] * g_cap * S[..., None, :]
    print(f"[1/3] natural isothermal coordinates on a {nr}x{nt} disk grid ...", flush=True)
    z = asj.isothermal_coordinates(grid, g)
    print(f"      Beltrami residual {float(z.residual):.1e}", flush=True)
    print("[2/3] nonlinear force balance (B = 2, free boundary) ...", flush=True)
    eq = asj.equilibrium(grid, g, bulk_modulus=2.0)
    print(f"      {int(eq.num_steps)} Newton steps, force residual {float(eq.residual):.1e}, "
          f"traction residual {float(eq.boundary_residual):.1e}", flush=True)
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
    boundary = None
    if m["boundary"] == "clamped":
        boundary = asj.Clamped(grid.xi[0])
    return asj.ActiveSolid(m=mfield, gamma_t1=gamma, t1_yield=m["t1_yield"], t1_width=m["t1_width"],
                           passive_t1=m["passive_t1"], beta=m["beta"], bulk_modulus=m["bulk_modulus"], p0=m["p0"],
                           mechanics=m["mechanics"], boundary=boundary)


def _write_json(out, name, obj):
    with atomic_path(os.path.join(out, name), ".json") as tmp, open(tmp, "w") as f:
        json.dump(obj, f, indent=2)


def _run(args) -> int:
    cfg = _load(args, "run")
    if cfg is None:
        return 2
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
        traj = asj.simulate(grid, g0, a0, model=model, ts=ts, rtol=t["rtol"], atol=t["atol"], checkpoint=ck,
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
    _write_json(out, "config.json", cfg)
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
    _write_json(out, "summary.json", summary)
    print(f"{'partial result' if partial else 'done'} in {summary['seconds']:.1f} s: aspect ratio "
          f"{summary['aspect_ratio']:.3f}; wrote {', '.join(files)} and trajectory.nc")
    return 130 if partial and not os.path.exists(os.path.join(out, "trajectory.nc")) else (1 if partial else 0)


def _design_cmd(args) -> int:
    cfg = _load(args, "design")
    if cfg is None:
        return 2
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
              gtol=d["gtol"], checkpoint=os.path.join(out, "design_state.eqx"), log=True, log_every=5)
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
                    title=f"{d['target']}: Hausdorff error {100 * err:.2f}% of the diameter")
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
                    title=f"flow inference: |m - m*|/|m*| = {100 * m_err:.1f}%")
    np.save(os.path.join(out, "params.npy"), np.asarray(res.params))
    summary.update({"partial": res.reason.startswith("interrupted"), "loss": res.loss,
                    "iterations": int(len(res.losses)), "reason": res.reason,
                    "seconds": time.perf_counter() - t0})
    _write_json(out, "config.json", cfg)
    _write_json(out, "provenance.json", _provenance())
    _write_json(out, "summary.json", summary)
    print("done: " + ", ".join(f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}" for k, v in summary.items()))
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
    import jax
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
    _write_json(out, "config.json", cfg)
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
    """Re-plot a saved trajectory (``trajectory_*.npz``) or a demo directory."""
    _enable_x64()
    import activesolid_jax as asj
    from activesolid_jax.plotting import animate_boundary, plot_convergent_extension

    src = os.path.abspath(args.result)
    if os.path.isdir(src):
        files = [os.path.join(src, f"trajectory_{k}.npz") for k in ("t1", "no_t1")]
    else:
        files = [src]
    missing = [f for f in files if not os.path.exists(f)]
    if missing:
        print(f"error: no saved trajectory at {missing[0]} (give a trajectory .npz or a demo output "
              "directory)", file=sys.stderr)
        return 2
    trajs = [asj.load_trajectory(f) for f in files]
    if not trajs[0].grid.has_boundary:
        print("error: `plot` draws disk trajectories; this one lives on a torus", file=sys.stderr)
        return 2
    out = os.path.abspath(args.out) if args.out else (src if os.path.isdir(src) else os.path.dirname(src))
    os.makedirs(out, exist_ok=True)
    png = os.path.join(out, "replot.png")
    plot_convergent_extension(trajs[0], trajs[-1], png,
                              labels=("with T1s", "without T1s") if len(trajs) == 2 else ("run", "run"))
    gif = os.path.join(out, "replot.gif")
    animate_boundary(trajs[0], gif)
    print(f"wrote {png} and {gif}")
    return 0


def _info(args) -> int:
    import jax

    import activesolid_jax as asj

    print(f"activesolid_jax {asj.__version__}")
    print(f"jax {jax.__version__}; devices: {jax.devices()}; x64 enabled: {jax.config.jax_enable_x64}")
    return 0


def _infer_cmd(args) -> int:
    """``activesolid infer CONFIG.toml``: fit the drive m(ξ, t) to observed cell tracks or a
    PIV field (the data's units in, the data's units out)."""
    cfg = _load(args, "infer")
    if cfg is None:
        return 2
    import equinox as eqx
    import jax.numpy as jnp
    import numpy as np

    import activesolid_jax as asj
    from activesolid_jax._atomic import atomic_path
    from activesolid_jax._domain import domain_of
    from activesolid_jax._observations import points_in_polygon
    from activesolid_jax.plotting import plot_inference, plot_velocity_inference

    d, b, f, m = cfg["data"], cfg["basis"], cfg["fit"], cfg["model"]
    piv_mode = d["piv"] is not None
    base = os.path.dirname(os.path.abspath(args.config))
    name = d["piv"] if piv_mode else d["tracks"]
    path = name if os.path.isabs(name) else os.path.join(base, name)
    grid = _make_grid(cfg)
    origin = complex(d["origin_x"], d["origin_y"])
    outside = (f"outside the tissue (the disk of radius `data.length_scale` = {d['length_scale']:g} "
               f"{d['length_unit']} around the origin)")
    shape = None  # the Riemann map onto the first outline, when one is given
    try:
        units = asj.Units(d["length_unit"], d["time_unit"], d["length_scale"], d["time_scale"])
        if d["outline"] is not None:
            opath = d["outline"] if os.path.isabs(d["outline"]) else os.path.join(base, d["outline"])
            outline = asj.read_outline(opath)
            verts = np.asarray(outline.vertices[0], complex)
            try:
                shape = asj.riemann_map(grid, (verts - origin) / units.length_scale, n_modes=d["outline_modes"])
            except asj.DataError as err:
                raise asj.DataError(f"{opath}: {err}") from None
            origin = origin + shape.centre * units.length_scale  # positions about the outline's centre
        if piv_mode:
            piv = asj.read_piv(path)
            data = asj.ObservedVelocities.from_piv(piv, units, origin=origin)
            valid0 = np.flatnonzero(np.asarray(data.mask)[0])
            pts0 = np.asarray(data.points)[valid0]
            if shape is not None:
                inside = points_in_polygon(pts0 * units.length_scale + origin, verts)
                if not inside.all():
                    j = int(valid0[np.argmax(~inside)])
                    raise asj.DataError(f"{path}: the valid vector at point {j} of the first frame lies outside "
                                        f"the tissue outline of {opath}; mask it")
            elif grid.has_boundary and np.any(np.abs(pts0) > 1.0):
                j = int(valid0[np.argmax(np.abs(pts0) > 1.0)])
                raise asj.DataError(f"{path}: the valid vector at point {j} of the first frame lies {outside}; "
                                    "mask it")
        else:
            tracks = asj.read_tracks(path)
            data = asj.ObservedTracks.from_tracks(tracks, units, origin=origin)
            first = np.asarray(data.positions)[np.arange(data.first.size), np.asarray(data.first)]
            if shape is not None:
                inside = points_in_polygon(first * units.length_scale + origin, verts)
                if not inside.all():
                    i = int(np.argmax(~inside))
                    raise asj.DataError(f"{path}: track {int(tracks.ids[i])} starts outside the tissue outline of "
                                        f"{opath} (t = {outline.t[0]:g})")
            elif grid.has_boundary and np.any(np.abs(first) > 1.0):
                i = int(np.argmax(np.abs(first) > 1.0))
                raise asj.DataError(f"{path}: track {int(tracks.ids[i])} starts {outside}")
    except asj.DataError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except RuntimeError as err:  # the Riemann map did not converge or is not resolved
        print(f"error: {err}", file=sys.stderr)
        return 2
    out = _out_dir(args, cfg, "activesolid-infer")
    if out is None:
        return 2
    comps = ("shear",) if b["components"] == "shear" else ("shear", "trace")
    basis = domain_of(grid).rate_basis(grid, b["max_order"], n_time=b["n_time"],
                                       t_span=(0.0, float(data.times[-1])), components=comps)
    # noise: a length (tracks) or a velocity (PIV) in the data's units
    noise = None if d["noise"] is None else float(
        units.velocity(d["noise"]) if piv_mode else units.length(d["noise"]))
    cls = asj.VelocityInference if piv_mode else asj.TrackInference
    inf = cls(grid, basis, data, noise=noise, gamma_t1=m["gamma_t1"], mechanics=m["mechanics"],
              bulk_modulus=m["bulk_modulus"], smoothness=f["smoothness"], amplitude=f["amplitude"],
              rtol=f["rtol"], atol=f["atol"], g0=None if shape is None else shape.g0)
    if shape is not None:
        print(f"infer: initial shape from the outline (Riemann map, {d['outline_modes']} modes): misfit "
              f"{shape.misfit_rms * units.length_scale:.3g} {d['length_unit']} RMS, "
              f"{shape.misfit_max * units.length_scale:.3g} max", flush=True)
    what = (f"{data.n_obs} PIV vectors x {data.times.size} frames" if piv_mode else
            f"{tracks.ids.size} tracks x {data.times.size} frames ({data.n_obs} positions)")
    print(f"infer: {what} on a {cfg['grid']['kind']} grid {grid.shape}, {basis.shape} coefficients ...", flush=True)
    t0 = time.perf_counter()
    res = inf.fit(max_iter=f["max_iter"], log=True, log_every=5)
    pred, labels, raw = eqx.filter_jit(inf.predict_and_residuals)(jnp.asarray(res.params))
    pred, raw = np.asarray(pred), np.asarray(raw)
    seconds = time.perf_counter() - t0
    mask = np.asarray(data.mask)
    frame0 = float(piv.t[0]) if piv_mode else float(tracks.frames[0])
    times = units.to_time(np.asarray(data.times)) + frame0
    lu, rate_unit = d["length_unit"], f"1/{d['time_unit']}"
    vu = f"{lu}/{d['time_unit']}"
    import xarray as xr

    fields = {
        "m": (("t", "i", "j", "a", "b"), units.to_rate(res.m), {"units": rate_unit,
                                                               "long_name": "inferred tension rate tensor m"}),
        "m_std": (("t", "i", "j", "a", "b"), units.to_rate(res.m_std), {"units": rate_unit,
                                                                       "long_name": "standard deviation of m"}),
        "coefficients": (("time_mode", "mode", "component"), res.params),
        "coefficient_std": (("time_mode", "mode", "component"), res.std)}
    attrs = {"grid": json.dumps(grid.metadata()), "length_unit": lu, "time_unit": d["time_unit"],
             "length_scale": d["length_scale"], "time_scale": d["time_scale"], "data": os.path.basename(path)}
    to_vel = units.to_length(1.0) / units.to_time(1.0)  # simulation velocity -> data units
    if piv_mode:
        obs_v = np.where(mask, np.asarray(data.velocities) * to_vel, np.nan)
        pred_v = pred * to_vel
        res_v = np.where(mask, raw * to_vel, np.nan)
        pts = units.to_length(np.asarray(data.points).real) + origin.real + 1j * (
            units.to_length(np.asarray(data.points).imag) + origin.imag)
        for key, val in (("observed", obs_v), ("predicted", pred_v), ("residual", res_v)):
            fields[f"{key}_u"] = (("t", "point"), val.real, {"units": vu})
            fields[f"{key}_v"] = (("t", "point"), val.imag, {"units": vu})
        fields["point_x"] = (("point",), pts.real, {"units": lu})
        fields["point_y"] = (("point",), pts.imag, {"units": lu})
        coords = {"t": ("t", times, {"units": d["time_unit"]})}
        resid_abs, unit = np.abs(res_v), vu
    else:
        obs = np.where(mask, np.asarray(data.positions), np.nan)

        def to_data(z):
            return units.to_length(np.real(z)) + origin.real, units.to_length(np.imag(z)) + origin.imag

        ox, oy = to_data(obs)
        px, py = to_data(pred)
        rx, ry = (np.where(mask, units.to_length(c), np.nan) for c in (raw.real, raw.imag))
        for key, val in (("observed_x", ox), ("observed_y", oy), ("predicted_x", px), ("predicted_y", py),
                         ("residual_x", rx), ("residual_y", ry)):
            fields[key] = (("track", "t"), val, {"units": lu})
        coords = {"t": ("t", times, {"units": d["time_unit"]}), "track": ("track", tracks.ids)}
        resid_abs, unit = np.hypot(rx, ry), lu
    ds = xr.Dataset(fields, coords=coords, attrs=attrs)
    with atomic_path(os.path.join(out, "inference.nc"), ".nc") as tmp:
        ds.to_netcdf(tmp)
    rms = float(np.sqrt(np.nanmean(resid_abs**2)))
    noise_out = float(res.noise * to_vel if piv_mode else units.to_length(res.noise))
    counts = ({"piv_vectors": data.n_obs} if piv_mode else
              {"tracks": int(tracks.ids.size), "positions_fitted": data.n_obs})
    if shape is not None:
        counts[f"outline_misfit_rms_{lu}"] = shape.misfit_rms * units.length_scale
        counts[f"outline_misfit_max_{lu}"] = shape.misfit_max * units.length_scale
        counts[f"centre_{lu}"] = [origin.real, origin.imag]
    summary = {**counts, "frames": int(data.times.size),
               "coefficients": res.params.tolist(), "coefficient_std": res.std.tolist(),
               f"noise_{unit}": noise_out, f"rms_residual_{unit}": rms, "loss": res.loss,
               "iterations": int(len(res.design.losses)), "stopped": res.design.reason, "seconds": seconds}
    _write_json(out, "summary.json", summary)
    _write_json(out, "config.json", cfg)
    png = os.path.join(out, "inference.png")
    nodes = np.asarray(grid.xi if shape is None else shape.values) * units.length_scale + origin
    if piv_mode:
        plot_velocity_inference(pts, obs_v, pred_v, mask, nodes, units.to_rate(res.m[-1]),
                                units.to_rate(res.m_std[-1]), times, resid_abs, png, length_unit=lu,
                                velocity_unit=vu, rate_unit=rate_unit)
    else:
        plot_inference(ox + 1j * oy, px + 1j * py, mask, nodes, units.to_rate(res.m[-1]),
                       units.to_rate(res.m_std[-1]), times, resid_abs, png, length_unit=lu, rate_unit=rate_unit)
    print(f"done in {seconds:.1f} s: rms residual {rms:.3g} {unit} (noise {noise_out:.3g}); wrote inference.nc, "
          "summary.json, inference.png")
    return 0


def main(argv=None) -> int:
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
        c.add_argument("config", nargs="?", default=None, help="CONFIG.toml (see `activesolid examples`)")
        c.add_argument("--out", default=None, help="output directory (default: output.dir or activesolid-NAME)")
        c.add_argument("--force", action="store_true", help="overwrite an existing result")
        c.set_defaults(func=func)
    e = sub.add_parser("examples", help="list the example configs shipped with the package")
    e.set_defaults(func=_examples)
    pl = sub.add_parser("plot", help="re-plot a saved trajectory (.npz) or a demo output directory")
    pl.add_argument("result", help="trajectory_*.npz written by save_trajectory, or a demo directory")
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
    finally:
        warnings.showwarning = shown


if __name__ == "__main__":
    raise SystemExit(main())
