"""Observed data as the fits read them: tracks (positions per frame with a mask) and velocity
fields (PIV on a fixed window), in the model's units.
"""

from __future__ import annotations


import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Complex, Float, Int

from .observations import DataError, Tracks, Units
from .piv import PIVField


class ObservedTracks(eqx.Module):
    """Tracks in simulation units on a common set of frames.

    **Fields:** `times` (n_frames,) increasing, ``times[0]`` the start of the run;
    `positions` (n_tracks, n_frames) complex; `mask` (n_tracks, n_frames) True where
    observed; `first` (n_tracks,) the index of each track's first observation.
    """

    times: Float[Array, " n_frames"]
    positions: Complex[Array, "n_tracks n_frames"]
    mask: Bool[Array, "n_tracks n_frames"]
    first: Int[Array, " n_tracks"]
    n_obs: int = eqx.field(static=True)
    """Observed positions of the fitted tracks less one per track (the degrees of freedom its
    label takes)."""
    fitted: Bool[Array, " n_tracks"] | None = None
    """Which tracks enter the objective (None: all); the others (held out for a predictive
    check) get their labels and predictions, but no weight."""

    @classmethod
    def from_tracks(cls, tracks: Tracks, units: Units, *, origin: complex = 0j, t0: float | None = None):
        """Convert `tracks` (data units) into simulation units: positions ``(x + i y - origin) /
        length_scale`` and times ``(t - t0) / time_scale`` (`t0` default: the first frame)."""
        _, frames, pos, mask = tracks.as_grid()
        t0 = frames[0] if t0 is None else float(t0)
        times = units.time(frames - t0)
        positions = np.where(mask, units.length(pos.real - np.real(origin)) + 1j * units.length(
            pos.imag - np.imag(origin)), 0.0)
        return cls.from_arrays(times, positions, mask)

    @classmethod
    def from_arrays(cls, times, positions, mask, fitted=None):
        times = np.asarray(times, float)
        positions, mask = np.asarray(positions, complex), np.asarray(mask, bool)
        if times.ndim != 1 or np.any(np.diff(times) <= 0):
            raise DataError("`times` must be a strictly increasing 1-D array")
        if positions.shape != (positions.shape[0], times.size) or mask.shape != positions.shape:
            raise DataError(f"`positions` and `mask` must have shape (n_tracks, {times.size})")
        counts = mask.sum(axis=1)
        if np.any(counts < 2):
            raise DataError(f"track {int(np.argmax(counts < 2))} has fewer than two observations")
        first = np.argmax(mask, axis=1)
        if fitted is None:
            n_obs = int(mask.sum()) - int(mask.shape[0])
        else:
            fitted = np.asarray(fitted, bool)
            if fitted.shape != (mask.shape[0],) or not fitted.any():
                raise DataError(f"`fitted` must be a boolean array of shape ({mask.shape[0]},) with a True entry")
            n_obs = int(mask[fitted].sum()) - int(fitted.sum())
            fitted = jnp.asarray(fitted)
        return cls(jnp.asarray(times), jnp.asarray(np.where(mask, positions, 0.0)), jnp.asarray(mask),
                   jnp.asarray(first), n_obs, fitted)


class ObservedVelocities(eqx.Module):
    """A PIV field in simulation units on its frames (Eulerian: the points are fixed in the
    lab frame, the tissue moves through them).

    **Fields:** `times` (n_frames,) increasing, ``times[0]`` the start of the run; `points`
    (n_points,) complex positions of the vectors; `velocities` (n_frames, n_points) complex
    ``u + i v``; `mask` (n_frames, n_points) True where the vector is valid (masked vectors
    are skipped, not interpolated).
    """

    times: Float[Array, " n_frames"]
    points: Complex[Array, " n_points"]
    velocities: Complex[Array, "n_frames n_points"]
    mask: Bool[Array, "n_frames n_points"]
    n_obs: int = eqx.field(static=True)
    """Valid vectors."""

    @classmethod
    def from_piv(cls, piv: PIVField, units: Units, *, origin: complex = 0j, t0: float | None = None):
        """Convert `piv` (data units) into simulation units: points ``(x + i y - origin) /
        length_scale``, velocities ``(u + i v) time_scale / length_scale``, times ``(t - t0) /
        time_scale`` (`t0` default: the first frame; an earlier `t0` adds an unobserved first
        frame, the start of the run)."""
        t = np.asarray(piv.t, float)
        t0 = t[0] if t0 is None else float(t0)
        if t0 > t[0]:
            raise DataError(f"{piv.source}: `t0` = {t0:g} is after the first PIV frame ({t[0]:g})")
        X, Y = np.meshgrid(np.asarray(piv.x, float) - np.real(origin), np.asarray(piv.y, float) - np.imag(origin))
        points = units.length(X.ravel()) + 1j * units.length(Y.ravel())
        vel = (units.velocity(np.asarray(piv.u, float)) + 1j * units.velocity(np.asarray(piv.v, float)))
        vel = vel.reshape(t.size, -1)
        mask = np.asarray(piv.mask, bool).reshape(t.size, -1)
        times = units.time(t - t0)
        if t0 < t[0]:
            times = np.concatenate([[0.0], times])
            vel = np.concatenate([np.zeros_like(vel[:1]), vel])
            mask = np.concatenate([np.zeros_like(mask[:1]), mask])
        return cls.from_arrays(times, points, vel, mask)

    @classmethod
    def from_arrays(cls, times, points, velocities, mask):
        times = np.asarray(times, float)
        points, vel, mask = np.asarray(points, complex), np.asarray(velocities, complex), np.asarray(mask, bool)
        if times.ndim != 1 or np.any(np.diff(times) <= 0):
            raise DataError("`times` must be a strictly increasing 1-D array")
        if points.ndim != 1 or vel.shape != (times.size, points.size) or mask.shape != vel.shape:
            raise DataError(f"`velocities` and `mask` must have shape (n_frames, n_points) = "
                            f"{(times.size, points.size)}, `points` shape (n_points,)")
        if not np.all(np.isfinite(points)):
            raise DataError("`points` must be finite")
        bad = np.argwhere(mask & ~np.isfinite(vel))
        if bad.size:
            raise DataError(f"`velocities`[{bad[0][0]}, {bad[0][1]}] is NaN or infinite where `mask` is True")
        if not mask.any():
            raise DataError("no valid vector: `mask` is False everywhere")
        return cls(jnp.asarray(times), jnp.asarray(points), jnp.asarray(np.where(mask, vel, 0.0)),
                   jnp.asarray(mask), int(mask.sum()))
