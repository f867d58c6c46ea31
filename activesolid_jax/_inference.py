"""Inference of the tension dynamics ``m(ξ, t)`` from observed cell tracks and PIV fields.

The forward model is the adiabatic dynamics of :func:`integrate` (paper Sects. "Active
tension dynamics: Quasiconformal flow" and "Topological rearrangement"; docs/theory.md §3.3)
driven by ``m`` in a low-dimensional basis (space × Legendre in time, ``_bases``), with T1s
and force balance optional. The physical map ``w(ξ, t_k)`` at each observed frame is
evaluated at the tracked cells' Lagrangian labels by spectral interpolation
(:meth:`AbstractMap.interpolate`). Each track's label is a nuisance parameter, profiled out:
``ξ_i(c) = argmin_ξ Σ_k |w(ξ, t_k; c) - x_ik|²`` over all of the track's observations, a
two-parameter Gauss–Newton least-squares solve per track (optimistix, vmapped, started from
the inversion ``w(ξ, t_first) = x_first`` by Newton), whose gradient is implicit (one adjoint
solve), not unrolled. Profiling rather than pinning each label to the track's first (noisy)
position keeps the residuals of one track independent, which the covariance below assumes.

**Objective.** With noise level σ (the standard deviation of each coordinate, x and y, of an
observed position; simulation length units) the weighted residuals are
``r_ik = (x̂_ik - x_ik)/σ`` at all observed (track, frame) pairs, with the per-frame mean
residual removed (the observation window's mean motion is a gauge of the data, not a
prediction of the model). The fit minimises

    Φ(c) = ½ Σ |r_ik|² + ½ N_obs (λ_s S(c) + λ_a A(c))

with ``S`` the space-time mean of ``|∇m|²`` and ``A`` that of ``|m|²`` (``basis.smoothness``,
``basis.amplitude``), by L-BFGS through :func:`design`.

**Uncertainty (Laplace / Gauss–Newton).** Near the optimum ``Φ ≈ Φ* + ½ δcᵀ H δc`` with
``H = JᵀJ + ∇²(regulariser)``, ``J = ∂r/∂c`` (forward-mode Jacobian, one JVP of the forward
model per coefficient). The posterior covariance of the coefficients is ``H⁻¹`` (times
``σ̂²/σ²`` when σ is estimated from the residuals), propagated linearly to the standard
deviation of every component of ``m`` on the grid. Because ``J`` is the total derivative
through the profiled labels, ``JᵀJ`` is the Schur complement of the joint (coefficients,
labels) Gauss–Newton Hessian: the covariance is marginal over the labels. It is trustworthy
when the noise is Gaussian and independent between observations, the model is right (same
physics, resolved grid), and ``r`` is close to linear in ``c`` over the posterior width
(small noise; a basis without ``bound``). It under-reports the error when the basis or the
grid cannot represent the true motion (a model error, not noise): compare the estimated noise
(``noise=None``) with the known measurement error to detect it.
"""

from __future__ import annotations

import abc
import dataclasses
import sys

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Bool, Complex, Float, Int

from ._bases import AbstractRateBasis
from ._domain import AbstractGrid, domain_of
from ._dynamics import ActiveSolid, derive_fields, integrate, map_velocity
from ._observations import DataError, PIVField, Tracks, Units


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
    """Observed positions less one per track (the degrees of freedom its label takes)."""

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
    def from_arrays(cls, times, positions, mask):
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
        return cls(jnp.asarray(times), jnp.asarray(np.where(mask, positions, 0.0)), jnp.asarray(mask),
                   jnp.asarray(first), int(mask.sum()) - int(mask.shape[0]))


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


def _invert(grid, values, target, guess):
    """The label ξ with ``map(values)(ξ) = target``: Newton on the spectral interpolant."""
    return _invert_map(grid.map(values), target, guess)


def _invert_map(wmap, target, guess):
    """The label ξ with ``wmap(ξ) = target`` (2×2 Newton, implicit gradient), and its status."""

    def fn(y, args):
        xi = y[0] + 1j * y[1]
        r = wmap.interpolate(xi) - target
        return jnp.stack([jnp.real(r), jnp.imag(r)])

    y0 = jnp.stack([jnp.real(guess), jnp.imag(guess)])
    dtype = y0.dtype
    tol = 1e-12 if dtype == jnp.float64 else 1e-5
    sol = optx.root_find(fn, optx.Newton(rtol=tol, atol=tol), y0, max_steps=50, throw=False)
    return sol.value[0] + 1j * sol.value[1], sol.result == optx.RESULTS.successful


def _fit_label(frames, targets, used, guess):
    """The label ξ minimising ``Σ_k |frames_k(ξ) - targets_k|²`` over the `used` frames
    (Gauss–Newton least squares, implicit gradient), and its status."""

    def fn(y, args):
        xi = y[0] + 1j * y[1]
        r = jnp.where(used, jax.vmap(lambda m: m.interpolate(xi))(frames) - targets, 0.0)
        return jnp.concatenate([jnp.real(r), jnp.imag(r)])

    guess = jax.lax.stop_gradient(guess)
    y0 = jnp.stack([jnp.real(guess), jnp.imag(guess)])
    tol = 1e-12 if y0.dtype == jnp.float64 else 1e-5
    sol = optx.least_squares(fn, optx.GaussNewton(rtol=tol, atol=tol), y0, max_steps=50, throw=False)
    return sol.value[0] + 1j * sol.value[1], sol.result == optx.RESULTS.successful


class _AbstractInference(eqx.Module):
    """What the track and the PIV fits share: the model, the forward integration, the
    regulariser, the L-BFGS fit and the Laplace covariance (module docs). A subclass gives
    :meth:`raw_residuals` (complex, zero where unobserved) and :meth:`_frames_observed`."""

    grid: AbstractGrid
    basis: AbstractRateBasis
    data: eqx.Module
    noise: float | None
    gamma_t1: float
    mechanics: bool | None
    bulk_modulus: float
    smoothness: float
    amplitude: float
    rtol: float
    atol: float
    g0: Array

    def __init__(self, grid, basis, data, *, noise: float | None = None, gamma_t1: float = 0.0,
                 mechanics: bool | None = None, bulk_modulus: float = 2.0, smoothness: float = 0.0,
                 amplitude: float = 0.0, rtol: float = 1e-7, atol: float = 1e-9, g0=None):
        domain_of(grid)
        if basis.grid != grid:
            raise ValueError("`basis` must be built on `grid`")
        if noise is not None and not float(noise) > 0:
            raise ValueError(f"`noise` must be a positive number (simulation units) or None, got {noise!r}")
        self.grid, self.basis, self.data = grid, basis, data
        self.noise = None if noise is None else float(noise)
        self.gamma_t1, self.bulk_modulus = float(gamma_t1), float(bulk_modulus)
        self.mechanics = None if mechanics is None else bool(mechanics)
        self.smoothness, self.amplitude = float(smoothness), float(amplitude)
        self.rtol, self.atol = float(rtol), float(atol)
        eye = jnp.broadcast_to(jnp.eye(2), grid.shape + (2, 2))
        self.g0 = eye if g0 is None else jnp.asarray(g0)

    def model(self, params) -> ActiveSolid:
        return ActiveSolid(m=self.basis.rate(params), gamma_t1=self.gamma_t1, mechanics=self.mechanics,
                           bulk_modulus=self.bulk_modulus)

    def _states(self, params, forward_mode):
        model = self.model(params)
        adjoint = diffrax.ForwardMode() if forward_mode else None  # jacfwd needs forward mode
        gs, as_ = integrate(self.grid, self.g0, self.g0, model=model, ts=self.data.times, rtol=self.rtol,
                            atol=self.atol, adjoint=adjoint)
        return model, gs, as_

    def maps(self, params, forward_mode: bool = False) -> Complex[Array, "n_frames *grid"]:
        """Node positions of the physical map ``w`` at every frame (`forward_mode`: integrate
        with ``diffrax.ForwardMode`` so that ``jax.jacfwd`` applies)."""
        model, gs, as_ = self._states(params, forward_mode)
        return jax.vmap(lambda t, g, a: derive_fields(self.grid, model, t, g, a).w)(self.data.times, gs, as_)

    def _frame_maps(self, W):
        """The map objects of the frames, built once per frame (batched leaves)."""
        return jax.vmap(self.grid.map)(W)

    @abc.abstractmethod
    def raw_residuals(self, params, forward_mode: bool = False) -> Array:
        """Model minus data, complex, zero where unobserved, per-frame mean removed."""

    @abc.abstractmethod
    def _frames_observed(self) -> int:
        """Frames whose mean residual is removed (each takes 2 degrees of freedom)."""

    def residuals(self, params, forward_mode: bool = False) -> Float[Array, " n_residuals"]:
        """Weighted real residual vector ``r / σ`` (σ = 1 when `noise` is None)."""
        r = self.raw_residuals(params, forward_mode) / (1.0 if self.noise is None else self.noise)
        return jnp.concatenate([jnp.real(r).ravel(), jnp.imag(r).ravel()])

    def regulariser(self, params) -> Array:
        """``½ N_obs (λ_s S + λ_a A)``: the prior part of Φ."""
        reg = 0.0
        if self.smoothness:
            reg = reg + self.smoothness * self.basis.smoothness(params)
        if self.amplitude:
            reg = reg + self.amplitude * self.basis.amplitude(params)
        return 0.5 * self.data.n_obs * reg

    def objective(self, params) -> Array:
        """Φ(c) of the module docs."""
        return 0.5 * jnp.sum(self.residuals(params) ** 2) + self.regulariser(params)

    def loss(self, params) -> Array:
        """``Φ / N_obs`` (the scale the optimiser sees)."""
        return self.objective(params) / self.data.n_obs

    def fit(self, params0=None, *, max_iter: int = 200, log=False, continuation: bool = True,
            **design_options) -> "InferenceResult":
        """L-BFGS fit (:func:`design`), then the Gauss–Newton covariance.

        With T1s on and `continuation` (the default), the fit starts from that of the model
        without T1s and without force balance (``w = z``): a cheap first stage that brings
        the drive close, before the expensive full model refines it
        (`max_iter` bounds each stage; the result's ``design`` is that of the second)."""
        from ._design import design

        params0 = self.basis.zeros() if params0 is None else jnp.asarray(params0)
        if continuation and self.gamma_t1 > 0:
            first = eqx.tree_at(lambda s: (s.gamma_t1, s.mechanics), self, (0.0, False),
                                is_leaf=lambda x: x is None)
            if log:
                print("  fit: stage 1 of 2, without T1s", file=sys.stderr, flush=True)
            params0 = design(first.loss, params0, max_iter=max_iter, log=log, **design_options).params
            if log:
                print("  fit: stage 2 of 2, with T1s", file=sys.stderr, flush=True)
        res = design(self.loss, params0, max_iter=max_iter, log=log, **design_options)
        return self.uncertainty(res.params, design_result=res)

    def uncertainty(self, params, design_result=None) -> "InferenceResult":
        """Laplace (Gauss–Newton) covariance of the coefficients at `params` and the standard
        deviation of ``m`` on the grid at the frames."""
        shape = self.basis.shape
        flat0 = jnp.ravel(params)

        def res(c):
            r = self.residuals(c.reshape(shape), forward_mode=True)
            return r, r

        # one compiled forward-mode pass gives the Jacobian and the residuals
        J, r = eqx.filter_jit(jax.jacfwd(res, has_aux=True))(flat0)
        R = jax.hessian(lambda c: self.regulariser(c.reshape(shape)))(flat0)
        n_obs, P = self.data.n_obs, flat0.size
        if self.noise is None:
            # 2 coordinates per observation, less 2 per label (in n_obs), per frame mean and coefficient
            dof = max(2 * n_obs - 2 * self._frames_observed() - P, 1)
            scale = float(jnp.sum(r**2)) / dof  # σ̂² (residuals unweighted)
            noise = float(np.sqrt(scale))
        else:
            scale, noise = 1.0, self.noise
        # Φ is the negative log posterior in units of the noise variance (σ = 1 when it is
        # estimated): its Hessian, scaled back by σ̂², is the posterior precision
        H = J.T @ J + R
        cov = jnp.linalg.inv(H) * scale
        m_mean, m_std = self.rate_statistics(params, cov)
        return InferenceResult(params=np.asarray(params), covariance=np.asarray(cov),
                               std=np.asarray(jnp.sqrt(jnp.diag(cov))).reshape(shape), noise=noise,
                               times=np.asarray(self.data.times), m=np.asarray(m_mean), m_std=np.asarray(m_std),
                               loss=float(self.loss(params)), design=design_result)

    def rate_statistics(self, params, cov):
        """``(m, std m)`` on the grid at the frames, shape ``(n_frames, *grid.shape, 2, 2)``; the
        standard deviation propagates `cov` linearly (exact for a basis without ``bound``)."""
        shape = self.basis.shape

        def m_at(c, t):
            return self.basis(c.reshape(shape), t)

        flat = jnp.ravel(params)

        def one(t):
            A = jax.jacfwd(m_at)(flat, t)  # (*grid, 2, 2, P)
            var = jnp.einsum("...p,pq,...q->...", A, cov, A)
            return m_at(flat, t), jnp.sqrt(jnp.maximum(var, 0.0))

        out = [one(t) for t in np.asarray(self.data.times)]
        return jnp.stack([o[0] for o in out]), jnp.stack([o[1] for o in out])


class TrackInference(_AbstractInference):
    """The fit of a drive ``m`` in `basis` to observed tracks (see the module docs).

    **Arguments:** `grid`; `basis` (a rate basis on `grid`, e.g. :class:`FourierRate`,
    :class:`ZernikeRate`; its ``t_span`` should cover the frames); `data` an
    :class:`ObservedTracks`; `noise` σ, the standard deviation of each coordinate of an
    observed position, in simulation length units (None: estimated from the residuals after
    the fit); `gamma_t1`, `mechanics`, `bulk_modulus`: the model, as :class:`ActiveSolid`
    (`mechanics` None: force balance on exactly when T1s are on, so that the T1s see the
    physical map ``w``); `smoothness`
    and `amplitude`: the regulariser weights λ_s, λ_a (default 0; they weigh against the
    misfit per observation in units of σ², so with `noise` None, σ = 1 simulation length, a
    weight must be scaled by the expected σ²); `rtol`, `atol`: the adaptive
    integration tolerances; `g0`: the initial tension metric (default flat, ``a0 = g0``).
    """

    def _frames_observed(self) -> int:
        return int(np.sum(np.any(np.asarray(self.data.mask), axis=0)))

    def labels(self, params, maps=None):
        """Lagrangian labels of the tracks: the least-squares label of each track (module docs)."""
        frames = self._frame_maps(self.maps(params) if maps is None else maps)
        return self._labels(frames)

    def _labels(self, frames):
        d = self.data
        x0 = jnp.take_along_axis(d.positions, d.first[:, None], axis=1)[:, 0]

        def one(k, x, targets, used):
            guess, ok0 = _invert_map(jax.tree_util.tree_map(lambda leaf: leaf[k], frames), x, x)
            xi, ok = _fit_label(frames, targets, used, guess)
            return xi, ok0 & ok

        return jax.vmap(one)(d.first, x0, d.positions, d.mask)

    def predict(self, params, forward_mode: bool = False):
        """``(positions, labels, ok)``: predicted positions (n_tracks, n_frames) of the tracked cells."""
        frames = self._frame_maps(self.maps(params, forward_mode))
        xi, ok = self._labels(frames)
        pred = jax.vmap(lambda m: m.interpolate(xi))(frames).T
        return pred, xi, ok

    def _weights(self):
        return self.data.mask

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


@dataclasses.dataclass(frozen=True)
class InferenceResult:
    """Outcome of :meth:`TrackInference.fit` (simulation units).

    `params` and `std` (coefficients and their standard deviations, the basis's shape),
    `covariance` (flattened coefficients), `noise` (σ used, or estimated), `times` (frames),
    `m` and `m_std` (the inferred rate tensor field and its standard deviation per component,
    ``(n_frames, *grid.shape, 2, 2)``, units 1/time), `loss`, `design` (the optimiser's
    :class:`DesignResult`, or None).
    """

    params: np.ndarray
    covariance: np.ndarray
    std: np.ndarray
    noise: float
    times: np.ndarray
    m: np.ndarray
    m_std: np.ndarray
    loss: float
    design: object = None


class VelocityInference(_AbstractInference):
    """The fit of a drive ``m`` in `basis` to an observed PIV field (Eulerian velocities).

    The model velocity at an observed point ``x`` and frame ``t_k`` is ``∂_t w(ξ, t_k)`` at
    the label with ``w(ξ, t_k) = x`` (Newton on the interpolant, implicit gradient), with
    ``∂_t w`` from :func:`map_velocity`; the weighted residuals ``(v̂ - v)/σ`` have the
    per-frame mean removed (the window's mean motion), and the objective, the fit and the
    covariance are those of the module docs. Arguments as :class:`TrackInference`, with `data`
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
