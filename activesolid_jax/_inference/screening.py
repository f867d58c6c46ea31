"""Screening of observed tracks before a fit: every observation, not only each track's start.

Tracking software makes a few characteristic mistakes: a spot that jumps to another cell (or
to a far corner of the image) for one frame, a track that strays outside the tissue, a
coordinate that is not a number. One such observation can dominate a least-squares fit, or
make the model non-finite. :func:`screen_tracks` checks, in the data's units:

- **inside**: an observation whose time lies within the span of the outline frames (within
  one data frame) must lie inside the outline nearest in time, dilated by `margin`; without
  outlines, on a domain with a rim, the first observation of each track seen from the first
  frame must lie in the disk of radius ``(1 + margin) radius`` about `centre` (a track that
  starts later may start where the tissue has moved to); every observation must lie within
  ``3 radius`` of the centre (a tissue that grows three-fold is outside the adiabatic
  model's reach in any case);
- **jump**: the step between consecutive observations of a track, ``|Δx|``, must not
  exceed ``max_jump + max_speed Δt``: a speed limit for real motion, plus an allowance for
  the localisation noise of the two positions, which does not shrink with ``Δt`` (default
  `max_jump`: ten times the median step of all tracks). A point that jumps away and back
  offends on both of its steps and is the one reported; an isolated offending step reports
  the one of its two points farther from the track's median position.

Finite values are checked by the readers. The result lists the offending observations by
file, row and track; the command line refuses them (the default) or drops them
(``--drop-outliers``), and records the count.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .observations import Tracks
from .outlines import Outline, points_in_polygon


@dataclasses.dataclass(frozen=True)
class Offence:
    """One observation that failed screening: its `index` in the :class:`Tracks`, `where`
    (``"row R"``), `track`, time `t` and the `reason`."""

    index: int
    where: str
    track: int
    t: float
    reason: str


@dataclasses.dataclass(frozen=True)
class ScreeningReport:
    """What :func:`screen_tracks` found: the `offences`, the number of observations
    `checked`, and the thresholds used (`max_speed`, `max_jump`, `margin`)."""

    source: str
    offences: tuple
    checked: int
    max_speed: float
    margin: float
    max_jump: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.offences

    def keep(self, n: int) -> np.ndarray:
        """Boolean mask of the `n` observations that passed."""
        keep = np.ones(n, bool)
        keep[[o.index for o in self.offences]] = False
        return keep

    def message(self, at_most: int = 5) -> str:
        """One line: the file, how many observations failed, the first few with row and track."""
        n = len(self.offences)
        items = "; ".join(f"{o.where} (track {o.track}, t = {o.t:g}): {o.reason}" for o in self.offences[:at_most])
        more = f"; and {n - at_most} more" if n > at_most else ""
        return f"{self.source}: {n} of {self.checked} observations fail screening: {items}{more}"


def _distance_to_polygon(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    a, b = poly[None, :], np.roll(poly, -1)[None, :]
    p = points[:, None]
    ab = b - a
    s = np.clip(np.real((p - a) * np.conj(ab)) / np.maximum(np.abs(ab) ** 2, 1e-300), 0.0, 1.0)
    return np.min(np.abs(p - (a + s * ab)), axis=1)


def screen_tracks(tracks: Tracks, *, max_speed: float, length_unit: str = "", time_unit: str = "",
                  outline: Outline | None = None, disk: tuple[complex, float] | None = None,
                  margin: float = 0.0, max_jump: float | None = None) -> ScreeningReport:
    """Screen every observation of `tracks` (data units; module docs).

    `max_speed`: the largest allowed speed (length/time); `max_jump`: the allowance for the
    localisation noise of a step (length; None: ten times the median step); `outline`: tissue outlines (data
    units) or None; `disk`: ``(centre, radius)`` of the tissue disk when there is no outline
    (None on a periodic domain: no position test); `margin`: the dilation, a length.
    """
    centre, radius = (None, None) if disk is None else disk
    if not (np.isfinite(max_speed) and max_speed > 0):
        raise ValueError(f"`max_speed` must be a positive number, got {max_speed!r}")
    tid = np.asarray(tracks.track_id)
    t = np.asarray(tracks.t, float)
    z = np.asarray(tracks.x, float) + 1j * np.asarray(tracks.y, float)
    n = t.size
    flagged: dict[int, list] = {}

    def flag(i, reason):
        flagged.setdefault(int(i), []).append(reason)

    lu, tu = f" {length_unit}" if length_unit else "", f" {time_unit}" if time_unit else ""
    obs = (tid, t, z)
    if outline is not None:
        _outside_outline(obs, outline, (margin, lu), flag)
        if centre is None:
            verts = np.concatenate([np.asarray(v, complex) for v in outline.vertices])
            centre = complex(np.mean(verts))
            radius = float(np.max(np.abs(verts - centre)))
    elif centre is not None and radius is not None:
        _outside_disk(obs, (centre, radius), (margin, lu), flag)
    if centre is not None and radius is not None:
        d = np.abs(z - centre)
        for i in np.flatnonzero(d > 3 * radius):
            flag(i, f"{d[i]:.3g}{lu} from the tissue centre (more than 3 tissue radii)")
    max_jump = _jumps(obs, max_jump, max_speed, (lu, tu), flag)
    offences = tuple(Offence(i, tracks.where(i), int(tid[i]), float(t[i]), "; ".join(flagged[i]))
                     for i in sorted(flagged, key=lambda i: (tracks.rows[i] if tracks.rows is not None else i)))
    return ScreeningReport(tracks.source, offences, n, float(max_speed), float(margin), float(max_jump))


def _outside_outline(obs, outline, margin_of, flag):
    """Flag the observations ``(track, t, z)`` outside the nearest-in-time outline by more than
    the margin (`margin_of`: ``(margin, unit label)``)."""
    (_, t, z), (margin, lu) = obs, margin_of
    frames = np.unique(t)
    dt_frame = float(np.min(np.diff(frames))) if frames.size > 1 else 0.0
    ot = np.asarray(outline.t, float)
    within = (t >= ot.min() - dt_frame) & (t <= ot.max() + dt_frame)
    idx = np.flatnonzero(within)
    nearest = np.argmin(np.abs(t[idx, None] - ot[None, :]), axis=1)
    for k in np.unique(nearest):
        sel = idx[nearest == k]
        poly = np.asarray(outline.vertices[k], complex)
        inside = points_in_polygon(z[sel], poly)
        out = sel[~inside]
        if out.size:
            d = _distance_to_polygon(z[out], poly)
            for i, di in zip(out[d > margin], d[d > margin]):
                flag(i, f"{di:.3g}{lu} outside the tissue outline at t = {ot[k]:g} (margin {margin:.3g}{lu})")


def _outside_disk(obs, disk, margin_of, flag):
    """Flag the tracks seen from the first frame that start outside the tissue disk ``(centre,
    radius)`` by more than the margin: one that starts later (entering the field, or found
    late) may start where the tissue has moved to."""
    (tid, t, z), (centre, radius), (margin, lu) = obs, disk, margin_of
    order = np.lexsort((t, tid))
    starts = order[np.r_[True, np.diff(tid[order]) != 0]]
    frames = np.unique(t)
    first_dt = frames[1] - frames[0] if frames.size > 1 else 0.0
    starts = starts[t[starts] <= frames[0] + 0.5 * first_dt]
    d = np.abs(z[starts] - centre)
    for i, di in zip(starts[d > radius + margin], d[d > radius + margin]):
        flag(i, f"the track starts {di:.3g}{lu} from the centre, outside the tissue disk of radius "
                f"{radius:.3g}{lu} (margin {margin:.3g}{lu})")


def _jumps(obs, max_jump, max_speed, labels, flag) -> float:
    """Flag the steps between consecutive observations of a track longer than ``max_jump +
    max_speed dt`` (the point that offends: the one that jumps away and back, else the one
    farther from its track's median); returns `max_jump` (default ten times the median step)."""
    (tid, t, z), (lu, tu) = obs, labels
    order = np.lexsort((t, tid))
    same = np.diff(tid[order]) == 0
    dz, dt = np.abs(np.diff(z[order])), np.diff(t[order])
    if max_jump is None:
        max_jump = 10.0 * float(np.median(dz[same])) if same.any() else 0.0
    bad = same & (dz > max_jump + max_speed * dt)
    for j in np.flatnonzero(bad):
        i0, i1 = int(order[j]), int(order[j + 1])
        both_prev = j > 0 and bad[j - 1] and same[j - 1]
        both_next = j + 1 < bad.size and bad[j + 1] and same[j + 1]
        if both_next:
            i = i1  # a point that jumps away and back: it offends on both of its steps
        elif both_prev:
            continue  # reported with the previous step
        else:
            members = tid == tid[i0]
            med = np.median(z[members].real) + 1j * np.median(z[members].imag)
            i = i1 if abs(z[i1] - med) >= abs(z[i0] - med) else i0
        jump = abs(z[i1] - z[i0])
        flag(i, f"jump of {jump:.3g}{lu} in {t[i1] - t[i0]:.3g}{tu} (more than max_jump + max_speed dt = "
                f"{max_jump:.3g}{lu} + {max_speed:.3g}{lu}/{tu.strip()} x {t[i1] - t[i0]:.3g}{tu})")
    return max_jump
