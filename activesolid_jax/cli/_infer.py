"""``activesolid infer CONFIG``: fit the tension dynamics to observed tracks or PIV (steps in
``_infer_steps``).
"""

from __future__ import annotations

import json
import os
import sys
import time

import numpy as np

from ._common import _load, _make_grid, _material, _out_dir, _provenance, _quick, _resolved_config, _write_json


def _infer_cmd(args) -> int:
    """``activesolid infer CONFIG.toml``: fit the drive m(ξ, t) to observed cell tracks or a
    PIV field (the data's units in, the data's units out); the steps are in ``_infer_steps``."""
    t_start = time.perf_counter()
    if getattr(args, "scheduler", None):
        print("error: --scheduler applies to --datasets (one task per dataset)", file=sys.stderr)
        return 2
    print("infer: reading the config ...", file=sys.stderr, flush=True)
    cfg = _load(args, "infer")
    if cfg is None:
        return 2
    if getattr(args, "dataset", None):  # one data file instead of the config's (a task of --datasets)
        d = cfg["data"]
        d["piv" if d["piv"] is not None else "tracks"] = os.path.abspath(args.dataset)
    with _runtime_checks_as_nan():
        return _infer(args, cfg, t_start)


def _infer(args, cfg, t_start) -> int:
    from ._infer_steps import CommandError, load_data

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
    folder = _fit_folder(args, cfg)
    if isinstance(folder, int):
        return folder
    inf = _inference_problem(cfg, grid, prep)
    return _fit_and_write(args, cfg, prep, inf, folder, t_start)


def _fit_folder(args, cfg):
    """``(out, checkpoint path, created)`` of the fit, or the exit code of a refusal: the output
    folder, and its checkpoint resumed (``--resume``) or discarded."""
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
    return out, ck, created


def _inference_problem(cfg, grid, prep):
    """The :class:`TrackInference` or :class:`VelocityInference` of the configuration, on the
    screened data of `prep`."""
    import activesolid_jax as asj
    from activesolid_jax._core.domain import domain_of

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
              material=_material(cfg), smoothness=f["smoothness"], amplitude=f["amplitude"],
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
    return inf


def _fit_and_write(args, cfg, prep, inf, folder, t_start) -> int:
    """The fit under the watchdog (:class:`Supervisor`), then its files; the exit code. An
    interrupt or a stall writes the partial result from the last checkpoint."""
    import activesolid_jax as asj

    from ._infer_steps import Supervisor, write_partial_from_checkpoint

    out, ck, created = folder
    f = cfg["fit"]
    extra = {"screening": prep.screening}

    def on_stall(message):
        return write_partial_from_checkpoint(out, ck, message, extra,
                                             dataset=lambda flat: _partial_dataset(cfg, prep, inf, flat))

    def give_up(code):
        if created and os.path.isdir(out) and not os.listdir(out):
            os.rmdir(out)
        return code

    eta = _EtaMeter(f["max_iter"])
    with Supervisor(f["watchdog"], on_stall) as sup:
        sup.beat("compiling the model (first run only)")

        def progress(info):
            sup.beat(f"fitting (stage {info['stage']} of {info['n_stages']}, iteration {info['iteration']})",
                     eta.line(info))

        try:
            res = inf.fit(max_iter=f["max_iter"], method=f["method"], robust=f["robust"], checkpoint=ck,
                          resume=args.resume, callback=progress, on_stage=lambda msg: sup.beat(msg, f"  {msg}"),
                          **({} if prep.piv else {"unplaced": f["unplaced"]}))
        except asj.FitError as err:
            sup.acknowledge()
            print(f"error: {prep.path}: {_name_failures(err, prep)}", file=sys.stderr)
            return give_up(1)
        except KeyboardInterrupt:
            sup.acknowledge()
            if os.path.exists(ck):  # between stages (e.g. compiling stage 2): the last checkpoint
                print(f"error: interrupted while {sup.stage}; " + on_stall(f"interrupted while {sup.stage}"),
                      file=sys.stderr)
                return 130
            print("error: interrupted before the first iteration; nothing to write", file=sys.stderr)
            return give_up(130)
        partial = bool(res.history.interrupted)
        if partial:
            sup.acknowledge()
        sup.beat("writing the results")
        try:
            summary = _write_inference(out, cfg, prep, inf, res, t_start, extra)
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


def _write_inference(out, cfg, prep, inf, res, t_start, extra):
    """Step 3 of ``_infer_steps``: the data files, the summary and the figure (none for a
    partial fit, ``res.history.interrupted``)."""
    import xarray as xr

    from activesolid_jax._results.atomic import atomic_path

    partial = bool(res.history.interrupted)
    d = cfg["data"]
    units, data = prep.units, prep.data
    lu, tu = d["length_unit"], d["time_unit"]
    coords, fields, attrs, times, nodes = _result_dataset(cfg, prep, inf, res, partial)
    to_vel = units.to_length(1.0) / units.to_time(1.0)  # simulation velocity -> data units
    summary_extra, resid_abs, draw = {}, None, None
    unit = f"{lu}/{tu}" if prep.piv else lu
    if not partial:
        branch = _piv_results if prep.piv else _track_results
        resid_abs, draw = branch(cfg, prep, inf, res, (coords, fields, summary_extra), (times, nodes))
    if prep.outline is not None:
        ol = np.asarray(prep.outline.vertices[0], complex)
        coords["outline_vertex"] = ("outline_vertex", np.arange(ol.size))
        fields["outline_x"] = (("outline_vertex",), ol.real, {"units": lu, "long_name": "first tissue outline"})
        fields["outline_y"] = (("outline_vertex",), ol.imag, {"units": lu})
    with atomic_path(os.path.join(out, "inference.nc"), ".nc") as tmp:
        xr.Dataset(fields, coords=coords, attrs=attrs).to_netcdf(tmp)
    noise_out = float(res.noise * to_vel if prep.piv else units.to_length(res.noise))
    counts = ({"piv_vectors": data.n_obs} if prep.piv else
              {"tracks": int(np.asarray(data.positions).shape[0]), "positions_fitted": data.n_obs})
    if prep.shape is not None:
        counts[f"outline_misfit_rms_{lu}"] = prep.shape.misfit_rms * units.length_scale
        counts[f"outline_misfit_max_{lu}"] = prep.shape.misfit_max * units.length_scale
        counts[f"centre_{lu}"] = [prep.origin.real, prep.origin.imag]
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
    if draw is not None:
        draw(os.path.join(out, "inference.png"))
    summary["unit"], summary["rms"], summary["noise"] = unit, rms, noise_out
    return summary


def _result_dataset(cfg, prep, inf, res, partial):
    """``(coords, fields, attrs, times, nodes)`` of ``inference.nc`` that every fit has: the
    grid, the inferred ``m`` and its coefficients, in the data's units."""
    d = cfg["data"]
    units, data, grid = prep.units, prep.data, inf.grid
    lu, tu = d["length_unit"], d["time_unit"]
    rate_unit = f"1/{tu}"
    frame0 = float(prep.piv_field.t[0]) if prep.piv else float(prep.tracks.frames[0])
    times = units.to_time(np.asarray(data.times)) + frame0
    nodes = np.asarray(grid.xi if prep.shape is None else prep.shape.values) * units.length_scale + prep.origin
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
    return coords, fields, attrs, times, nodes


def _piv_results(cfg, prep, inf, res, into, at):
    """The PIV fit's observed, predicted and residual velocities, added to the dataset
    (`into`: ``(coords, fields, summary extras)``); returns ``(|residual|, draw(png))``."""
    import equinox as eqx
    import jax.numpy as jnp

    from activesolid_jax.plotting import plot_velocity_inference

    coords, fields, _ = into
    times, nodes = at
    d, units, data, origin = cfg["data"], prep.units, prep.data, prep.origin
    lu, vu = d["length_unit"], f"{d['length_unit']}/{d['time_unit']}"
    to_vel = units.to_length(1.0) / units.to_time(1.0)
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

    def draw(png):
        plot_velocity_inference(pts, (obs_v, pred_v, mask, np.abs(res_v)),
                                (nodes, units.to_rate(res.m[-1]), units.to_rate(res.m_std[-1]), times), png,
                                units=(lu, vu, f"1/{d['time_unit']}"))

    return np.abs(res_v), draw


def _track_results(cfg, prep, inf, res, into, at):
    """The track fit's observed, predicted and residual positions and fitted labels, added to
    the dataset, with the tracks it could not place and the held-out check in the summary
    extras (`into`: ``(coords, fields, summary extras)``); returns ``(|residual|, draw(png))``."""
    import equinox as eqx
    import jax.numpy as jnp

    from activesolid_jax.plotting import plot_inference

    coords, fields, summary_extra = into
    times, nodes = at
    d, units, data, origin, grid = cfg["data"], prep.units, prep.data, prep.origin, inf.grid
    lu = d["length_unit"]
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
    ids = np.asarray(prep.tracks.ids)
    coords["track"] = ("track", ids, {"long_name": "track id of the data file"})
    coords["label_track_x"] = (("track",), np.asarray(labels).real, {"long_name": "fitted label ξ_x"})
    coords["label_track_y"] = (("track",), np.asarray(labels).imag, {"long_name": "fitted label ξ_y"})
    coords["held_out"] = (("track",), ~train, {"long_name": "held out of the fit (predictive check)"})
    held = grid.on_rim(labels)
    noise_sim = res.noise if inf.noise is None else inf.noise
    bad = inf.unplaced(labels, raw, noise_sim)
    summary_extra["tracks_held_on_rim"] = int(held.sum())
    summary_extra["unplaced_tracks"] = [int(ids[i]) for i in bad]
    if res.dropped is not None:
        summary_extra["dropped_unplaced_tracks"] = [int(ids[i]) for i in res.dropped]
    if bad.size:
        print(f"infer: {bad.size} track(s) lie outside the fitted tissue (held on its rim, RMS residual over "
              f"3 noise): {', '.join(str(int(ids[i])) for i in bad[:10])}{' ...' if bad.size > 10 else ''}"
              + ("" if res.dropped is not None else "; `fit.unplaced` = 'drop' refits without them"),
              file=sys.stderr, flush=True)
    if prep.held_rows is not None:
        # no drive: the tissue does not move, and each label's best prediction is the
        # mean of its track's observations
        n_k = np.maximum(mask_all.sum(axis=1, keepdims=True), 1)
        base_pred = np.broadcast_to(np.sum(np.where(mask_all, obs_all, 0.0), axis=1, keepdims=True) / n_k,
                                    obs_all.shape)
        base_raw = _gauge_residuals(base_pred, obs_all, mask_all, train)
        summary_extra["holdout"] = _holdout_summary(raw, base_raw, mask_all, train, units, res, lu,
                                                    cfg["fit"]["holdout"])

    def draw(png):
        outline = None if prep.outline is None else np.asarray(prep.outline.vertices[0], complex)
        plot_inference((ox + 1j * oy, px + 1j * py, mask_all, np.hypot(rx, ry)),
                       (nodes, units.to_rate(res.m[-1]), units.to_rate(res.m_std[-1]), times), png,
                       units=(lu, f"1/{d['time_unit']}", d["time_unit"]), outline=outline, held_out=~train,
                       holdout=summary_extra.get("holdout"))

    return np.hypot(rx, ry)[train], draw


def _partial_dataset(cfg, prep, inf, flat):
    """``inference.nc`` of a partial fit from its checkpointed coefficients: the coefficients
    and ``m`` on (t, grid) in the data's units (no uncertainty, no predictions)."""
    import jax.numpy as jnp
    import xarray as xr

    d, units, grid = cfg["data"], prep.units, inf.grid
    params = np.asarray(flat, float).reshape(inf.basis.shape)
    times_sim = np.asarray(prep.data.times)
    m = np.stack([np.asarray(inf.basis(jnp.asarray(params), float(t))) for t in times_sim])
    frame0 = float(prep.piv_field.t[0]) if prep.piv else float(prep.tracks.frames[0])
    tu = d["time_unit"]
    xi = np.asarray(grid.xi)
    return xr.Dataset(
        {"m": (("t", "i", "j", "a", "b"), units.to_rate(m), {"units": f"1/{tu}",
                                                          "long_name": "tension rate tensor m (partial fit)"}),
         "coefficients": (("time_mode", "mode", "component"), params, {"units": f"1/({d['time_scale']:g} {tu})"})},
        coords={"t": ("t", units.to_time(times_sim) + frame0, {"units": tu}),
                "label_x": (("i", "j"), xi.real), "label_y": (("i", "j"), xi.imag),
                "a": ("a", ["x", "y"]), "b": ("b", ["x", "y"])},
        attrs={"grid": json.dumps(grid.metadata()), "length_unit": d["length_unit"], "time_unit": tu,
               "length_scale": d["length_scale"], "time_scale": d["time_scale"],
               "data": os.path.basename(prep.path)})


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
