"""Observed tissue motion: readers for cell tracks, PIV fields and tissue outlines, and the
units they are measured in.

Data come in the units of the microscope (µm and minutes, say) on irregular points, with
gaps. Everything here is plain NumPy: the readers validate the files (errors name the file,
the row and the column), and :class:`Units` converts once into the simulation's
dimensionless units (lengths in units of `length_scale`, times in units of `time_scale`) and
back. Inference (``activesolid_jax._inference.inference``) works in simulation units only.

**Formats.**

- Tracks, CSV: a header row with the columns ``track_id, t, x, y`` (any order, extra
  columns ignored, names case-insensitive; a unit after a name, ``x [um]`` or ``t (min)``, is
  the column's declared unit), or TrackMate's spot-table export
  (``TRACK_ID, POSITION_T, POSITION_X, POSITION_Y``, whose three extra header rows of names
  and units are read: the units row sets :attr:`Tracks.length_unit` and
  :attr:`Tracks.time_unit`; spots with an empty ``TRACK_ID`` belong to no track and are
  skipped and counted). CellProfiler's per-object table with ``TrackObjects`` columns
  (``ImageNumber``, ``Location_Center_X/Y``, ``TrackObjects_Label_N`` and the parent
  columns: pixels and frames). Any other CSV through a column mapping (`columns`).
  TrackMate's native XML export (``.xml``: spots, the edges of the kept tracks, the model's
  units). Branched tracks (divisions, merges) of TrackMate and CellProfiler are cut into
  unbranched segments, along the file's links where it has them (``_inference.track_formats``). A Cell Tracking
  Challenge result (a folder with ``res_track.txt`` and ``mask*.tif`` label images, or
  ``man_track.txt`` and ``man_track*.tif``: centroids in pixels, times in frames). The same
  columns as the CSV in ``.npz`` or netCDF (``.nc``) files.
- PIV, ``.npz`` or netCDF: ``x`` (nx,), ``y`` (ny,), ``t`` (nt,), ``u`` and ``v`` of shape
  ``(nt, ny, nx)`` and an optional boolean ``mask`` (True where a vector is valid). PIVlab's
  MAT export (cell arrays ``x, y, u_filtered, v_filtered, typevector_filtered``, or the
  ``_original`` ones) and OpenPIV's text files (``# x y u v flags mask``, one file per frame)
  carry no times: frame ``k`` is at ``k * frame_interval``.
- Outlines, CSV with columns ``t, x, y`` (the vertices of one closed polygon per time, in
  order, counter-clockwise or not), or ``.npz`` with ``t`` (nt,) and ``x``, ``y`` of shape
  ``(nt, n_vertices)``.
"""

from __future__ import annotations

import csv
import dataclasses
import os
import re

import numpy as np

from .._errors import DataError

#: lengths in micrometres per unit
LENGTH_UNITS = {"nm": 1e-3, "um": 1.0, "µm": 1.0, "μm": 1.0, "micron": 1.0, "microns": 1.0, "micrometre": 1.0,
                "micrometer": 1.0, "mm": 1e3, "cm": 1e4, "m": 1e6}
#: times in minutes per unit
TIME_UNITS = {"s": 1 / 60, "sec": 1 / 60, "second": 1 / 60, "seconds": 1 / 60, "min": 1.0, "minute": 1.0,
              "minutes": 1.0, "h": 60.0, "hour": 60.0, "hours": 60.0}


@dataclasses.dataclass(frozen=True)
class Units:
    """The data's units and the scales that make them dimensionless.

    A length ``x`` in `length_unit` is ``x / length_scale`` in simulation units (so
    `length_scale` is the simulation's unit length, in `length_unit`: e.g. the tissue's
    radius on the disk, the side of the periodic cell on the torus); a time ``t`` in
    `time_unit` is ``t / time_scale``. Velocities scale by ``time_scale / length_scale``.
    """

    length_unit: str
    time_unit: str
    length_scale: float
    time_scale: float

    def __post_init__(self):
        for name, table in (("length_unit", LENGTH_UNITS), ("time_unit", TIME_UNITS)):
            v = getattr(self, name)
            if not isinstance(v, str) or not v:
                raise DataError(f"`{name}` is missing (give one of {', '.join(sorted(table))})")
            if v not in table:
                raise DataError(f"`{name}` = {v!r} is not a known unit (known: {', '.join(sorted(table))})")
        for name in ("length_scale", "time_scale"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) \
                    or not np.isfinite(v) or v <= 0:
                raise DataError(f"`{name}` must be a positive number (in `{name[:-6]}_unit`), got {v!r}")

    def length(self, x):
        """Data lengths → simulation lengths."""
        return np.asarray(x, float) / self.length_scale

    def time(self, t):
        """Data times → simulation times."""
        return np.asarray(t, float) / self.time_scale

    def velocity(self, v):
        """Data velocities (`length_unit` per `time_unit`) → simulation velocities."""
        return np.asarray(v, float) * self.time_scale / self.length_scale

    def to_length(self, x):
        """Simulation lengths → data lengths."""
        return np.asarray(x) * self.length_scale

    def to_time(self, t):
        """Simulation times → data times."""
        return np.asarray(t) * self.time_scale

    def to_rate(self, r):
        """Simulation rates (1/time) → data rates (1/`time_unit`)."""
        return np.asarray(r) / self.time_scale


@dataclasses.dataclass(frozen=True)
class Tracks:
    """Cell (or nucleus) tracks: one row per observation, in the data's units.

    `track_id` (int), `t`, `x`, `y` are 1-D arrays of the same length; `source` names the file.
    """

    track_id: np.ndarray
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    source: str = "<arrays>"
    rows: np.ndarray | None = None
    """The file's row (or, for XML, spot ID) of each observation, for messages; None: entry index."""
    length_unit: str | None = None
    """The unit of `x`, `y` the file declares (TrackMate's units row or XML attributes; CTC:
    'pixel'), or None when it declares none."""
    time_unit: str | None = None
    """The unit of `t` the file declares (CTC: 'frame'), or None."""
    skipped: int = 0
    """Spots the reader skipped: they belong to no track, or are the single spot of a segment
    of a branched track."""
    split: int = 0
    """Branched tracks the reader cut into unbranched segments (``_inference.track_formats``)."""
    calibration: tuple | None = None
    """``(pixel_size, unit)`` the file declares for positions in pixels (a CTC label image
    saved by ImageJ), or None."""

    def __post_init__(self):
        n = np.shape(self.track_id)[0] if np.ndim(self.track_id) == 1 else -1
        for name in ("track_id", "t", "x", "y"):
            a = np.asarray(getattr(self, name))
            if a.ndim != 1 or a.shape[0] != n:
                raise DataError(f"{self.source}: `{name}` must be a 1-D array of the same length as `track_id`")
        _check_rows(self.source, np.asarray(self.track_id), np.asarray(self.t, float), np.asarray(self.x, float),
                    np.asarray(self.y, float), rows=self.rows)

    def where(self, i: int) -> str:
        """``"row R"`` (or ``"entry i"``) of observation `i`, for messages."""
        return f"row {int(self.rows[i])}" if self.rows is not None else f"entry {i}"

    def subset(self, keep) -> "Tracks":
        """The observations where the boolean array `keep` is True (tracks left with fewer
        than two observations are dropped too)."""
        keep = np.asarray(keep, bool).copy()
        tid = np.asarray(self.track_id)
        ids, counts = np.unique(tid[keep], return_counts=True)
        keep &= np.isin(tid, ids[counts >= 2])
        rows = None if self.rows is None else np.asarray(self.rows)[keep]
        return dataclasses.replace(self, track_id=tid[keep], t=np.asarray(self.t)[keep], x=np.asarray(self.x)[keep],
                                   y=np.asarray(self.y)[keep], rows=rows)

    @property
    def frames(self) -> np.ndarray:
        """The sorted distinct observation times (irregular spacing allowed)."""
        return np.unique(np.asarray(self.t, float))

    @property
    def ids(self) -> np.ndarray:
        return np.unique(np.asarray(self.track_id))

    def as_grid(self):
        """``(ids, frames, positions, mask)``: complex positions of shape ``(n_tracks, n_frames)``
        with ``mask`` False where a track has no observation at a frame (a gap: skipped by the
        fit, never interpolated)."""
        ids, frames = self.ids, self.frames
        ii = np.searchsorted(ids, np.asarray(self.track_id))
        kk = np.searchsorted(frames, np.asarray(self.t, float))
        pos = np.zeros((ids.size, frames.size), complex)
        mask = np.zeros((ids.size, frames.size), bool)
        pos[ii, kk] = np.asarray(self.x, float) + 1j * np.asarray(self.y, float)
        mask[ii, kk] = True
        return ids, frames, pos, mask


def _check_rows(source, tid, t, x, y, rows):
    def where(i):
        return f"row {rows[i]}" if rows is not None else f"entry {i}"

    for name, a in (("t", t), ("x", x), ("y", y)):
        big = np.flatnonzero(np.isfinite(a) & (np.abs(a) > 1e12))
        if big.size:
            raise DataError(f"{source}: {where(big[0])} (track {tid[big[0]]}), column `{name}`: {a[big[0]]:g} is not a "
                            "plausible coordinate (|value| > 1e12)")

    for name, a in (("t", t), ("x", x), ("y", y)):
        bad = np.flatnonzero(~np.isfinite(a))
        if bad.size:
            raise DataError(f"{source}: {where(bad[0])} (track {tid[bad[0]]}), column `{name}`: NaN or infinite "
                            "value")
    order = np.lexsort((t, tid))
    dup = np.flatnonzero((np.diff(tid[order]) == 0) & (np.diff(t[order]) == 0))
    if dup.size:
        i = order[dup[0] + 1]
        raise DataError(f"{source}: {where(i)}: duplicated (track, time) = ({tid[i]}, {t[i]:g}); each track has "
                        "at most one position per time")
    ids, counts = np.unique(tid, return_counts=True)
    if np.any(counts < 2):
        raise DataError(f"{source}: track {ids[np.argmax(counts < 2)]} has a single point; a track needs at least "
                        "two observations")


_TRACK_COLUMNS = {"track_id": ("track_id", "track", "trackid"), "t": ("t", "time", "frame_time"),
                  "x": ("x",), "y": ("y",)}
_TRACKMATE = {"track_id": "TRACK_ID", "t": "POSITION_T", "x": "POSITION_X", "y": "POSITION_Y"}


def read_tracks(path: str | os.PathLike, *, columns: dict | None = None) -> Tracks:
    """Read tracks from CSV (generic, TrackMate spot table or CellProfiler ``TrackObjects``
    table), TrackMate XML, a Cell Tracking Challenge result (folder or ``res_track.txt``),
    ``.npz`` or netCDF; see the module docs. `columns` maps ``track_id, t, x, y`` to the
    column names of any other CSV (e.g. ``{"track_id": "Parent", "t": "Time", "x":
    "Position X", "y": "Position Y"}``). Branched TrackMate and CellProfiler tracks are cut
    into segments (``Tracks.split`` counts them)."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise DataError(f"{path}: no such file")
    if columns is not None and not path.lower().endswith(".csv"):
        raise DataError(f"{path}: `columns` (`data.columns`) applies to CSV files only")
    if os.path.isdir(path) or os.path.basename(path).lower() in ("res_track.txt", "man_track.txt"):
        return _read_ctc(path)
    ext = os.path.splitext(path)[1].lower()
    if ext == ".csv":
        return _read_tracks_csv(path, columns)
    if ext == ".xml":
        return _read_trackmate_xml(path)
    if ext in (".npz", ".nc"):
        cols = _read_arrays(path, ("track_id", "t", "x", "y"))
        return Tracks(np.asarray(cols["track_id"]).astype(int), *(np.asarray(cols[k], float) for k in "txy"),
                      source=path)
    raise DataError(f"{path}: unknown track format {ext!r} (expected .csv, TrackMate .xml, .npz, .nc, or a Cell "
                    "Tracking Challenge folder / res_track.txt)")


def _read_arrays(path, names, optional=()):
    if path.lower().endswith(".npz"):
        with np.load(path) as f:
            data = {k: f[k] for k in f.files}
    else:
        try:
            import xarray as xr
        except ImportError as err:  # pragma: no cover - xarray is a dependency
            raise DataError(f"{path}: reading netCDF needs xarray") from err
        with xr.open_dataset(path) as ds:
            data = {k: np.asarray(ds[k].values) for k in list(ds.variables)}
    missing = [k for k in names if k not in data]
    if missing:
        raise DataError(f"{path}: missing {'column' if len(missing) == 1 else 'columns'} "
                        f"{', '.join(f'`{k}`' for k in missing)} (has: {', '.join(sorted(data))})")
    return {k: data[k] for k in tuple(names) + tuple(optional) if k in data}


def _unit_of(cell: str) -> str | None:
    """A unit cell of TrackMate's units row: ``"(micron)"`` → ``"micron"``; None if empty."""
    u = cell.strip().strip("()").strip()
    return u or None


def _read_tracks_csv(path, columns=None):
    from .track_formats import cellprofiler_columns, map_columns, read_cellprofiler, split_branches

    with open(path, newline="", encoding="utf-8-sig") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise DataError(f"{path}: empty file")
    header = [h.strip() for h in rows[0]]
    # a unit in the header, "x [um]" or "t (min)", is the column's declared unit
    named = [re.match(r"^(.*?)\s*(?:\[([^\]]*)\]|\(([^)]*)\))$", h) for h in header]
    head_units = [((m.group(2) or m.group(3) or "").strip() or None) if m else None for m in named]
    lower = [(m.group(1) if m else h).strip().lower() for m, h in zip(named, header)]
    trackmate = columns is None and all(v in header for v in _TRACKMATE.values())
    cp = None if columns is not None or trackmate else cellprofiler_columns(header)
    if cp is not None:
        tid, t, x, y, rws, links, skipped = read_cellprofiler(path, rows, header, cp)
        tid, t, x, y, rws, n_split, dropped = split_branches(path, tid, t, x, y, rws, links)
        return Tracks(tid, t, x, y, source=path, rows=rws, length_unit="pixel", time_unit="frame",
                      skipped=skipped + dropped, split=n_split)
    if columns is not None:
        col = map_columns(path, header, columns)
        skip = 0
    elif trackmate:
        col = {k: header.index(v) for k, v in _TRACKMATE.items()}
        skip = 3  # TrackMate's rows of names, short names and units
    else:
        col = {}
        for k, names in _TRACK_COLUMNS.items():
            hit = [i for i, h in enumerate(lower) if h in names]
            if hit:
                col[k] = hit[0]
        missing = [k for k in _TRACK_COLUMNS if k not in col]
        if missing:
            raise DataError(f"{path}: row 1 (header): missing {'column' if len(missing) == 1 else 'columns'} "
                            f"{', '.join(f'`{k}`' for k in missing)}; expected track_id, t, x, y (or TrackMate's "
                            "TRACK_ID, POSITION_T, POSITION_X, POSITION_Y, or CellProfiler's TrackObjects "
                            "columns), or map the file's columns with `data.columns`")
        skip = 0
    body, numbers = rows[1:], []
    n_text = _leading_text_rows(body, col, skip)
    length_unit = head_units[col["x"]] if columns is None and not trackmate else None
    time_unit = head_units[col["t"]] if columns is None and not trackmate else None
    for row in body[:n_text]:  # TrackMate's units row: "(micron)", "(sec)", ...
        cells = {k: (row[i].strip() if i < len(row) else "") for k, i in col.items()}
        if cells["x"].startswith("(") or cells["t"].startswith("("):
            length_unit, time_unit = _unit_of(cells["x"]), _unit_of(cells["t"])
    first = 1 + n_text
    skipped = 0
    for r, row in enumerate(rows[first:], start=first + 1):
        if not any(c.strip() for c in row):
            continue
        i_tid = col["track_id"]
        cell_tid = row[i_tid].strip() if i_tid < len(row) else ""
        if trackmate and cell_tid in ("", "None", "NaN", "nan"):
            skipped += 1  # a spot that belongs to no track
            continue
        vals = []
        for k in ("track_id", "t", "x", "y"):
            i = col[k]
            cell = row[i].strip() if i < len(row) else ""
            try:
                vals.append(float(cell))
            except ValueError:
                raise DataError(f"{path}: row {r}, column `{header[i]}`: not a number ({cell!r})") from None
        numbers.append((r, *vals))
    if not numbers:
        raise DataError(f"{path}: no data rows" + (f" ({skipped} spots belong to no track)" if skipped else ""))
    a = np.asarray(numbers, float)
    tid = a[:, 1]
    if np.any(tid != np.round(tid)):
        i = int(np.flatnonzero(tid != np.round(tid))[0])
        raise DataError(f"{path}: row {int(a[i, 0])}, column `{header[col['track_id']]}`: a track id must be an "
                        f"integer, got {tid[i]:g}")
    tid, t, x, y, rws, n_split, dropped = tid.astype(np.int64), a[:, 2], a[:, 3], a[:, 4], a[:, 0].astype(int), 0, 0
    if trackmate:  # a branched TrackMate track: segments (a generic CSV's repeated times are an error)
        tid, t, x, y, rws, n_split, dropped = split_branches(path, tid, t, x, y, rws)
    return Tracks(tid, t, x, y, source=path, rows=rws, length_unit=length_unit, time_unit=time_unit,
                  skipped=skipped + dropped, split=n_split)


def _read_trackmate_xml(path):
    """TrackMate's native XML export: the spots of ``AllSpots``, their tracks from the edges
    of ``AllTracks`` (kept: ``FilteredTracks``), units from the ``Model`` attributes. Spots in
    no track are skipped and counted; a branched track (a division or a merge) is cut into
    segments along its edges (``_inference.track_formats``)."""
    import xml.etree.ElementTree as ET

    from .track_formats import split_branches

    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as err:
        raise DataError(f"{path}: not valid XML ({err})") from None
    model = root.find("Model") if root.tag != "Model" else root
    if model is None or model.find("AllSpots") is None:
        raise DataError(f"{path}: not a TrackMate file (no <Model> with <AllSpots>)")
    spots = {}
    for sp in model.find("AllSpots").iter("Spot"):
        try:
            sid = int(sp.get("ID"))
            spots[sid] = tuple(float(sp.get(k)) for k in ("POSITION_T", "POSITION_X", "POSITION_Y"))
        except (TypeError, ValueError):
            raise DataError(f"{path}: spot {sp.get('ID')!r}: missing or non-numeric ID, POSITION_T, POSITION_X or "
                            "POSITION_Y") from None
    kept = None
    ft = model.find("FilteredTracks")
    if ft is not None:
        kept = {int(t.get("TRACK_ID")) for t in ft.iter("TrackID")}
    member, edges = {}, []
    tracks_el = model.find("AllTracks")
    for tr in ([] if tracks_el is None else tracks_el.iter("Track")):
        tid = int(tr.get("TRACK_ID"))
        if kept is not None and tid not in kept:
            continue
        for e in tr.iter("Edge"):
            a, b = int(e.get("SPOT_SOURCE_ID")), int(e.get("SPOT_TARGET_ID"))
            member[a] = member[b] = tid
            edges.append((a, b))
    sids = np.array(sorted(s for s in member if s in spots), int)
    skipped = len(spots) - sids.size
    if sids.size == 0:
        raise DataError(f"{path}: no spot belongs to a track ({len(spots)} spots)")
    tid = np.array([member[s] for s in sids], int)
    txy = np.array([spots[s] for s in sids], float)
    # branched tracks (a division or a merge): cut into segments along the edges
    index = {int(s): k for k, s in enumerate(sids)}
    links = [(index[a], index[b]) for a, b in edges if a in index and b in index]
    tid, t, x, y, sids, n_split, dropped = split_branches(path, tid, txy[:, 0], txy[:, 1], txy[:, 2], sids, links)
    lu, tu = model.get("spatialunits"), model.get("timeunits")
    return Tracks(tid, t, x, y, source=path, rows=sids, length_unit=lu, time_unit=tu, skipped=skipped + dropped,
                  split=n_split)


def _read_ctc(path):
    """A Cell Tracking Challenge result: ``res_track.txt`` (or ``man_track.txt``), one line
    ``L B E P`` per track (label, first and last frame, parent), and the label images
    ``mask%03d.tif`` (``man_track%03d.tif``) beside it; a cell's position in a frame is the
    centroid of its label there (pixels, x = column, y = row), its time the frame index.
    Daughters are tracks of their own (the parent link is not used). The pixel size, where the
    first label image declares one (ImageJ's ``unit=`` and X resolution), is kept in
    ``Tracks.calibration``; the frame interval is never in these files (``data.frame_interval``)."""
    from PIL import Image

    folder = path if os.path.isdir(path) else os.path.dirname(path)
    txt = path if not os.path.isdir(path) else next(
        (os.path.join(folder, n) for n in ("res_track.txt", "man_track.txt")
         if os.path.exists(os.path.join(folder, n))),
        None)
    if txt is None:
        raise DataError(f"{path}: no res_track.txt or man_track.txt (Cell Tracking Challenge format)")
    prefix = "mask" if os.path.basename(txt) == "res_track.txt" else "man_track"
    table = []
    with open(txt) as fh:
        for r, line in enumerate(fh, start=1):
            if not line.strip():
                continue
            parts = line.split()
            try:
                L, B, E, P = (int(v) for v in parts)
            except ValueError:
                raise DataError(f"{txt}: row {r}: expected four integers `L B E P`, got {line.strip()!r}") from None
            if E < B or L <= 0:
                raise DataError(f"{txt}: row {r}: track {L} ends (frame {E}) before it begins (frame {B})")
            table.append((L, B, E, r))
    if not table:
        raise DataError(f"{txt}: no tracks")
    frames = sorted({k for _, B, E, _ in table for k in range(B, E + 1)})
    out, first_image = [], None
    for k in frames:
        name = next((os.path.join(folder, f"{prefix}{k:0{w}d}.tif") for w in (3, 4)
                     if os.path.exists(os.path.join(folder, f"{prefix}{k:0{w}d}.tif"))), None)
        if name is None:
            raise DataError(f"{folder}: the label image of frame {k} ({prefix}{k:03d}.tif) is missing")
        first_image = first_image or name
        lab = np.asarray(Image.open(name))
        if lab.ndim != 2:
            raise DataError(f"{name}: a 2-D label image is needed, got shape {lab.shape}")
        lab = lab.astype(np.int64).ravel()
        n = int(lab.max()) + 1
        yy, xx = np.divmod(np.arange(lab.size), np.asarray(Image.open(name)).shape[1])
        cnt = np.bincount(lab, minlength=n)
        cx, cy = np.bincount(lab, xx, minlength=n), np.bincount(lab, yy, minlength=n)
        for L, B, E, r in table:
            if B <= k <= E:
                if L >= n or cnt[L] == 0:
                    raise DataError(f"{txt}: row {r}: track {L} has no pixel in frame {k} ({name})")
                out.append((L, k, cx[L] / cnt[L], cy[L] / cnt[L], r))
    from .track_formats import tiff_calibration

    a = np.asarray(out, float)
    return Tracks(a[:, 0].astype(int), a[:, 1], a[:, 2], a[:, 3], source=txt, rows=a[:, 4].astype(int),
                  length_unit="pixel", time_unit="frame", calibration=tiff_calibration(first_image))


def _leading_text_rows(body, col, at_most):
    """How many rows after the header are non-numeric header rows (TrackMate: three)."""
    n = 0
    for row in body[:at_most]:
        try:
            float(row[col["x"]])
            break
        except (ValueError, IndexError):
            n += 1
    return n


def calibrate(tracks, *, pixel_size=None, frame_interval=None, length_unit=None, time_unit=None):
    """`tracks` with positions in pixels converted by `pixel_size` (`length_unit` per pixel)
    and times in frames by `frame_interval` (`time_unit` per frame); the declared units become
    `length_unit` and `time_unit`. A pixel or frame unit without its factor is an error that
    names the config key (``data.pixel_size``, ``data.frame_interval``). Calibrated tracks pass
    through unchanged. A file's own calibration (``tracks.calibration``, e.g. a CTC label image
    saved by ImageJ) is used when `pixel_size` is None."""
    from .track_formats import is_frame, is_pixel

    changes = {}
    if is_pixel(tracks.length_unit):
        size, unit = pixel_size, length_unit
        if size is None and tracks.calibration is not None:
            size, unit = tracks.calibration
            if length_unit is not None and unit in LENGTH_UNITS and length_unit in LENGTH_UNITS:
                size, unit = size * LENGTH_UNITS[unit] / LENGTH_UNITS[length_unit], length_unit
        if size is None:
            raise DataError(f"{tracks.source}: the positions are in pixels (an uncalibrated export) and the file "
                            "declares no pixel size; set `data.pixel_size` (length_unit per pixel)")
        if not float(size) > 0:
            raise DataError(f"`data.pixel_size` must be positive, got {size!r}")
        changes.update(x=np.asarray(tracks.x, float) * float(size), y=np.asarray(tracks.y, float) * float(size),
                       length_unit=unit)
    if is_frame(tracks.time_unit):
        if frame_interval is None:
            raise DataError(f"{tracks.source}: the times are frame numbers; set `data.frame_interval` (time_unit "
                            "per frame)")
        if not float(frame_interval) > 0:
            raise DataError(f"`data.frame_interval` must be positive, got {frame_interval!r}")
        changes.update(t=np.asarray(tracks.t, float) * float(frame_interval), time_unit=time_unit)
    return dataclasses.replace(tracks, **changes) if changes else tracks
