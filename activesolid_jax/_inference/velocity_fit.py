"""The fit to PIV velocity fields (:class:`VelocityInference`): the model's Eulerian velocity at
the observed points against the observed vectors (docs/theory.md §5).
"""

from __future__ import annotations


import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Complex

from .._dynamics.dynamics import map_velocity
from .labels import _invert_map
from .inference import _AbstractInference


class VelocityInference(_AbstractInference):
    """The fit of a drive ``m`` in `basis` to an observed PIV field (Eulerian velocities).

    The model velocity at an observed point ``x`` and frame ``t_k`` is ``∂_t w(ξ, t_k)`` at
    the label with ``w(ξ, t_k) = x`` (Newton on the interpolant, implicit gradient), with
    ``∂_t w`` from :func:`map_velocity`; the weighted residuals ``(v̂ - v)/σ`` have the
    per-frame mean removed (the window's mean motion), and the objective, the fit and the
    covariance are those of the ``inference`` module docs. Arguments as :class:`TrackInference`, with `data`
    an :class:`ObservedVelocities` and `noise` σ the standard deviation of each velocity
    component (simulation units, length/time; None: estimated).
    """

    def _frames_observed(self) -> int:
        return int(np.sum(np.any(np.asarray(self.data.mask), axis=1)))

    def node_velocities(self, params, forward_mode: bool = False):
        """``(w, ∂_t w)`` at the nodes at every frame, each ``(n_frames, *grid.shape)``."""
        model, gs, as_ = self._states(params, forward_mode)
        return jax.vmap(lambda t, g, a: map_velocity(self.grid, model, t, g, a))(self.data.times, gs, as_)

    def predict(self, params, forward_mode: bool = False):
        """``(velocities, labels, ok)`` at the observed points, each ``(n_frames, n_points)``."""
        W, V = self.node_velocities(params, forward_mode)
        pts = self.data.points

        def one(w, v):
            wmap, vmap_ = self.grid.map(w), self.grid.map(v)
            xi, ok = jax.vmap(lambda x: _invert_map(wmap, x, x))(pts)
            return vmap_.interpolate(xi), xi, ok

        return jax.vmap(one)(W, V)

    def raw_residuals(self, params, forward_mode: bool = False) -> Complex[Array, "n_frames n_points"]:
        """``v̂ - v`` at the valid vectors (zero elsewhere), per-frame mean removed."""
        return self._residuals_of(self.predict(params, forward_mode))

    def predict_and_residuals(self, params):
        """``(predicted velocities, labels, raw residuals)`` in one pass."""
        pred, xi, ok = self.predict(params)
        return pred, xi, self._residuals_of((pred, xi, ok))

    def _residuals_of(self, predicted):
        pred, _, ok = predicted
        wts = self.data.mask
        r = jnp.where(wts, pred - self.data.velocities, 0.0)
        n = jnp.maximum(jnp.sum(wts, axis=1, keepdims=True), 1)
        r = jnp.where(wts, r - jnp.sum(r, axis=1, keepdims=True) / n, 0.0)
        return jnp.where(jnp.all(ok | ~wts), r, jnp.nan)
