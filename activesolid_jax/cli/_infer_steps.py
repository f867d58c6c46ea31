"""``activesolid infer``: the command line's inference, in steps (the edge of the package;
physics never imports it).

1. :func:`load_data`: read the tracks or the PIV field and the outline, check the file's
   units against the config, screen every observation (``_inference.screening``), and convert into
   simulation units. Nothing is written before this step has passed.
2. :func:`fit`: build the inference, fit it under a :class:`Supervisor` (progress lines,
   Ctrl-C, the watchdog), with a checkpoint in the output folder (``--resume``).
3. :func:`write_results`: ``inference.nc`` (coordinates on every dimension),
   ``summary.json``, ``config.json``, ``provenance.json`` and ``inference.png``; with
   ``fit.holdout`` the predictive check on the held-out tracks.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import sys
import threading
import time

import numpy as np

from .._errors import CommandError  # noqa: F401  (re-exported: the commands raise it from here)


@dataclasses.dataclass
class Prepared:
    """What :func:`load_data` returns (data units and simulation units)."""

    piv: bool
    path: str
    units: object
    origin: complex
    shape: object  # the Riemann map onto the first outline, or None
    outline: object
    tracks: object = None  # Tracks (after screening) or None
    piv_field: object = None
    data: object = None  # ObservedTracks / ObservedVelocities of the fit
    held_rows: np.ndarray | None = None  # which tracks are held out of the fit (None: no holdout)
    screening: dict = dataclasses.field(default_factory=dict)
    notes: list = dataclasses.field(default_factory=list)


def _file_units(cfg, tracks, path):
    """The tracks in the config's units: positions in pixels and times in frames converted by
    ``data.pixel_size`` and ``data.frame_interval`` (or the file's own calibration), declared
    units checked against the config (TrackMate's units row, XML, CTC); returns ``(tracks,
    notes)``, a note when the file declares no units and the config's are assumed."""
    from activesolid_jax._inference.observations import LENGTH_UNITS, TIME_UNITS
    from activesolid_jax._inference.observations import calibrate
    from activesolid_jax._inference.track_formats import is_frame, is_pixel

    d, notes = cfg["data"], []
    was_pixel, was_frame = is_pixel(tracks.length_unit), is_frame(tracks.time_unit)
    tracks = calibrate(tracks, pixel_size=d["pixel_size"], frame_interval=d["frame_interval"],
                       length_unit=d["length_unit"], time_unit=d["time_unit"])
    if was_pixel:
        src = (f"`data.pixel_size` = {d['pixel_size']:g}" if d["pixel_size"] is not None else
               f"the file's calibration, {tracks.calibration[0]:g} {tracks.calibration[1]} per pixel")
        notes.append(f"positions in pixels, converted by {src}")
    if was_frame:
        notes.append(f"times in frames, converted by `data.frame_interval` = {d['frame_interval']:g} {d['time_unit']}")
    missing = [k for k, v in (("length", tracks.length_unit), ("time", tracks.time_unit)) if v is None]
    if missing:
        notes.append("warning: the file declares no " + " and no ".join(f"{k} unit" for k in missing)
                     + "; read as " + ", ".join(f"`data.{k}_unit` = {d[f'{k}_unit']!r}" for k in missing)
                     + " (the config's)")
    for kind, declared, given, table, scale in (("length", tracks.length_unit, d["length_unit"], LENGTH_UNITS,
                                                 "length_scale"),
                                                ("time", tracks.time_unit, d["time_unit"], TIME_UNITS, "time_scale")):
        if declared is None:
            continue
        key = declared if declared in table else declared.lower()
        if key not in table:
            raise CommandError(f"{path}: the file declares the {kind} unit {declared!r}, which is not known "
                               f"(known: {', '.join(sorted(table))})")
        if table[key] != table[given]:
            factor = table[given] / table[key]
            raise CommandError(f"{path}: the file's {kind}s are in {declared!r} but `data.{kind}_unit` = {given!r}; "
                               f"set `data.{kind}_unit` = {declared!r} and `data.{scale}` = "
                               f"{d[scale] * factor:g} (the same {d[scale]:g} {given})")
    return tracks, notes


def load_data(cfg, config_path, grid, *, drop_outliers: bool = False) -> Prepared:
    """Step 1 (module docs). Raises :class:`CommandError` with a one-line message."""
    import activesolid_jax as asj

    d = cfg["data"]
    piv_mode = d["piv"] is not None
    base = os.path.dirname(os.path.abspath(config_path))
    name = d["piv"] if piv_mode else d["tracks"]
    path = name if os.path.isabs(name) else os.path.join(base, name)
    try:
        units = asj.Units(d["length_unit"], d["time_unit"], d["length_scale"], d["time_scale"])
        shape, outline, verts, origin = _outline(d, base, grid, units)
        prep = Prepared(piv_mode, path, units, origin, shape, outline)
        if piv_mode:
            return _load_piv(prep, d, grid, verts)
        return _load_tracks(prep, cfg, grid, verts, drop_outliers)
    except asj.DataError as err:
        raise CommandError(str(err)) from None
    except RuntimeError as err:  # the Riemann map did not converge or is not resolved
        raise CommandError(str(err)) from None


def _outline(d, base, grid, units):
    """``(shape, outline, its vertices, origin)`` of the data's tissue outline (all None but
    the configured origin when there is none): the Riemann map of the first outline, and the
    positions' origin moved to its centre."""
    import activesolid_jax as asj

    origin = complex(d["origin_x"], d["origin_y"])
    if d["outline"] is None:
        return None, None, None, origin
    opath = d["outline"] if os.path.isabs(d["outline"]) else os.path.join(base, d["outline"])
    outline = asj.read_outline(opath)
    verts = np.asarray(outline.vertices[0], complex)
    try:
        shape = asj.riemann_map(grid, (verts - origin) / units.length_scale, n_modes=d["outline_modes"])
    except asj.DataError as err:
        raise asj.DataError(f"{opath}: {err}") from None
    return shape, outline, verts, origin + shape.centre * units.length_scale  # about the outline's centre


def _load_piv(prep, d, grid, verts) -> Prepared:
    """The PIV field of `prep`, at least two frames, screened to the modelled window."""
    import activesolid_jax as asj

    path, units, origin = prep.path, prep.units, prep.origin
    piv = asj.read_piv(path, frame_interval=d["frame_interval"])
    if np.size(piv.t) < 2:
        raise CommandError(f"{path}: a single PIV frame (t = {float(np.ravel(piv.t)[0]):g}); the fit needs at "
                           "least two frames (the drive is integrated between them): give the whole movie")
    data = asj.ObservedVelocities.from_piv(piv, units, origin=origin)
    data, n_out, where = _screen_piv_window(data, grid, prep.shape, verts, units, origin, d)
    prep.screening = {"piv_vectors": int(np.asarray(piv.mask).sum()), "outside_window": n_out}
    if n_out:
        prep.notes.append(f"screening: {n_out} of {prep.screening['piv_vectors']} valid PIV vectors lie "
                          f"outside {where} and were dropped")
    prep.piv_field, prep.data = piv, data
    return prep


def _load_tracks(prep, cfg, grid, verts, drop_outliers) -> Prepared:
    """The tracks of `prep`, in the configured units, screened, with the held-out tracks of
    the predictive check (``fit.holdout``)."""
    import activesolid_jax as asj

    d = cfg["data"]
    tracks = asj.read_tracks(prep.path, columns=d["columns"])
    tracks, notes = _file_units(cfg, tracks, prep.path)
    prep.notes += notes
    if tracks.split:
        prep.notes.append(f"{tracks.split} branched track(s) (divisions or merges) were cut into unbranched "
                          "segments, each fitted as a track of its own")
    if tracks.skipped:
        prep.notes.append(f"{tracks.skipped} spots that belong to no track (or to a one-spot segment of a "
                          "branched track) were skipped")
    prep.tracks = tracks = _screened(prep, d, tracks, grid, verts, drop_outliers)
    full = asj.ObservedTracks.from_tracks(tracks, prep.units, origin=prep.origin)
    h = cfg["fit"]["holdout"]
    if h > 0:
        n = full.positions.shape[0]
        rng = np.random.default_rng(cfg["fit"]["seed"])
        n_hold = max(1, int(round(h * n)))
        held = np.zeros(n, bool)
        held[rng.choice(n, n_hold, replace=False)] = True
        prep.held_rows = held
        # every track is in the data (labels and predictions), the held-out ones with no weight
        prep.data = asj.ObservedTracks.from_arrays(np.asarray(full.times), np.asarray(full.positions),
                                                   np.asarray(full.mask), fitted=~held)
    else:
        prep.data = full
    return prep


def _screened(prep, d, tracks, grid, verts, drop_outliers):
    """`tracks` after the screening (speeds, jumps, the outline): refused with the report, or
    with `drop_outliers` the offending observations dropped and counted in ``prep.screening``."""
    from activesolid_jax._core.domain import domain_of
    from activesolid_jax._inference.screening import screen_tracks

    # the domain's view for the screening (a tube's pull-back unwrapped around); the fit
    # takes the positions as they are
    wrapped = tracks
    tracks = domain_of(grid).tracks_for_screening(tracks, grid, d)
    max_speed = d["max_speed"] if d["max_speed"] is not None else d["length_scale"] / d["time_scale"]
    margin = d["outline_margin"] * d["length_scale"]
    centre = radius = None
    if grid.n_rims == 1:  # observations must lie inside the tissue's outline
        centre, radius = complex(d["origin_x"], d["origin_y"]), d["length_scale"]
        if prep.shape is not None:
            centre = prep.origin
            radius = float(np.max(np.abs(verts - prep.origin)))
    report = screen_tracks(tracks, max_speed=max_speed, length_unit=d["length_unit"], time_unit=d["time_unit"],
                           outline=prep.outline, disk=None if centre is None else (centre, radius), margin=margin,
                           max_jump=d["max_jump"])
    prep.screening = {"checked": report.checked, "refused" if not drop_outliers else "dropped":
                      len(report.offences), f"max_speed_{d['length_unit']}_per_{d['time_unit']}": max_speed,
                      f"max_jump_{d['length_unit']}": report.max_jump,
                      f"outline_margin_{d['length_unit']}": margin, "spots_without_track": int(tracks.skipped),
                      "branched_tracks_split": int(tracks.split)}
    if report.ok:
        return wrapped
    if not drop_outliers:
        raise CommandError(report.message() + "; refused (fix the tracks, raise `data.max_speed`, or pass "
                           "--drop-outliers)")
    prep.notes.append(f"dropped {len(report.offences)} observations that failed screening "
                      f"({report.message(at_most=2)})")
    prep.screening["dropped_rows"] = [o.where for o in report.offences]
    n_before = np.unique(tracks.track_id).size
    keep = report.keep(report.checked)
    tracks, wrapped = tracks.subset(keep), wrapped.subset(keep)
    prep.screening["tracks_dropped"] = int(n_before - np.unique(tracks.track_id).size)
    return wrapped


def _screen_piv_window(data, grid, shape, verts, units, origin, d):
    """Drop (and count) the valid PIV vectors outside the modelled window: on a closed domain
    (the torus) the periodic cell, the square of side ``grid.length`` from the origin, at every
    frame; on a domain with a rim (the disk), the tissue at the start (the first outline, or
    the disk of radius ``data.length_scale``), at every frame: the Eulerian points a fit can
    place from its starting point.
    Returns ``(data, n_dropped, description)``."""
    import activesolid_jax as asj
    from activesolid_jax._inference.outlines import points_in_polygon

    pts, mask = np.asarray(data.points), np.asarray(data.mask).copy()
    if grid.n_rims == 0:
        L = float(grid.length)
        tol = 1e-9 * L
        inside = (pts.real >= -tol) & (pts.real <= L + tol) & (pts.imag >= -tol) & (pts.imag <= L + tol)
        where = (f"the observation window (the square of side 2π `data.length_scale` = "
                 f"{L * d['length_scale']:g} {d['length_unit']} from the origin)")
        out = mask & ~inside[None, :]
    else:
        if shape is not None:
            inside = points_in_polygon(pts * units.length_scale + origin, verts)
            where = "the tissue's first outline"
        else:
            inside = grid.contains(pts)
            where = (f"the tissue at the start (the disk of radius `data.length_scale` = "
                     f"{d['length_scale']:g} {d['length_unit']} around the origin)")
        out = mask & ~inside[None, :]
    n_out = int(out.sum())
    if not n_out:
        return data, 0, where
    mask &= ~out
    if not mask.any():
        raise asj.DataError(f"every valid PIV vector lies outside {where}: check `data.origin_x`, `data.origin_y` "
                            "and `data.length_scale`")
    data = asj.ObservedVelocities.from_arrays(np.asarray(data.times), pts, np.asarray(data.velocities), mask)
    return data, n_out, where


class Supervisor:
    """Progress, Ctrl-C and the watchdog of a long command.

    - :meth:`beat` records progress (a stage name and a line to print); a line ``... still
      working (N s): <stage>`` follows every `heartbeat` seconds without one (a long
      compilation is not silent); the watchdog thread
      ends the process with a clear error naming the stage when no beat came for `watchdog`
      seconds (0: off), after `on_stall` had a chance to write what it can.
    - Ctrl-C: the interpreter's C-level SIGINT handler runs in whichever thread the kernel
      picks (often one of XLA's, during a long compile or compiled call) and writes the signal
      number to a wakeup pipe (:func:`signal.set_wakeup_fd`), which a helper thread watches, so
      the interrupt is seen at once even while the main thread is inside compiled code. The
      main thread gets its KeyboardInterrupt as soon as it runs Python again. If it has not
      acknowledged (:meth:`acknowledge`) within `grace` seconds (a cold compile can take a
      minute), `on_stall` writes what it can and the process exits with 130. A second Ctrl-C
      exits at once.
    """

    def __init__(self, watchdog: float, on_stall, grace: float = 4.0, heartbeat: float = 10.0):
        self.watchdog, self.on_stall, self.grace = float(watchdog), on_stall, float(grace)
        self.heartbeat = float(heartbeat)
        self.stage, self.last = "starting", time.monotonic()
        self._said = self.last
        self.interrupted = threading.Event()
        self.acknowledged = threading.Event()
        self.done = threading.Event()
        self._threads = []

    def __enter__(self):
        self._wakeup = None
        if threading.current_thread() is threading.main_thread():
            try:
                r, w = os.pipe()
                os.set_blocking(r, False)
                os.set_blocking(w, False)
                old_fd = signal.set_wakeup_fd(w, warn_on_full_buffer=False)
                self._old_handler = signal.signal(signal.SIGINT, signal.default_int_handler)
                self._wakeup = (r, w, old_fd)
                t = threading.Thread(target=self._sigint, args=(r,), daemon=True)
                t.start()
                self._threads.append(t)
            except (AttributeError, ValueError, OSError):  # pragma: no cover - not POSIX
                pass
        if self.watchdog > 0 or self.heartbeat > 0:
            t = threading.Thread(target=self._watch, daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def __exit__(self, *exc):
        self.done.set()
        if self._wakeup is not None:  # give the caller back its wakeup fd and handler
            r, w, old_fd = self._wakeup
            signal.set_wakeup_fd(old_fd)
            signal.signal(signal.SIGINT, self._old_handler)
            os.close(w)  # the reader sees end-of-file (or `done`) and closes `r`
        return False

    def beat(self, stage: str, line: str | None = None) -> None:
        self.stage, self.last = stage, time.monotonic()
        self._said = self.last
        if line:
            print(line, file=sys.stderr, flush=True)

    def acknowledge(self) -> None:
        self.acknowledged.set()

    def _sigint(self, r):
        import select

        try:
            while not self.done.is_set():
                ready, _, _ = select.select([r], [], [], 0.5)
                if not ready:
                    continue
                try:
                    data = os.read(r, 64)
                except BlockingIOError:
                    continue
                if not data:  # the write end closed: the command is over
                    return
                if self.done.is_set() or signal.SIGINT not in data:
                    continue
                if self.interrupted.is_set():  # a second Ctrl-C: stop now
                    os._exit(130)
                self.interrupted.set()
                print(f"\ninterrupted ({self.stage}): stopping ...", file=sys.stderr, flush=True)
                threading.Thread(target=self._grace_period, daemon=True).start()
        except OSError:  # pragma: no cover - the pipe went away under us
            return
        finally:
            try:
                os.close(r)
            except OSError:  # pragma: no cover
                pass

    def _grace_period(self):
        if not self.acknowledged.wait(self.grace) and not self.done.is_set():
            self._give_up(130, f"interrupted while {self.stage}")

    def _watch(self):
        """The watchdog, and a heartbeat line every `heartbeat` seconds without progress (a
        long compilation says it is still going)."""
        tick = min(1.0, self.heartbeat / 4) if self.heartbeat > 0 else 1.0
        while not self.done.wait(tick):
            if self.interrupted.is_set():
                continue
            now = time.monotonic()
            idle = now - self.last
            if self.heartbeat > 0 and now - self._said >= self.heartbeat:
                self._said = now
                print(f"  ... still working ({idle:.0f} s): {self.stage}", file=sys.stderr, flush=True)
            if self.watchdog > 0 and idle > self.watchdog:
                self._give_up(3, f"no progress for {idle:.0f} s while {self.stage} (the watchdog, "
                                 f"`fit.watchdog` = {self.watchdog:g} s): stopped")

    def _give_up(self, code, message):
        try:
            written = self.on_stall(message) if self.on_stall is not None else None
        except Exception as err:  # pragma: no cover - best effort
            written = f"(could not write the partial result: {err})"
        print(f"error: {message}{'; ' + written if written else ''}", file=sys.stderr, flush=True)
        os._exit(code)


def write_partial_from_checkpoint(out, checkpoint, message, extra=None, dataset=None):
    """What a stalled or interrupted run leaves when the main thread cannot write: the
    coefficients of the checkpoint in ``summary.json`` and ``inference.nc``, both with
    ``partial: true``. `dataset(flat)` builds the netCDF dataset of the coefficients (with
    ``m`` on the grid where it can be evaluated); without it, or when it fails, the file holds
    the coefficients alone."""
    from activesolid_jax._results.atomic import atomic_path
    from activesolid_jax._inference.lsq import LMState

    summary = {"partial": True, "reason": message, **(extra or {})}
    wrote = ["summary.json"]
    if os.path.exists(checkpoint):
        state, stage = LMState.load(checkpoint)
        summary.update({"coefficients_flat": state.params.tolist(), "iterations": state.iteration,
                        "stage": int(stage.get("stage", 0)) + 1, "resume": "rerun with --resume"})
        try:
            import xarray as xr

            ds = None
            if dataset is not None:
                try:
                    ds = dataset(np.asarray(state.params, float))
                except Exception:  # noqa: BLE001 - best effort: the coefficients alone below
                    ds = None
            if ds is None:
                ds = xr.Dataset({"coefficients_flat": (("coefficient",), np.asarray(state.params, float))})
            ds.attrs.update({"partial": 1, "reason": message, "iterations": int(state.iteration)})
            with atomic_path(os.path.join(out, "inference.nc"), ".nc") as tmp:
                ds.to_netcdf(tmp)
            wrote.append("inference.nc")
        except Exception as err:  # noqa: BLE001 - the summary is still written
            summary["inference_nc_error"] = str(err)
    with atomic_path(os.path.join(out, "summary.json"), ".json") as tmp, open(tmp, "w") as f:
        json.dump(summary, f, indent=2)
    return (f"wrote {', '.join(wrote)} (partial: true)"
            f"{'; resume with --resume' if os.path.exists(checkpoint) else ''}")
