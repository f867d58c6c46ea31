"""Tissue outlines: the reader of a segmented tissue boundary over time (CSV t, x, y or .npz), its
checks (a closed, simple curve) and point-in-polygon tests (docs/cli.md, "Data formats").
"""

from __future__ import annotations

import csv
import dataclasses
import os

import numpy as np

from .._errors import DataError
from .observations import _read_arrays


@dataclasses.dataclass(frozen=True)
class Outline:
    """Tissue outlines: closed polygons ``vertices[k]`` (complex, data units) at times ``t[k]``."""

    t: np.ndarray
    vertices: tuple
    source: str = "<arrays>"

    def __post_init__(self):
        if len(self.vertices) != np.size(self.t):
            raise DataError(f"{self.source}: one polygon per time is needed")
        for k, poly in enumerate(self.vertices):
            p = np.asarray(poly, complex)
            if p.ndim != 1 or p.size < 3 or not np.all(np.isfinite(p)):
                raise DataError(f"{self.source}: outline at t = {self.t[k]:g}: a closed polygon needs at least "
                                "3 finite vertices")
            hit = self_intersection(p)
            if hit is not None:
                raise DataError(f"{self.source}: outline at t = {self.t[k]:g} intersects itself (edges {hit[0]} "
                                f"and {hit[1]}); give a simple closed polygon")

    def check_inside(self, points, what: str, frame: int = 0) -> None:
        """``DataError`` if any of the complex `points` lies outside the outline of `frame`."""
        inside = points_in_polygon(np.asarray(points, complex), np.asarray(self.vertices[frame], complex))
        if not np.all(inside):
            i = int(np.flatnonzero(~inside)[0])
            raise DataError(f"{self.source}: {what} {i} at {complex(points[i]):.4g} lies outside the tissue outline "
                            f"at t = {self.t[frame]:g}")


def read_outline(path: str | os.PathLike) -> Outline:
    """Read outlines from CSV (``t, x, y`` vertex rows) or ``.npz`` (``t``, ``x``, ``y``)."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise DataError(f"{path}: no such file")
    ext = os.path.splitext(path)[1].lower()
    if ext == ".npz":
        d = _read_arrays(path, ("t", "x", "y"))
        t = np.atleast_1d(np.asarray(d["t"], float))
        x, y = np.atleast_2d(d["x"]), np.atleast_2d(d["y"])
        return Outline(t, tuple(x[k] + 1j * y[k] for k in range(t.size)), source=path)
    if ext != ".csv":
        raise DataError(f"{path}: unknown outline format {ext!r} (expected .csv or .npz)")
    with open(path, newline="", encoding="utf-8-sig") as fh:
        rows = list(csv.reader(fh))
    header = [h.strip().lower() for h in rows[0]] if rows else []
    missing = [k for k in ("t", "x", "y") if k not in header]
    if missing:
        raise DataError(f"{path}: row 1 (header): missing columns {', '.join(f'`{k}`' for k in missing)}")
    col = [header.index(k) for k in ("t", "x", "y")]
    vals = []
    for r, row in enumerate(rows[1:], start=2):
        if not any(c.strip() for c in row):
            continue
        rec = []
        for name, i in zip("txy", col):
            cell = row[i].strip() if i < len(row) else ""
            try:
                v = float(cell)
            except ValueError:
                raise DataError(f"{path}: row {r}, column `{name}`: not a number ({cell!r})") from None
            if not np.isfinite(v):
                raise DataError(f"{path}: row {r}, column `{name}`: NaN or infinite value")
            rec.append(v)
        vals.append(rec)
    a = np.asarray(vals, float).reshape(-1, 3)
    ts = np.unique(a[:, 0])
    return Outline(ts, tuple(a[a[:, 0] == t, 1] + 1j * a[a[:, 0] == t, 2] for t in ts), source=path)


def self_intersection(p: np.ndarray):
    """The first pair of non-adjacent edges of the closed polygon `p` that cross, or None."""
    a, b = p, np.roll(p, -1)
    n = p.size

    def cross(u, v):
        return u.real * v.imag - u.imag * v.real

    for i in range(n):
        j = np.arange(i + 2, n)
        if i == 0:
            j = j[j != n - 1]
        if j.size == 0:
            continue
        d1 = cross(b[i] - a[i], a[j] - a[i])
        d2 = cross(b[i] - a[i], b[j] - a[i])
        d3 = cross(b[j] - a[j], a[i] - a[j])
        d4 = cross(b[j] - a[j], b[i] - a[j])
        hit = (d1 * d2 < 0) & (d3 * d4 < 0)
        if np.any(hit):
            return i, int(j[np.argmax(hit)])
    return None


def points_in_polygon(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even–odd rule: which complex `points` lie inside the closed polygon `poly`."""
    x, y = points.real[:, None], points.imag[:, None]
    a, b = poly[None, :], np.roll(poly, -1)[None, :]
    crosses = (a.imag > y) != (b.imag > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xint = a.real + (y - a.imag) * (b.real - a.real) / (b.imag - a.imag)
    return np.sum(crosses & (x < xint), axis=1) % 2 == 1
