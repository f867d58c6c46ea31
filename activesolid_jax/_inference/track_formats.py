"""Track exports as other software writes them: branched tracks split into segments, the
CellProfiler ``TrackObjects`` table, a column mapping for any other CSV, the calibration of
label images, and the conversion of pixels and frames into physical units.

Plain NumPy, like ``_observations``; every error is a :class:`DataError` that names the file
and, where it applies, the row, the column or the config key to set.

**Branched tracks.** A division (one spot linked to two in a later frame) or a merge makes a
track hold two spots at one time, which the fit cannot use (one label per track). Such a track
is cut into *segments*, each an unbranched chain of spots:

- with the links of the file (TrackMate XML's edges, CellProfiler's parent columns), a link
  ``s → t`` continues a segment exactly when ``s`` has one child and ``t`` one parent;
- without links (a TrackMate spot table), the spots are linked frame to frame by nearest
  position, one to one, while the track's count of spots stays the same; where it changes (a
  division or a merge) every segment ends and new ones begin.

The first segment keeps the track's id; the others take new ids above the file's largest.
Segments of a single spot are dropped and counted with the skipped spots.
"""

from __future__ import annotations

import re

import numpy as np

from .._errors import DataError

#: units a file may declare for uncalibrated positions and times
PIXEL_UNITS = ("pixel", "pixels", "px", "pix")
FRAME_UNITS = ("frame", "frames")


def is_pixel(unit) -> bool:
    return unit is not None and unit.strip().lower() in PIXEL_UNITS


def is_frame(unit) -> bool:
    return unit is not None and unit.strip().lower() in FRAME_UNITS


def _components(n, links):
    """Union-find: a component index (0..k-1, in order of the smallest member) per node."""
    parent = np.arange(n)

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for a, b in links:
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    roots = np.array([find(i) for i in range(n)], int)
    _, comp = np.unique(roots, return_inverse=True)
    return comp


def segments_from_links(tid, t, links):
    """Segment index per spot (module docs): `links` ``(k, 2)`` index pairs ``(source,
    target)`` into the spots (either order in time); a link continues a segment when its
    earlier spot has one child and its later spot one parent."""
    tid, t = np.asarray(tid), np.asarray(t, float)
    links = np.asarray(links, int).reshape(-1, 2)
    if links.size:
        swap = t[links[:, 0]] > t[links[:, 1]]
        links = np.where(swap[:, None], links[:, ::-1], links)
        links = links[t[links[:, 0]] < t[links[:, 1]]]  # a link within one frame is not a step in time
    n = tid.size
    out_deg = np.bincount(links[:, 0], minlength=n) if links.size else np.zeros(n, int)
    in_deg = np.bincount(links[:, 1], minlength=n) if links.size else np.zeros(n, int)
    keep = [(a, b) for a, b in links if out_deg[a] == 1 and in_deg[b] == 1 and tid[a] == tid[b]]
    return _components(n, keep)


def segments_by_proximity(tid, t, pos):
    """Segment index per spot without links (module docs): nearest-position matching frame to
    frame while a track's count of spots stays the same."""
    tid, t, pos = np.asarray(tid), np.asarray(t, float), np.asarray(pos, complex)
    links = []
    for track in np.unique(tid):
        idx = np.flatnonzero(tid == track)
        times = np.unique(t[idx])
        prev = None
        for tk in times:
            cur = idx[t[idx] == tk]
            if prev is not None and prev.size == cur.size:
                d = np.abs(pos[prev][:, None] - pos[cur][None, :])
                used_p, used_c = set(), set()
                for flat in np.argsort(d, axis=None):  # greedy one-to-one by distance
                    i, j = np.unravel_index(flat, d.shape)
                    if i not in used_p and j not in used_c:
                        used_p.add(i)
                        used_c.add(j)
                        links.append((prev[i], cur[j]))
            prev = cur
    return _components(tid.size, links)


def split_branches(source, tid, t, x, y, rows, links=None):
    """Cut the branched tracks into segments (module docs).

    Returns ``(tid, t, x, y, rows, n_split, n_dropped)``: the observations with new track ids
    (single-spot segments dropped), how many tracks were split, and how many spots were
    dropped. Tracks without two spots at one time are left as they are (with links, a
    track whose links say it branched is split too). Without links, exactly repeated rows (same
    track, time and position) are an error, not a branch."""
    tid, t = np.asarray(tid).astype(np.int64), np.asarray(t, float)
    x, y = np.asarray(x, float), np.asarray(y, float)
    rows = np.arange(tid.size) if rows is None else np.asarray(rows)
    order = np.lexsort((y, x, t, tid))
    same = (np.diff(tid[order]) == 0) & (np.diff(t[order]) == 0)
    exact = same & (np.diff(x[order]) == 0) & (np.diff(y[order]) == 0)
    if links is None and exact.any():
        i = order[np.flatnonzero(exact)[0] + 1]
        raise DataError(f"{source}: row {int(rows[i])}: a repeated row (track {int(tid[i])}, time {t[i]:g}, the "
                        "same position): each track has one position per time")
    branched = np.unique(tid[order][1:][same])
    if links is not None:
        seg = segments_from_links(tid, t, links)
    else:
        if not branched.size:
            return tid, t, x, y, rows, 0, 0
        seg = segments_by_proximity(tid, t, x + 1j * y)
    # a track is split when its spots fall in more than one segment
    n_seg_of = {}
    for track, s in zip(tid, seg):
        n_seg_of.setdefault(int(track), set()).add(int(s))
    split = {k for k, v in n_seg_of.items() if len(v) > 1}
    if links is not None:
        split |= {int(b) for b in branched}
    new = tid.copy()
    next_id = int(tid.max()) + 1 if tid.size else 0
    for track in sorted(split):
        idx = np.flatnonzero(tid == track)
        segs = seg[idx]
        # the segment of the earliest spot keeps the id; the others in order of their first time
        first_t = {int(s): t[idx][segs == s].min() for s in np.unique(segs)}
        ordered = sorted(first_t, key=lambda s: (first_t[s], s))
        for k, s in enumerate(ordered):
            if k:
                new[idx[segs == s]] = next_id
                next_id += 1
    ids, counts = np.unique(new, return_counts=True)
    keep = np.isin(new, ids[counts >= 2])
    if not keep.any():
        raise DataError(f"{source}: no track (or unbranched segment of one) has two or more observations")
    return new[keep], t[keep], x[keep], y[keep], rows[keep], len(split), int((~keep).sum())


# --- CellProfiler -----------------------------------------------------------------------------

_CP_X = ("Location_Center_X", "AreaShape_Center_X")
_CP_Y = ("Location_Center_Y", "AreaShape_Center_Y")


def cellprofiler_columns(header):
    """The columns of a CellProfiler per-object table with ``TrackObjects`` measurements, or
    None when `header` is not one: ``(image, object, x, y, label, parent_image,
    parent_object)`` indices (the parents may be None)."""
    names = [h.strip() for h in header]
    if "ImageNumber" not in names or "ObjectNumber" not in names:
        return None
    label = [i for i, h in enumerate(names) if re.fullmatch(r"TrackObjects_Label(_\d+)?", h)]
    xs = [names.index(c) for c in _CP_X if c in names]
    ys = [names.index(c) for c in _CP_Y if c in names]
    if not (label and xs and ys):
        return None
    suffix = names[label[0]][len("TrackObjects_Label"):]
    pi = f"TrackObjects_ParentImageNumber{suffix}"
    po = f"TrackObjects_ParentObjectNumber{suffix}"
    return (names.index("ImageNumber"), names.index("ObjectNumber"), xs[0], ys[0], label[0],
            names.index(pi) if pi in names else None, names.index(po) if po in names else None)


def read_cellprofiler(path, rows, header, cols):
    """A CellProfiler ``TrackObjects`` table (per-object CSV, one row per object and image):
    the track is ``TrackObjects_Label_N``, the time ``ImageNumber`` (frames), the position the
    object's centre (pixels); the parent columns link daughters to mothers (branches are
    split, module docs). Objects without a label (untracked) are skipped and counted.
    Returns the columns ``(tid, t, x, y, rows, links, skipped)``."""
    i_img, i_obj, i_x, i_y, i_lab, i_pimg, i_pobj = cols
    recs, skipped = [], 0
    for r, row in enumerate(rows[1:], start=2):
        if not any(c.strip() for c in row):
            continue
        cell = row[i_lab].strip() if i_lab < len(row) else ""
        if cell in ("", "nan", "NaN", "None"):
            skipped += 1
            continue
        vals = []
        for i in (i_lab, i_img, i_obj, i_x, i_y, i_pimg, i_pobj):
            if i is None:
                vals.append(0.0)
                continue
            c = row[i].strip() if i < len(row) else ""
            try:
                vals.append(float(c) if c not in ("", "nan", "NaN") else 0.0)
            except ValueError:
                raise DataError(f"{path}: row {r}, column `{header[i]}`: not a number ({c!r})") from None
        recs.append((r, *vals))
    if not recs:
        raise DataError(f"{path}: no tracked object (every TrackObjects_Label is empty)")
    a = np.asarray(recs, float)
    rows_, lab, img, obj, x, y, pimg, pobj = (a[:, k] for k in range(8))
    bad = np.flatnonzero(lab != np.round(lab))
    if bad.size:
        raise DataError(f"{path}: row {int(rows_[bad[0]])}, column `{header[i_lab]}`: a track label must be an "
                        f"integer, got {lab[bad[0]]:g}")
    key = {(int(i), int(o)): k for k, (i, o) in enumerate(zip(img, obj))}
    links = [(key[(int(pi), int(po))], k) for k, (pi, po) in enumerate(zip(pimg, pobj))
             if pi > 0 and (int(pi), int(po)) in key]
    return lab.astype(np.int64), img, x, y, rows_.astype(int), (links if i_pimg is not None else None), skipped


def map_columns(path, header, columns):
    """The column index of each of ``track_id, t, x, y`` under a user mapping `columns`
    (``{"track_id": "TID", "t": "Frame", ...}``, names case-insensitive; the config's
    ``data.columns``)."""
    if not isinstance(columns, dict):
        raise DataError(f"`columns` must map track_id, t, x, y to column names, got {columns!r}")
    unknown = sorted(set(columns) - {"track_id", "t", "x", "y"})
    if unknown:
        raise DataError(f"`data.columns`: unknown key(s) {', '.join(map(repr, unknown))} (allowed: track_id, t, x, y)")
    lower = [h.strip().lower() for h in header]
    col = {}
    for k in ("track_id", "t", "x", "y"):
        name = columns.get(k, k)
        if not isinstance(name, str) or name.strip().lower() not in lower:
            raise DataError(f"{path}: row 1 (header): no column {name!r} for `data.columns.{k}` (has: "
                            f"{', '.join(h.strip() for h in header)})")
        col[k] = lower.index(name.strip().lower())
    return col


# --- calibration ------------------------------------------------------------------------------


def tiff_calibration(path):
    """``(pixel_size, unit)`` that a label image declares (ImageJ's ``unit=`` in the image
    description with the X resolution in pixels per unit; or the TIFF resolution unit inch/cm),
    or None."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            tags = getattr(im, "tag_v2", {}) or {}
            desc = tags.get(270, "")
            xres = tags.get(282)
            res_unit = tags.get(296)
    except OSError:
        return None
    try:
        xres = float(xres) if xres is not None else None
    except (TypeError, ValueError, ZeroDivisionError):
        xres = None
    if not xres or not np.isfinite(xres) or xres <= 0:
        return None
    if isinstance(desc, bytes):
        desc = desc.decode("latin-1", "replace")
    m = re.search(r"^unit=(.+)$", str(desc), flags=re.MULTILINE)
    if m:
        unit = m.group(1).strip().replace("\\u00B5", "µ")
        unit = {"micron": "um", "microns": "um"}.get(unit.lower(), unit)
        return (1.0 / xres, unit) if unit.lower() not in PIXEL_UNITS + ("",) else None
    if res_unit == 3:  # centimetre
        return 1e4 / xres, "um"
    return None


__all__ = ["FRAME_UNITS", "PIXEL_UNITS", "is_frame", "is_pixel", "split_branches"]
