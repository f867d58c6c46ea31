"""``activesolid design CONFIG``: inverse design of a shape, or flow inference (a twin experiment)."""

from __future__ import annotations

import os
import sys
import time


from ._common import _load, _make_grid, _material, _out_dir, _provenance, _quick, _resolved_config, _write_json
from ._plot import _designed_m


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
        prob = _shape_problem(cfg, grid)
        target = prob.target
        print(f"design: disk {grid.shape} -> {d['target']} by T = {d['T']}, {prob.basis.shape} coefficients ...",
              flush=True)
        res = _supervised_design(prob.loss, prob.basis.zeros(), kw)
        err = prob.error(res.params)
        boundary = np.asarray(asj.upsample_closed_curve(eqx.filter_jit(prob.boundary)(res.params), 256))
        summary = {"problem": "shape", "target": d["target"], "boundary_error_over_diameter": err,
                   "aspect_ratio": asj.shape_aspect_ratio(boundary)}
        plot_design(boundary, np.asarray(target), os.path.join(out, "design.png"), rigid=d["rigid"],
                    title=f"{d['target']}: Hausdorff error {100 * err:.2f}% of the diameter",
                    drive=(_designed_m(prob, res.params), grid.xi))
    else:
        basis = asj.FourierRate(grid, d["max_order"])
        p_true = _twin_truth(basis)
        prob = asj.FlowInference(grid, basis, ts=[0.0, 0.5, 1.0], gamma_t1=cfg["model"]["gamma_t1"],
                                 material=_material(cfg), n_steps=d["n_steps"])
        prob = prob.with_twin_data(p_true, noise=d["noise"], seed=d["seed"])
        print(f"flow inference: torus {grid.shape}, {basis.shape} coefficients, noise {d['noise']} ...", flush=True)
        res = _supervised_design(prob.loss, basis.zeros(), kw)
        m_err, u_err = prob.errors(res.params, p_true)
        summary = {"problem": "flow_inference", "relative_error_m": m_err, "relative_error_flow": u_err}
        plot_design(None, None, os.path.join(out, "design.png"), losses=res.losses,
                    title=f"flow inference: |m - m*|/|m*| = {100 * m_err:.1f}%",
                    drive=(np.asarray(basis(res.params, 0.0)), grid.xi))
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


def _supervised_design(loss, params, kw):
    """:func:`activesolid_jax.design` under the CLI's :class:`Supervisor`: a Ctrl-C during a
    compile (minutes for a force-balanced design) stops the command within seconds with a
    one-line error that names the checkpoint, instead of waiting for XLA; between iterations
    the design itself stops and returns its partial result."""
    import activesolid_jax as asj

    from ._infer_steps import Supervisor

    ck = kw["checkpoint"]

    def on_stall(message):
        return f"the last checkpoint is {ck}; continue with --resume" if os.path.exists(ck) else "nothing written"

    old_hook = sys.unraisablehook  # a Ctrl-C that lands in a garbage-collection callback of XLA's

    def hook(unraisable):
        if not issubclass(unraisable.exc_type, KeyboardInterrupt):
            old_hook(unraisable)

    sys.unraisablehook = hook
    try:
        with Supervisor(0, on_stall, heartbeat=0) as sup:
            sup.beat("compiling the design (first run only)")
            res = asj.design(loss, params, **kw)
            sup.acknowledge()
    finally:
        sys.unraisablehook = old_hook
    if sup.interrupted.is_set() and len(res.losses) == 0:  # before the first iteration: nothing to write
        print(f"error: interrupted while compiling the design; {on_stall('')}", file=sys.stderr, flush=True)
        raise SystemExit(130)
    return res


def _shape_problem(cfg, grid):
    """The shape design of `cfg`: with ``model.mechanics = true`` the force-balanced shape, under
    the model's rim (its `line_tension` and `bending` keys; a ramp at time `T`) and material;
    otherwise the stress-free reference."""
    import activesolid_jax as asj

    d, m = cfg["design"], cfg["model"]
    target = asj.ellipse_curve(d["aspect_ratio"]) if d["target"] == "ellipse" else \
        asj.bean_curve(d["dent"], d["elongation"])
    rim = None
    if m["mechanics"]:
        from activesolid_jax._core.domain import domain_of
        from activesolid_jax.disk._equilibrium import boundary_at

        rim = boundary_at(domain_of(grid).options_from_config(m, grid).boundary, d["T"])
        rim = asj.Free() if isinstance(rim, str) else rim
    return asj.ShapeDesign(grid, target, max_order=d["max_order"], T=d["T"], n_steps=d["n_steps"],
                           rigid=d["rigid"], rim=rim, material=_material(cfg) if rim is not None else None)


def _twin_truth(basis):
    """The known drive of the twin experiment: a few low Fourier modes."""
    p = basis.zeros()
    idx = [(0, 0, 0.6), (1, 1, 0.3), (min(5, basis.n_modes - 1), 0, -0.25), (min(6, basis.n_modes - 1), 1, 0.2)]
    for mode, comp, v in idx:
        p = p.at[0, mode, comp].set(v)
    return p
