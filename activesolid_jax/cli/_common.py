"""What every command shares: the output folder, the config and its grid, model and options,
provenance.
"""

from __future__ import annotations

import json
import os
import sys


from .._results.atomic import atomic_path


def _enable_x64():
    """float64, and JAX's persistent compilation cache under the user's cache directory
    (``$XDG_CACHE_HOME/activesolid_jax/jax``, default ``~/.cache/...``; the environment variable
    ``ACTIVESOLID_JAX_CACHE`` names another directory, or switches it off when empty): a second
    run of the same command loads its compiled programs instead of compiling them again."""
    import jax

    jax.config.update("jax_enable_x64", True)
    from .._xla import compile_cache_dir

    cache = compile_cache_dir()
    if cache:
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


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
    from activesolid_jax._results.config import ConfigError, example_dir, load_config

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
    """The grid of a config's ``[grid]`` table (its `kind` names the domain, which reads its keys)."""
    from activesolid_jax._core.domain import domain_by_name

    return domain_by_name(cfg["grid"]["kind"]).grid_from_config(cfg["grid"])


def _material(cfg):
    """The :class:`activesolid_jax.Material` of the configuration's ``model`` section
    (`bulk_modulus`, `p0`): the one object that every command hands to the library."""
    import activesolid_jax as asj

    m = cfg["model"]
    return asj.Material(bulk_modulus=float(m["bulk_modulus"]), p0=float(m["p0"]))


def _make_model(cfg, grid, rate=None, gamma_t1=None):
    import jax.numpy as jnp

    import activesolid_jax as asj

    d, m = cfg["drive"], cfg["model"]
    rate = d["rate"] if rate is None else rate
    gamma = m["gamma_t1"] if gamma_t1 is None else gamma_t1
    if d["kind"] == "convergent_extension":
        band = jnp.exp(-(((grid.xi.imag - d["band_center"]) / d["band_width"]) ** 2))
        mfield = asj.rate_from_complex(2 * rate * band + 0j * grid.xi.real, 0.0)
    else:
        mfield = jnp.diag(jnp.stack([jnp.asarray(rate, float), -jnp.asarray(rate, float)]))
    from activesolid_jax._core.domain import domain_of

    return asj.ActiveSolid(m=mfield, gamma_t1=gamma, t1_yield=m["t1_yield"], t1_width=m["t1_width"],
                           passive_t1=m["passive_t1"], beta=m["beta"], material=_material(cfg),
                           mechanics=m["mechanics"], options=domain_of(grid).options_from_config(m, grid))


def _write_json(out, name, obj):
    with atomic_path(os.path.join(out, name), ".json") as tmp, open(tmp, "w") as f:
        json.dump(obj, f, indent=2)


def _resolved_config(cfg):
    """The config as run, without the keys of the other domain (e.g. `grid.n` of a disk run)."""
    from activesolid_jax._results.config import domain_keys

    out = {k: dict(v) for k, v in cfg.items()}
    for table in ("grid", "model"):
        if table in out:
            keep = domain_keys(cfg["grid"]["kind"], table)
            out[table] = {k: v for k, v in out[table].items() if k in keep}
    return out


def _quick(cfg, command):
    """``--quick``: a coarser, shorter version of a shipped example (minutes on a laptop)."""
    from activesolid_jax._core.domain import domain_by_name

    g = cfg["grid"]
    dom = domain_by_name(g["kind"])
    for k, spec in dom.config_grid_keys.items():  # node counts: at most half the defaults
        if spec[0] is int:
            g[k] = min(g[k], spec[1] // 2)
    if command == "infer":
        cfg["fit"]["max_iter"] = min(cfg["fit"]["max_iter"], 8)
    elif command == "design":
        cfg["design"]["max_iter"] = min(cfg["design"]["max_iter"], 10)
    elif command in ("run", "sweep"):
        cfg["time"]["t_end"] = 0.5 * cfg["time"]["t_end"]
    if cfg.get("cells", {}).get("n_cells"):
        cfg["cells"]["n_cells"] = min(cfg["cells"]["n_cells"], 100)
    sizes = "x".join(str(n) for n in _make_grid(cfg).shape)
    print(f"{command}: --quick: grid {sizes}"
          f"{', at most ' + str(cfg['fit']['max_iter']) + ' iterations per stage' if command == 'infer' else ''}",
          file=sys.stderr, flush=True)


def _connect(scheduler):
    """The Dask client of ``--scheduler`` (``activesolid_jax.connect``), or None after a one-line error."""
    import activesolid_jax as asj

    try:
        return asj.connect(scheduler)
    except (ConnectionError, ValueError, ImportError) as err:
        print(f"error: --scheduler: {err}", file=sys.stderr)
        return None


def _disconnect(client, scheduler):
    """Close `client`, and the LocalCluster that ``--scheduler local:N`` started with it."""
    from .._distributed.distributed import parse_scheduler

    cluster = getattr(client, "cluster", None) if parse_scheduler(scheduler)[0] == "local" else None
    client.close()
    if cluster is not None:
        cluster.close()
