"""The fit to cell tracks (:class:`TrackInference`): each track's label by least squares in the
labels' translation gauge, rim-held labels, and the track residuals of the adjoint-
differentiated model (docs/theory.md §5).
"""

from __future__ import annotations


import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Complex

from .labels import _fit_label, _invert_map
from .inference import _AbstractInference


class TrackInference(_AbstractInference):
    """The fit of a drive ``m`` in `basis` to observed tracks (see the module docs of
    ``activesolid_jax._inference.inference``).

    **Arguments:** `grid`; `basis` (a rate basis on `grid`, e.g. :class:`FourierRate`,
    :class:`ZernikeRate`; its ``t_span`` should cover the frames); `data` an
    :class:`ObservedTracks`; `noise` σ, the standard deviation of each coordinate of an
    observed position, in simulation length units (None: estimated from the residuals after
    the fit); `gamma_t1`, `mechanics`, `material`: the model, as :class:`ActiveSolid`
    (`mechanics` None: force balance on exactly when T1s are on, so that the T1s see the
    physical map ``w``); `smoothness`
    and `amplitude`: the regulariser weights λ_s, λ_a (default 0; they weigh against the
    misfit per observation in units of σ², so with `noise` None, σ = 1 simulation length, a
    weight must be scaled by the expected σ²); `rtol`, `atol`: the adaptive
    integration tolerances; `g0`: the initial tension metric (default flat, ``a0 = g0``).
    """

    def _frames_observed(self) -> int:
        return int(np.sum(np.any(np.asarray(self._weights()), axis=0)))

    def labels(self, params, maps=None):
        """Lagrangian labels of the tracks: the least-squares label of each track (``inference`` module docs)."""
        frames = self._frame_maps(self.maps(params) if maps is None else maps)
        return self._labels(frames)

    def _labels(self, frames):
        """Labels under the per-frame translation gauge (``inference`` module docs): a first pass on the
        data as they are; then, with ``b_k`` the mean of ``model - data`` over the fitted
        tracks at frame ``k``, passes on ``x + s_k`` with ``s`` accumulating ``b_k - b_0``
        (``_GAUGE_PASSES``; a fixed point), so that a translation of a frame relative to the
        first (stage drift, the tissue's own motion) moves no label."""
        xi, ok, _ = self._labels_and_held(frames)
        d, wts = self.data, self._weights()
        n = jnp.sum(wts, axis=0)
        ref = jnp.argmax(n > 0)  # the first frame with fitted observations
        shift = jnp.zeros(d.times.shape, xi.dtype)
        for _ in range(_GAUGE_PASSES):
            target = d.positions + shift[None, :]
            pred = jax.vmap(lambda m, x: x + m.fold(m.interpolate(xi) - x))(frames, target.T).T
            b = jnp.sum(jnp.where(wts, pred - target, 0.0), axis=0) / jnp.maximum(n, 1)
            step = jnp.where(n > 0, b - b[ref], 0.0)
            shift = shift + jnp.where(jnp.isfinite(step), step, 0.0)
            xi, ok2, _ = self._labels_and_held(frames, shift)
            ok = ok & ok2
        return xi, ok

    def _labels_and_held(self, frames, shift=None):
        """``(labels, ok, held)``. A label comes from the track's first observation (Newton on
        that frame's map, started at the observed position), refined by least squares over all
        of the track's observations. A label that falls outside the domain (the track's
        positions lie outside the modelled tissue, as at the start of a fit of a tissue that
        extends) is held on the rim (``grid.project_labels``) and counts as placed: its
        residuals stay finite, and the fit moves the tissue out to it. `ok` is False only for
        a label that is not finite or whose least squares failed inside the domain."""
        d = self.data
        project = self.grid.project_labels
        positions = d.positions if shift is None else d.positions + shift[None, :]
        x0 = jnp.take_along_axis(positions, d.first[:, None], axis=1)[:, 0]

        def one(k, x, targets, used):
            guess, ok0 = _invert_map(jax.tree_util.tree_map(lambda leaf: leaf[k], frames), x, x)
            raw0 = jnp.where(ok0 & jnp.isfinite(guess), guess, x)
            start = project(raw0)
            xi, ok = _fit_label(frames, targets, used, start)
            cand = jnp.where(jnp.isfinite(xi), xi, raw0)
            outside_cand, outside_raw = project(cand) != cand, project(raw0) != raw0
            # a refinement that failed inside the domain while the data lie outside it: the guess
            cand = jnp.where(~ok & ~outside_cand & outside_raw, raw0, cand)
            placed = project(cand)
            held = placed != cand
            return placed, jnp.isfinite(placed) & (ok | held), held

        return jax.vmap(one)(d.first, x0, positions, d.mask)

    def unplaced(self, labels, residuals, noise: float, factor: float = 3.0) -> np.ndarray:
        """The tracks (indices) the model cannot place: their labels are held on the rim and
        their RMS residual per coordinate exceeds `factor` × `noise` (`labels` and the raw
        complex `residuals` from :meth:`predict_and_residuals`, or the result's ``predicted``;
        simulation units)."""
        labels, r, mask = np.asarray(labels), np.asarray(residuals), np.asarray(self.data.mask)
        n = np.maximum(mask.sum(axis=1), 1)
        rms = np.sqrt(np.sum(np.where(mask, np.abs(r) ** 2, 0.0), axis=1) / (2 * n))
        return np.flatnonzero(self.grid.on_rim(labels) & (rms > factor * float(noise)))

    def held_at_rim(self, params) -> np.ndarray:
        """Which tracks' labels are held on the rim at `params` (boolean, one per track): their
        observations lie outside the modelled tissue (see :meth:`_labels_and_held`)."""
        return np.asarray(_held_at_rim(self, jnp.asarray(params)))

    def predict(self, params, forward_mode: bool = False):
        """``(positions, labels, ok)``: predicted positions (n_tracks, n_frames) of the tracked
        cells (on a tube, each as the periodic image nearest its observation: the data's
        coordinate around is known modulo the circumference)."""
        frames = self._frame_maps(self.maps(params, forward_mode))
        xi, ok = self._labels(frames)
        pred = jax.vmap(lambda m, x: x + m.fold(m.interpolate(xi) - x))(frames, self.data.positions.T).T
        return pred, xi, ok

    def _weights(self):
        if self.data.fitted is None:
            return self.data.mask
        return self.data.mask & self.data.fitted[:, None]

    def raw_residuals(self, params, forward_mode: bool = False) -> Complex[Array, "n_tracks n_frames"]:
        """``x̂ - x`` at the observations (zero elsewhere), per-frame mean removed."""
        return self._residuals_of(self.predict(params, forward_mode))

    def predict_and_residuals(self, params):
        """``(predicted positions, labels, raw residuals)`` in one pass (see :meth:`predict`)."""
        pred, xi, ok = self.predict(params)
        return pred, xi, self._residuals_of((pred, xi, ok))

    def _residuals_of(self, predicted):
        pred, _, ok = predicted
        wts = self._weights()
        r = jnp.where(wts, pred - self.data.positions, 0.0)
        n = jnp.maximum(jnp.sum(wts, axis=0), 1)
        r = jnp.where(wts, r - jnp.sum(r, axis=0) / n, 0.0)
        return jnp.where(jnp.all(ok), r, jnp.nan)


_GAUGE_PASSES = 3


@eqx.filter_jit
def _held_at_rim(inf, params):
    return inf._labels_and_held(inf._frame_maps(inf.maps(params)))[2]
