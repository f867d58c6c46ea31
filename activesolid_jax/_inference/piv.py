"""PIV fields: the readers of particle image velocimetry exports (PIVlab .mat, OpenPIV and TSI text
files, arrays), in the package's units convention (docs/cli.md, "Data formats").
"""

from __future__ import annotations

import dataclasses
import os
import re

import numpy as np

from .._errors import DataError
from .observations import _read_arrays


@dataclasses.dataclass(frozen=True)
class PIVField:
    """A PIV velocity field in the data's units: `x` (nx,), `y` (ny,), `t` (nt,), `u`, `v` and
    `mask` of shape ``(nt, ny, nx)`` (`mask` True where the vector is valid)."""

    x: np.ndarray
    y: np.ndarray
    t: np.ndarray
    u: np.ndarray
    v: np.ndarray
    mask: np.ndarray
    source: str = "<arrays>"

    def __post_init__(self):
        nt, ny, nx = np.size(self.t), np.size(self.y), np.size(self.x)
        for name in ("x", "y", "t"):
            a = np.asarray(getattr(self, name), float)
            if a.ndim != 1 or not np.all(np.isfinite(a)):
                raise DataError(f"{self.source}: `{name}` must be a 1-D array of finite coordinates")
            if name == "t" and np.any(np.diff(a) <= 0):
                raise DataError(f"{self.source}: `t` must be strictly increasing")
        for name in ("u", "v", "mask"):
            if np.shape(getattr(self, name)) != (nt, ny, nx):
                raise DataError(f"{self.source}: `{name}` must have shape (nt, ny, nx) = {(nt, ny, nx)}, got "
                                f"{np.shape(getattr(self, name))}")
        m = np.asarray(self.mask, bool)
        for name in ("u", "v"):
            bad = np.argwhere(m & ~np.isfinite(np.asarray(getattr(self, name), float)))
            if bad.size:
                k, j, i = bad[0]
                raise DataError(f"{self.source}: `{name}`[{k}, {j}, {i}] is NaN or infinite where `mask` is True "
                                "(mask the vector instead)")

    def samples(self):
        """``(t, points, velocity)`` of the valid vectors: times (m,), complex positions (m,)
        and complex velocities ``u + i v`` (m,), masked vectors skipped."""
        k, j, i = np.nonzero(np.asarray(self.mask, bool))
        X, Y, T = np.asarray(self.x, float), np.asarray(self.y, float), np.asarray(self.t, float)
        vel = np.asarray(self.u, float)[k, j, i] + 1j * np.asarray(self.v, float)[k, j, i]
        return T[k], X[i] + 1j * Y[j], vel


def read_piv(path: str | os.PathLike, *, frame_interval: float | None = None) -> PIVField:
    """Read a PIV field: ``.npz`` or netCDF (``x, y, t, u, v`` and optional ``mask``), a
    PIVlab ``.mat`` export, or OpenPIV text files (a folder of them, or a glob such as
    ``piv/*.txt``). The last two carry no times: frame ``k`` is at ``k * frame_interval``."""
    path = os.fspath(path)
    if any(c in path for c in "*?[") or os.path.isdir(path):
        return _read_openpiv(path, frame_interval)
    if not os.path.exists(path):
        raise DataError(f"{path}: no such file")
    ext = os.path.splitext(path)[1].lower()
    if ext == ".mat":
        return _read_pivlab(path, frame_interval)
    if ext in (".txt", ".vec", ".dat"):
        return _read_openpiv(path, frame_interval)
    if ext not in (".npz", ".nc"):
        raise DataError(f"{path}: unknown PIV format (expected .npz, .nc, a PIVlab .mat or OpenPIV .txt files)")
    d = _read_arrays(path, ("x", "y", "t", "u", "v"), optional=("mask",))
    u, v = np.asarray(d["u"], float), np.asarray(d["v"], float)
    if "mask" in d:
        mask = np.asarray(d["mask"], bool)
    else:  # valid where finite; mismatched shapes are reported by PIVField
        mask = np.isfinite(u) & np.isfinite(v) if u.shape == v.shape else np.isfinite(u)
    return PIVField(np.asarray(d["x"], float), np.asarray(d["y"], float), np.asarray(d["t"], float), u, v, mask,
                    source=path)


def _need_interval(path, frame_interval, fmt):
    if frame_interval is None or not float(frame_interval) > 0:
        raise DataError(f"{path}: {fmt} files carry no times; give the time between frames "
                        "(`data.frame_interval`, in `time_unit`)")
    return float(frame_interval)


def _read_pivlab(path, frame_interval):
    """PIVlab's MAT export: cell arrays (one cell per frame) ``x``, ``y`` (meshgrids),
    ``u_filtered``/``v_filtered`` (or ``u_original``/``v_original``) and ``typevector_*``
    (1 valid, 0 masked, 2 interpolated: only 1 is kept)."""
    import scipy.io

    dt = _need_interval(path, frame_interval, "PIVlab")
    try:
        m = scipy.io.loadmat(path)
    except (ValueError, OSError, NotImplementedError) as err:
        raise DataError(f"{path}: not a readable MAT file ({err})") from None
    kind = "filtered" if "u_filtered" in m and np.size(m["u_filtered"]) and np.size(np.ravel(m["u_filtered"])[0]) \
        else "original"
    need = ("x", "y", f"u_{kind}", f"v_{kind}")
    missing = [k for k in need if k not in m]
    if missing:
        raise DataError(f"{path}: not a PIVlab export: missing {', '.join(missing)}")

    def cells(name):
        a = m[name]
        return [np.asarray(c, float) for c in np.ravel(a)] if a.dtype == object else [np.asarray(a, float)]

    X, Y, U, V = (cells(k) for k in need)
    tv = cells(f"typevector_{kind}") if f"typevector_{kind}" in m else [np.ones_like(u) for u in U]
    nt = len(U)
    x, y = X[0][0, :], Y[0][:, 0]
    for k in range(nt):
        if U[k].shape != (y.size, x.size) or V[k].shape != U[k].shape:
            raise DataError(f"{path}: frame {k + 1}: u and v must have the grid's shape {(y.size, x.size)}")
    u, v = np.stack(U), np.stack(V)
    mask = np.stack(tv) == 1
    mask &= np.isfinite(u) & np.isfinite(v)
    return PIVField(x, y, dt * np.arange(nt), np.where(mask, u, 0.0), np.where(mask, v, 0.0), mask, source=path)


_PIV_TEXT = (".txt", ".vec", ".dat")


def _piv_text_table(f):
    """One PIV text file as ``{column: values}``: OpenPIV's ``# x y u v [flags mask]`` table
    (whitespace or commas), or a TSI/Insight ``.vec`` file (``TITLE=``, ``VARIABLES="X mm",
    "Y mm", "U m/s", "V m/s", "CHC"``, ``ZONE`` header lines, comma-separated rows; a vector is
    valid where ``CHC > 0``)."""
    with open(f, errors="replace") as fh:
        text = fh.read()
    lines = text.splitlines()
    head_lines = [ln for ln in lines[:5] if ln.strip().upper().startswith(("TITLE", "VARIABLES", "ZONE"))]
    if head_lines:  # TSI / Insight .vec
        var = re.search(r'VARIABLES\s*=\s*((?:"[^"]*"\s*,?\s*)+)', " ".join(head_lines), flags=re.IGNORECASE)
        names = re.findall(r'"([^"]*)"', var.group(1)) if var else []
        cols = [n.split()[0].lower() if n.split() else "" for n in names]
        body = [ln for ln in lines if ln.strip() and not ln.strip().upper().startswith(("TITLE", "VARIABLES",
                                                                                         "ZONE", "DATASET"))]
        if not {"x", "y", "u", "v"} <= set(cols):
            raise DataError(f"{f}: a TSI .vec header needs the variables X, Y, U, V, got {names}")
    else:
        head = lines[0].lstrip("#").replace(",", " ").split() if lines else []
        cols = [re.sub(r"\[.*\]$", "", h.strip().lower()) for h in head]
        body = [ln for ln in lines[1:] if ln.strip() and not ln.lstrip().startswith("#")]
        if not {"x", "y", "u", "v"} <= set(cols):
            raise DataError(f"{f}: row 1: expected OpenPIV's header `# x y u v [flags mask]` or a TSI .vec header, "
                            f"got {' '.join(head)!r}")
    try:
        a = np.array([[float(c) for c in ln.replace(",", " ").split()] for ln in body], float)
    except ValueError as err:
        raise DataError(f"{f}: not a table of numbers ({err})") from None
    if a.ndim != 2 or a.shape[0] == 0 or a.shape[1] < 4:
        raise DataError(f"{f}: no rows of at least four numbers (x y u v)")
    d = {c: a[:, i] for i, c in enumerate(cols) if i < a.shape[1]}
    if "chc" in d:  # TSI's choice code: > 0 valid
        d["flags"] = np.where(d.pop("chc") > 0, 0.0, 1.0)
    return d


def _read_openpiv(path, frame_interval):
    """PIV text files, one per frame (sorted by name; a folder of them or a glob): OpenPIV's
    output (``openpiv.tools.save``: a header ``# x y u v flags mask`` and one row per vector;
    vectors with a non-zero flag or mask are invalid) or TSI/Insight ``.vec`` files
    (:func:`_piv_text_table`)."""
    import glob

    if os.path.isdir(path):
        files = sorted(f for f in glob.glob(os.path.join(path, "*")) if f.lower().endswith(_PIV_TEXT))
    else:
        files = sorted(glob.glob(path))
    if not files:
        raise DataError(f"{path}: no PIV text files (OpenPIV or TSI: {', '.join(_PIV_TEXT)})")
    dt = _need_interval(path, frame_interval, "OpenPIV")
    frames = [(f, _piv_text_table(f)) for f in files]
    x, y = np.unique(frames[0][1]["x"]), np.unique(frames[0][1]["y"])
    nt = len(frames)
    u = np.zeros((nt, y.size, x.size))
    v = np.zeros_like(u)
    mask = np.zeros(u.shape, bool)
    for k, (f, d) in enumerate(frames):
        if not (np.array_equal(np.unique(d["x"]), x) and np.array_equal(np.unique(d["y"]), y)):
            raise DataError(f"{f}: the vectors are not on the grid of {frames[0][0]}")
        i, j = np.searchsorted(x, d["x"]), np.searchsorted(y, d["y"])
        ok = np.ones(i.size, bool)
        for key in ("flags", "mask"):
            if key in d:
                ok &= d[key] == 0
        ok &= np.isfinite(d["u"]) & np.isfinite(d["v"])
        u[k, j, i], v[k, j, i], mask[k, j, i] = np.where(ok, d["u"], 0), np.where(ok, d["v"], 0), ok
    return PIVField(x, y, dt * np.arange(nt), u, v, mask, source=path)
