"""Tracks on a cylindrical pull-back (tissue cartography: ImSAnE, TubULAR): the coordinate
around the tube is an arclength in ``[0, P)``, ``P`` the tissue's physical circumference, so a
cell that crosses the pull-back's seam jumps by ``P``. The tube's maps are periodic strips
(``w(ξ1 + C) = w(ξ1) + P``): a track is continuous on the strip once unwrapped."""

from __future__ import annotations

import numpy as np

from .._inference.observed import ObservedTracks
from .._inference.observations import DataError


def unwrap_around(data: ObservedTracks, circumference) -> ObservedTracks:
    """Unwrap the coordinate around the tube (the real part) of every track of `data`.

    `data` positions are ``s + i y`` (``s`` the arclength around on the pull-back, ``y`` the
    position along the axis), in simulation units (e.g. from ``ObservedTracks.from_tracks``
    with the data's :class:`Units`; µm → simulation lengths). `circumference`: the physical
    circumference ``P`` in the same units, a number or one value per frame (a tube that
    widens or narrows). Each observation is moved by the multiple of ``P`` that brings it
    nearest to the track's previous one (scaled by the change of ``P``); a track whose step
    between two of its observations is more than ``P/3`` after unwrapping is ambiguous and is
    a :class:`DataError` naming it (frames too far apart for its motion)."""
    times = np.asarray(data.times)
    P = np.asarray(circumference, float)
    P = np.full(times.shape, float(P)) if P.ndim == 0 else P
    if P.shape != times.shape:
        raise DataError(f"`circumference` must be a number or one value per frame ({times.size}), got shape "
                        f"{np.shape(circumference)}")
    if not np.all(np.isfinite(P)) or np.any(P <= 0):
        raise DataError("`circumference` must be positive and finite (the tissue's physical circumference)")
    pos = np.array(data.positions)
    mask = np.asarray(data.mask)
    for i in range(pos.shape[0]):
        ks = np.nonzero(mask[i])[0]
        for a, b in zip(ks[:-1], ks[1:]):
            pred = pos[i, a].real * P[b] / P[a]
            n = np.round((pred - pos[i, b].real) / P[b])
            pos[i, b] += n * P[b]
            if abs(pos[i, b].real - pred) > P[b] / 3:
                raise DataError(f"unwrap_around: track {i} moves {abs(pos[i, b].real - pred):.3g} around the tube "
                                f"between frames {a} and {b}, more than a third of the circumference: the unwrap is "
                                "ambiguous")
    fitted = None if data.fitted is None else np.asarray(data.fitted)
    return ObservedTracks.from_arrays(times, pos, mask, fitted)


def unwrap_tracks(tracks, circumference: float):
    """:func:`unwrap_around` for :class:`~activesolid_jax.Tracks` in the data's units (before
    screening, whose jump check would otherwise see a cell crossing the seam jump by the
    circumference): each track's coordinate around, ``x - origin_x``, is moved by the multiple
    of `circumference` (a positive number, the pull-back's width, in the data's length unit)
    that brings each observation nearest to the track's previous one. A step of more than a
    third of the circumference after unwrapping is ambiguous: a :class:`DataError` naming the
    file's row."""
    import dataclasses

    P = float(circumference)
    if not np.isfinite(P) or P <= 0:
        raise DataError(f"`data.circumference` must be a positive number (length_unit), got {circumference!r}")
    tid, t = np.asarray(tracks.track_id), np.asarray(tracks.t, float)
    x = np.asarray(tracks.x, float).copy()
    order = np.lexsort((t, tid))
    for a, b in zip(order[:-1], order[1:]):
        if tid[a] != tid[b]:
            continue
        n = np.round((x[a] - x[b]) / P)
        x[b] += n * P
        if abs(x[b] - x[a]) > P / 3:
            raise DataError(f"{tracks.source}: {tracks.where(b)} (track {tid[b]}): a step of {abs(x[b] - x[a]):.3g} "
                            f"around the tube, more than a third of `data.circumference` = {P:g}: the unwrap across "
                            "the pull-back's seam is ambiguous (frames too far apart for the motion)")
    return dataclasses.replace(tracks, x=x)


def check_between_rims(tracks, grid, d):
    """On a tube, each track seen from the first frame starts between the rims: ``0 ≤ y -
    origin_y ≤ H length_scale`` (dilated by ``data.outline_margin``); a later track may start
    where the tissue has moved to. A one-line error names the file's row."""
    t, y = np.asarray(tracks.t, float), np.asarray(tracks.y, float) - d["origin_y"]
    tid = np.asarray(tracks.track_id)
    order = np.lexsort((t, tid))
    starts = order[np.r_[True, np.diff(tid[order]) != 0]]
    frames = np.unique(t)
    first_dt = frames[1] - frames[0] if frames.size > 1 else 0.0
    starts = starts[t[starts] <= frames[0] + 0.5 * first_dt]
    L, m = grid.length * d["length_scale"], d["outline_margin"] * d["length_scale"]
    bad = starts[(y[starts] < -m) | (y[starts] > L + m)]
    if bad.size:
        i = int(bad[0])
        raise DataError(f"{tracks.source}: {tracks.where(i)} (track {tid[i]}): the track starts at y = "
                        f"{tracks.y[i]:g} {d['length_unit']}, outside the tube between its rims (y from "
                        f"`data.origin_y` = {d['origin_y']:g} to {d['origin_y'] + L:g}, margin {m:g}); "
                        f"{bad.size} track(s) in all")
