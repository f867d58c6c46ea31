"""``activesolid sweep CONFIG``: a batch parameter sweep and its phase diagram."""

from __future__ import annotations

import os
import sys
import time


from .._results.atomic import atomic_path
from ._common import _connect, _disconnect, _initial_metrics, _load, _make_grid, _make_model, _out_dir, _provenance, _quick, _resolved_config, _write_json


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
    table = {"gamma_t1": sw["gamma_t1"], "rate": sw["rate"]}
    from .._distributed.sweep import parameter_table

    try:  # the serial sweep's own check of the table, before any worker starts
        parameter_table(table, True)
    except (TypeError, ValueError) as err:
        print(f"error: `sweep`: {err}", file=sys.stderr)
        return 2
    if args.scheduler is None:
        ds = asj.sweep(observables, table, chunk_size=sw["chunk_size"], progress=True)
    else:  # on a Dask cluster: one task per chunk of `sweep.chunk_size` rows, results in OUT/sweep.zarr
        import hashlib
        import json
        import shutil

        store = os.path.join(out, "sweep.zarr")
        if args.force and os.path.exists(store):
            shutil.rmtree(store)
        key = hashlib.sha256(json.dumps(_resolved_config(cfg), sort_keys=True, default=str).encode()).hexdigest()
        client = _connect(args.scheduler)
        if client is None:
            return 2
        try:
            ds = asj.sweep(observables, table, chunk_size=sw["chunk_size"], progress=True, client=client,
                           store=store, key=key)
        except (ValueError, PermissionError) as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        finally:
            _disconnect(client, args.scheduler)
        ds.attrs["partial"] = 0
        print(f"sweep: {ds.attrs['chunks_run']} of {ds.attrs['n_chunks']} chunks ran in this call; "
              f"{ds.attrs['failed_rows']} failed rows; results in {store}", flush=True)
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
               "failed_rows": int(ds.attrs.get("failed_rows", 0)),
               "aspect_ratio": ds["aspect_ratio"].values.tolist()}
    _write_json(out, "summary.json", summary)
    print(f"done in {summary['seconds']:.1f} s: {summary['samples']} runs; wrote {png} and sweep.nc")
    return 0
