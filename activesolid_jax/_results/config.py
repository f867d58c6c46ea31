"""TOML configuration files for the ``activesolid run | design | sweep | infer`` commands.

A config is read with ``tomllib`` and validated against a schema into plain typed
settings. Every error names the offending key: unknown keys or tables, wrong types,
values out of range, unknown choices, missing required keys, and an unstable equation
of state (``B <= 1/2``: the total bulk modulus ``(B - 1/2) p0`` of a free tissue is not
positive, paper special case iii). Example configs ship in ``activesolid_jax/configs/`` (``activesolid
examples`` lists them).

The physics never imports this module.
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


from .._errors import ConfigError  # noqa: E402,F401  (re-exported)


@dataclass(frozen=True)
class Key:
    type: type | tuple
    default: object = None
    required: bool = False
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    choices: tuple | None = None
    doc: str = ""


def _num(default=None, lo=None, hi=None, lo_open=False, required=False, doc=""):
    return Key((int, float), default, required, lo, hi, lo_open, None, doc)


def _int(default=None, lo=None, hi=None, required=False, doc=""):
    return Key(int, default, required, lo, hi, False, None, doc)


def _choice(default, choices, doc=""):
    return Key(str, default, False, None, None, False, tuple(choices), doc)


def _domain_key(spec) -> Key:
    """A domain's ``(type, default, minimum or choices, doc[, minimum excluded])`` as a schema key."""
    typ, default, lo, doc = spec[:4]
    if typ is str:
        return _choice(default, lo, doc)
    if typ is int:
        return _int(default, lo=lo, doc=doc)
    return _num(default, lo=lo, lo_open=bool(spec[4]) if len(spec) > 4 else False, doc=doc)


def _domains():
    from .._core.domain import domain_by_name, domain_names

    return [domain_by_name(n) for n in domain_names()]


def _grid_keys() -> dict:
    """``[grid]``: `kind` names a registered domain; the other keys are those the domains read."""
    keys = {"kind": _choice("disk", tuple(d.name for d in _domains()), "Lagrangian domain")}
    for d in _domains():
        keys.update({k: _domain_key(v) for k, v in d.config_grid_keys.items()})
    return keys


MODEL = {
    "gamma_t1": _num(1.0, lo=0, doc="T1 rate γ (1/time)"),
    "t1_yield": _num(None, lo=0, hi=1, doc="yield threshold on |μ| (none by default)"),
    "t1_width": _num(0.02, lo=0, lo_open=True),
    "passive_t1": Key(bool, True),
    "beta": _num(0.0, lo=0, doc="Ricci-flow feedback β"),
    "bulk_modulus": _num(2.0, lo=0, lo_open=True, doc="B (units of p0)"),
    "p0": _num(1.0, lo=0, lo_open=True, doc="reference pressure"),
    "mechanics": Key(bool, False, doc="solve force balance at every evaluation"),
}


def domain_keys(kind: str, table: str) -> set:
    """The keys of `table` (``"grid"`` or ``"model"``) that a run on the domain `kind` reads."""
    from .._core.domain import domain_by_name

    dom = domain_by_name(kind)
    if table == "grid":
        return {"kind"} | set(dom.config_grid_keys)
    return set(MODEL) | set(dom.config_model_keys)


def _model_keys() -> dict:
    """``[model]``: the keys of every run, and those one domain reads (its options)."""
    keys = dict(MODEL)
    for d in _domains():
        keys.update({k: _domain_key(v) for k, v in d.config_model_keys.items()})
    return keys
METRICS = {
    "g0": _choice("identity", ("identity", "anisotropic"), "initial tension metric"),
    "anisotropy": _num(0.0, lo=0, hi=0.9, doc="g0 = diag(1 + s, 1 - s) when g0 = 'anisotropic'"),
    "a0": _choice("same", ("same", "identity"), "initial adjacency metric: a0 = g0 (a foam) or Euclidean"),
}
DRIVE = {
    "kind": _choice("convergent_extension", ("convergent_extension", "uniform"), "tension-rate pattern"),
    "rate": _num(0.5, doc="drive amplitude r (1/time): m = r b(ξ) diag(1, -1)"),
    "band_width": _num(0.6, lo=0, lo_open=True, doc="convergent extension: band half-width (ξ units)"),
    "band_center": _num(0.0, doc="convergent extension: ξ2 of the band's middle line (e.g. H/2 on a tube)"),
}
TIME = {
    "t_end": _num(1.5, lo=0, lo_open=True, doc="final time"),
    "n_saves": _int(4, lo=2, doc="saved times, including t = 0"),
    "rtol": _num(1e-8, lo=0, lo_open=True),
    "atol": _num(1e-10, lo=0, lo_open=True),
}
OUTPUT = {
    "dir": Key(str, None, doc="result directory (overridden by --out)"),
    "animation": Key(bool, True, doc="write a GIF of the boundary"),
}
PRECISION = {"dtype": _choice("float64", ("float64", "float32")),
             "device": _choice("default", ("default", "cpu", "gpu"), "where to run")}
DESIGN = {
    "problem": _choice("shape", ("shape", "flow_inference")),
    "target": _choice("ellipse", ("ellipse", "bean"), "shape problem: target curve"),
    "aspect_ratio": _num(2.0, lo=0, lo_open=True),
    "dent": _num(0.5, lo=0, hi=0.9),
    "elongation": _num(0.3, lo=0, hi=0.9),
    "rigid": Key(bool, False, doc="shape loss modulo rigid motion"),
    "max_order": _int(4, lo=0, doc="Zernike order (shape) or Fourier max mode (flow)"),
    "T": _num(1.0, lo=0, lo_open=True, doc="time by which the shape is reached"),
    "n_steps": _int(10, lo=1, doc="fixed integrator steps"),
    "optimizer": _choice("lbfgs", ("lbfgs", "adam")),
    "learning_rate": _num(None, lo=0, lo_open=True),
    "max_iter": _int(80, lo=0),
    "ftol": _num(1e-6, lo=0),
    "gtol": _num(1e-9, lo=0),
    "noise": _num(0.01, lo=0, doc="flow inference: relative noise of the twin data"),
    "seed": _int(0),
}
CELLS = {
    "n_cells": _int(0, lo=0, doc="about this many cells follow the continuum run's g(t) (0: no cell model; "
                    "on the disk their rim is the run's model.boundary; docs/theory.md §4)"),
    "t1": Key(bool, True, doc="T1s: flip an interface when it is shorter than t1_threshold of the mean"),
    "t1_threshold": _num(0.05, lo=0, lo_open=True, hi=0.5, doc="T1 threshold, a fraction of the mean interface"),
    "track_length_scale": _num(1.0, lo=0, lo_open=True, doc="cell_tracks.csv: length units per simulation length"),
    "track_time_scale": _num(1.0, lo=0, lo_open=True, doc="cell_tracks.csv: time units per simulation time"),
}
SWEEP = {
    "gamma_t1": Key(list, [0.0, 1.0, 2.0], doc="values of γ_T1"),
    "rate": Key(list, [0.25, 0.5], doc="values of the drive amplitude"),
    "chunk_size": _int(None, lo=1),
}
DATA = {
    "tracks": Key(str, None, doc="tracks file (CSV, TrackMate CSV, .npz, .nc), relative to the config"),
    "piv": Key(str, None, doc="PIV file (.npz, .nc: x, y, t, u, v, optional mask; a PIVlab .mat; OpenPIV .txt "
               "files as a folder or a glob) instead of tracks"),
    "outline": Key(str, None, doc="disk: tissue outline file (CSV t,x,y or .npz); the first outline is the "
                   "initial shape (Riemann map), its centroid the centre"),
    "outline_modes": _int(24, lo=1, doc="Fourier modes of the outline's polar radius kept"),
    "length_unit": Key(str, None, required=True, doc="unit of the positions, e.g. 'um'"),
    "time_unit": Key(str, None, required=True, doc="unit of the times, e.g. 'min'"),
    "length_scale": _num(None, lo=0, lo_open=True, required=True,
                         doc="the simulation's unit length in length_unit (disk: the tissue radius)"),
    "time_scale": _num(None, lo=0, lo_open=True, required=True, doc="the simulation's unit time in time_unit"),
    "origin_x": _num(0.0, doc="disk: the tissue centre (length_unit; with an outline, its centroid is used); "
                     "torus: the corner of the observation window, the square of side "
                     "2π length_scale mapped onto the periodic cell; tube: the pull-back's origin, x at the "
                     "seam and y at rim 0 (ξ2 = 0)"),
    "origin_y": _num(0.0),
    "noise": _num(None, lo=0, lo_open=True, doc="noise of each coordinate: positions (length_unit), PIV "
                  "(length_unit/time_unit); estimated when absent"),
    "frame_interval": _num(None, lo=0, lo_open=True, doc="the time between frames (time_unit): PIVlab .mat and "
                           "OpenPIV text PIV, which carry no times, and tracks whose times are frame numbers (Cell "
                           "Tracking Challenge, CellProfiler, an uncalibrated TrackMate export)"),
    "pixel_size": _num(None, lo=0, lo_open=True, doc="length_unit per pixel, for tracks whose positions are in "
                       "pixels (CTC, CellProfiler, an uncalibrated TrackMate export); default: the calibration "
                       "the file declares, where it declares one"),
    "circumference": _num(None, lo=0, lo_open=True, doc="tube: the pull-back's width around the tube (length_unit), "
                          "the period of the coordinate around; default grid.circumference x length_scale"),
    "columns": Key(dict, None, doc="a generic CSV's column names, e.g. {track_id = 'Parent', t = 'Time', x = "
                   "'Position X', y = 'Position Y'}"),
    "max_speed": _num(None, lo=0, lo_open=True, doc="screening: the largest speed of a tracked cell between two "
                      "observations (length_unit/time_unit); default length_scale/time_scale (the tissue "
                      "crossing its own size in one time unit)"),
    "max_jump": _num(None, lo=0, doc="screening: the allowance for localisation noise in one step of a track "
                     "(length_unit), added to max_speed x dt; default ten times the median step"),
    "outline_margin": _num(0.05, lo=0, doc="screening: how far outside the outline (or the disk) an observation "
                           "may lie, as a fraction of length_scale"),
}
BASIS = {
    "max_order": _int(2, lo=0, doc="Zernike order (disk) or Fourier max mode (torus)"),
    "n_time": _int(1, lo=1, doc="Legendre polynomials in time"),
    "components": _choice("shear", ("shear", "shear+trace"), "which parts of m are fitted"),
}
FIT = {
    "max_iter": _int(100, lo=0),
    "smoothness": _num(0.0, lo=0, doc="weight of the |grad m|^2 regulariser"),
    "amplitude": _num(0.0, lo=0, doc="weight of the |m|^2 regulariser"),
    "rtol": _num(1e-7, lo=0, lo_open=True),
    "atol": _num(1e-9, lo=0, lo_open=True),
    "method": _choice("lm", ("lm", "lbfgs"), "Levenberg-Marquardt (forward-mode Jacobian) or L-BFGS"),
    "robust": _num(None, lo=0, lo_open=True, doc="Huber threshold in units of the noise (none: least squares)"),
    "unplaced": _choice("hold", ("hold", "drop"), "tracks whose observations lie outside the fitted tissue (held "
                        "on its rim, residual over 3 noise): kept, or dropped and the fit rerun without them"),
    "holdout": _num(0.0, lo=0, hi=0.9, doc="fraction of the tracks held out of the fit for a predictive check"),
    "seed": _int(0, doc="seed of the held-out tracks' draw"),
    "watchdog": _num(600.0, lo=0, doc="seconds without progress after which the fit is stopped with an error "
                     "(0: off)"),
}
SCHEMAS = {
    "run": {"grid": _grid_keys, "metrics": METRICS, "model": _model_keys, "drive": DRIVE, "time": TIME,
            "output": OUTPUT, "precision": PRECISION, "cells": CELLS},
    "design": {"grid": _grid_keys, "design": DESIGN, "model": _model_keys, "output": OUTPUT, "precision": PRECISION},
    "sweep": {"grid": _grid_keys, "metrics": METRICS, "model": _model_keys, "drive": DRIVE, "time": TIME,
              "sweep": SWEEP, "output": OUTPUT, "precision": PRECISION},
    "infer": {"grid": _grid_keys, "data": DATA, "basis": BASIS, "model": _model_keys, "fit": FIT, "output": OUTPUT,
              "precision": PRECISION},
}
"""The tables of each command; a callable table is built from the registered domains."""


def _check_value(where: str, key: Key, value):
    if key.type is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"`{where}` must be true or false, got {value!r}")
        return value
    if key.type == (int, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"`{where}` must be a number, got {type(value).__name__} {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"`{where}` must be a finite number, got {value!r}")
    elif key.type is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"`{where}` must be an integer, got {type(value).__name__} {value!r}")
    elif key.type is list:
        if not isinstance(value, list) or not value or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            raise ConfigError(f"`{where}` must be a non-empty list of numbers, got {value!r}")
        bad = [i for i, v in enumerate(value) if not math.isfinite(float(v))]
        if bad:
            raise ConfigError(f"`{where}` must hold finite numbers: entry {bad[0]} is {value[bad[0]]!r}")
        return [float(v) for v in value]
    elif not isinstance(value, key.type):
        raise ConfigError(f"`{where}` must be a {key.type.__name__}, got {type(value).__name__} {value!r}")
    if key.choices is not None and value not in key.choices:
        raise ConfigError(f"`{where}` must be one of {', '.join(map(repr, key.choices))}, got {value!r}")
    if key.lo is not None and (value <= key.lo if key.lo_open else value < key.lo):
        raise ConfigError(f"`{where}` = {value!r} is out of range: must be {'>' if key.lo_open else '>='} {key.lo}")
    if key.hi is not None and value > key.hi:
        raise ConfigError(f"`{where}` = {value!r} is out of range: must be <= {key.hi}")
    return value


def validate(raw: dict, command: str) -> dict:
    """Check a parsed TOML document against the schema of `command`; fill in defaults."""
    from .._core.domain import domain_by_name

    schema = {t: (k() if callable(k) else k) for t, k in SCHEMAS[command].items()}
    out = {}
    for table in raw:
        if table not in schema:
            raise ConfigError(f"unknown table `[{table}]` for `activesolid {command}` (allowed: "
                              f"{', '.join(schema)})")
        if not isinstance(raw[table], dict):
            raise ConfigError(f"`{table}` must be a table `[{table}]`, got {raw[table]!r}")
    for table, keys in schema.items():
        given = raw.get(table, {})
        for k in given:
            if k not in keys:
                raise ConfigError(f"unknown key `{table}.{k}` (allowed: {', '.join(keys)})")
        section = {}
        for k, spec in keys.items():
            if k in given:
                section[k] = _check_value(f"{table}.{k}", spec, given[k])
            elif spec.required:
                raise ConfigError(f"missing required key `{table}.{k}`")
            else:
                section[k] = spec.default
        out[table] = section
    g = out["grid"]
    dom = domain_by_name(g["kind"])
    for table, own in (("grid", dom.config_grid_keys), ("model", dom.config_model_keys)):
        base = {"kind"} if table == "grid" else set(MODEL)
        for k in raw.get(table, {}):
            if k not in base and k not in own:
                owners = [d.name for d in _domains() if k in getattr(d, f"config_{table}_keys")]
                raise ConfigError(f"`{table}.{k}` does not apply to `grid.kind` = {g['kind']!r} (it is a key of "
                                  f"{', '.join(repr(o) for o in owners)})")
    try:
        grid = dom.grid_from_config(g)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"`grid`: {err}") from None
    with_rim = ", ".join(repr(d.name) for d in _domains() if d.grid_type.n_rims > 0)
    m = out.get("model")
    if m is not None and m["bulk_modulus"] <= 0.5:
        raise ConfigError(f"`model.bulk_modulus` = {m['bulk_modulus']} is unstable: the total bulk modulus "
                          "(B - 1/2) p0 must be positive, so B > 1/2 (paper special case iii); use e.g. 2.0")
    if m is not None:
        try:
            dom.check_config(out)
        except ValueError as err:
            raise ConfigError(str(err)) from None
    if "drive" in out and out["drive"]["kind"] == "convergent_extension" and grid.n_rims == 0:
        raise ConfigError(f"`drive.kind` = 'convergent_extension' needs a domain with a rim (`grid.kind` = "
                          f"{with_rim}); use 'uniform' on a {g['kind']}")
    if out.get("cells", {}).get("n_cells") and m is not None and not m["mechanics"]:
        raise ConfigError("`cells.n_cells` (a cell model alongside the run) needs `model.mechanics` = true: the cells "
                          "are force-balanced, so the continuum they are held against must be too")
    if out.get("cells", {}).get("n_cells") and out["cells"]["n_cells"] < 12:
        raise ConfigError(f"`cells.n_cells` = {out['cells']['n_cells']} is too few: at least 12 (on the torus, a 3 × 4 "
                          "periodic lattice), or 0 for no cell model")
    if command == "infer" and (out["data"]["tracks"] is None) == (out["data"]["piv"] is None):
        raise ConfigError("give exactly one of `data.tracks` and `data.piv`")
    if command == "infer":
        for k in ("circumference",):
            if out["data"][k] is not None and k not in dom.config_data_keys:
                owners = ", ".join(repr(x.name) for x in _domains() if k in x.config_data_keys)
                raise ConfigError(f"`data.{k}` does not apply to `grid.kind` = {g['kind']!r} (it is a key of {owners})")
    if command == "infer" and out["data"]["outline"] is not None and grid.n_rims != 1:
        one_rim = ", ".join(repr(d.name) for d in _domains() if d.grid_type.n_rims == 1)
        raise ConfigError(f"`data.outline` needs a domain with one rim, the outline (`grid.kind` = {one_rim}); a "
                          f"{g['kind']} has {'no outline' if grid.n_rims == 0 else f'{grid.n_rims} rims'}")
    if command == "design":
        d = out["design"]
        if d["problem"] not in dom.design_problems:
            have = ", ".join(repr(x.name) for x in _domains() if d["problem"] in x.design_problems)
            raise ConfigError(f"`design.problem` = {d['problem']!r} needs `grid.kind` = {have}")
    return out


def load_config(path, command: str) -> dict:
    """Read and validate a TOML config for `command` (``run``, ``design`` or ``sweep``)."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise ConfigError(f"config file {path!r} does not exist (see `activesolid examples`)")
    try:
        with open(path, "rb") as f:
            raw = tomllib.load(f)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from None
    return validate(raw, command)


def example_dir() -> str:
    return os.path.join(os.path.dirname(os.path.dirname(__file__)), "configs")  # the package's configs/


def examples() -> list[str]:
    d = example_dir()
    return sorted(f for f in os.listdir(d) if f.endswith(".toml"))
