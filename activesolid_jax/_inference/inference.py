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
The labels respect the residuals' translation gauge: a second pass fits them to the data
shifted by each frame's mean misfit relative to the first frame's, so that a drift of the
frame (the stage, the tissue's own translation, which the model does not predict) biases no
label and no coefficient.

**Starting where the data are.** A fit starts from ``m = 0``, an undeformed tissue, while
the data may show a tissue that extends by half its size: tracks near the rim, and tracks that
start late or enter the field, then lie outside the modelled tissue. Such a track's label is
held on the rim (``grid.project_labels``, the nearest label of the domain), which keeps its
residuals finite and large: the fit moves the tissue out to it, and the label leaves the rim
once the model can place it. The tracks still held at the end with a residual over 3σ are the
ones the model cannot place (:meth:`TrackInference.unplaced`; ``fit(unplaced="drop")`` refits
without them). A track far outside (a tracking error) pulls as hard as its residual: screen
the data first (the command line refuses observations beyond three tissue radii), or fit with
``robust`` (Huber) so that it weighs linearly.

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
import os
import sys

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx
from jaxtyping import Array, Bool, Complex, Float, Int

from .._dynamics.bases import AbstractRateBasis
from .._core.domain import AbstractGrid, domain_of
from .._dynamics.dynamics import ActiveSolid, derive_fields, integrate, map_velocity
from .observations import DataError, PIVField, Tracks, Units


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


def _invert(grid, values, target, guess):
    """The label ξ with ``map(values)(ξ) = target``: Newton on the spectral interpolant."""
    return _invert_map(grid.map(values), target, guess)


class _TwoByTwo(lx.AbstractLinearSolver):
    """Direct solve of a linear operator with two unknowns, in closed form (Cramer's rule):
    a 2×2 system, the normal equations of a tall one (least squares), or the minimum-norm
    solution of a wide one (its transpose, in an adjoint).

    The labels' Newton and Gauss–Newton solves run inside while loops, vmapped over the
    tracks; lineax's default LU or QR there is a LAPACK custom call inside a loop, the kind
    that has deadlocked XLA:CPU's thread pool (benchmarks/RESULTS.md). Closed form keeps the
    whole compiled fit free of them.

    `lenient` (for the implicit adjoints): a singular or non-finite system gives the solution
    zero, reported as successful, so that a label that was not found (its residuals are
    NaN, which the fit reports by name) does not stop a whole Jacobian evaluation with a
    runtime error from inside the derivative."""

    lenient: bool = False

    def init(self, operator, options):
        return operator.as_matrix()

    def compute(self, state, vector, options):
        A, b = state, vector
        if A.shape[0] > 2:  # tall: normal equations
            M, rhs = A.T @ A, A.T @ b
        elif A.shape[1] > 2:  # wide: x = Aᵀ (A Aᵀ)⁻¹ b
            M, rhs = A @ A.T, b
        else:
            M, rhs = A, b
        det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
        ok = jnp.isfinite(det) & (det != 0)
        safe = jnp.where(ok, det, 1.0)
        x = jnp.stack([M[1, 1] * rhs[0] - M[0, 1] * rhs[1], M[0, 0] * rhs[1] - M[1, 0] * rhs[0]]) / safe
        if A.shape[1] > 2:
            x = A.T @ x
        if self.lenient:
            good = ok & jnp.all(jnp.isfinite(x))
            return jnp.where(good, x, 0.0), lx.RESULTS.successful, {}
        return x, lx.RESULTS.where(ok, lx.RESULTS.successful, lx.RESULTS.singular), {}

    def transpose(self, state, options):
        return state.T, options

    def conj(self, state, options):
        return jnp.conj(state), options

    def assume_full_rank(self):
        return True


def _invert_map(wmap, target, guess):
    """The label ξ with ``wmap(ξ) = target`` (2×2 Newton, implicit gradient), and its status."""

    def fn(y, args):
        xi = y[0] + 1j * y[1]
        r = wmap.fold(wmap.interpolate(xi) - target)
        return jnp.stack([jnp.real(r), jnp.imag(r)])

    y0 = jnp.stack([jnp.real(guess), jnp.imag(guess)])
    dtype = y0.dtype
    tol = 1e-12 if dtype == jnp.float64 else 1e-5
    sol = optx.root_find(fn, optx.Newton(rtol=tol, atol=tol, linear_solver=_TwoByTwo()), y0, max_steps=50,
                         throw=False, adjoint=optx.ImplicitAdjoint(linear_solver=_TwoByTwo(lenient=True)))
    return sol.value[0] + 1j * sol.value[1], sol.result == optx.RESULTS.successful


def _fit_label(frames, targets, used, guess):
    """The label ξ minimising ``Σ_k |frames_k(ξ) - targets_k|²`` over the `used` frames
    (Gauss–Newton least squares, implicit gradient), and its status."""

    def fn(y, args):
        xi = y[0] + 1j * y[1]
        d = jax.vmap(lambda m, x: m.fold(m.interpolate(xi) - x))(frames, targets)
        r = jnp.where(used, d, 0.0)
        return jnp.concatenate([jnp.real(r), jnp.imag(r)])

    guess = jax.lax.stop_gradient(guess)
    y0 = jnp.stack([jnp.real(guess), jnp.imag(guess)])
    tol = 1e-12 if y0.dtype == jnp.float64 else 1e-5
    sol = optx.least_squares(fn, optx.GaussNewton(rtol=tol, atol=tol, linear_solver=_TwoByTwo()), y0, max_steps=50,
                             throw=False, adjoint=optx.ImplicitAdjoint(linear_solver=_TwoByTwo(lenient=True)))
    return sol.value[0] + 1j * sol.value[1], sol.result == optx.RESULTS.successful


@eqx.filter_jit
def _residuals_and_jacobian(inf, flat):
    """``(r, J, predicted)``: the weighted residuals of `inf` at the flat coefficients, their
    Jacobian, in one forward-mode pass (``jax.jacfwd``; compiled once per model and shape),
    and the predictions they came from (:meth:`predict`)."""
    shape = inf.basis.shape

    def res(c):
        r, predicted = inf.residuals_and_predictions(c.reshape(shape), forward_mode=True)
        return r, (r, predicted)

    J, (r, predicted) = jax.jacfwd(res, has_aux=True)(flat)
    return r, J, predicted


@eqx.filter_jit
def _prior_terms(inf, flat):
    """``(R, ∇R, ∇²R)`` of the regulariser at the flat coefficients."""
    shape = inf.basis.shape

    def reg(c):
        return inf.regulariser(c.reshape(shape))

    return reg(flat), jax.grad(reg)(flat), jax.hessian(reg)(flat)


@dataclasses.dataclass(frozen=True)
class FitHistory:
    """How a fit went: the objective Φ/N_obs after every accepted step (all stages), the
    stop `reason` of the last stage, whether it `converged` or was `interrupted` (Ctrl-C:
    the result holds the best iterate so far), the iterations of all stages and how many
    `stages` the continuation had."""

    losses: list
    reason: str
    converged: bool
    interrupted: bool
    iterations: int
    stages: int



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
        return self.residuals_and_predictions(params, forward_mode)[0]

    def residuals_and_predictions(self, params, forward_mode: bool = False):
        """``(r / σ, predicted)``: :meth:`residuals` and the :meth:`predict` output they came from."""
        predicted = self.predict(params, forward_mode)
        r = self._residuals_of(predicted) / (1.0 if self.noise is None else self.noise)
        return jnp.concatenate([jnp.real(r).ravel(), jnp.imag(r).ravel()]), predicted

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

    def fit(self, params0=None, *, max_iter: int = 50, log=False, continuation: bool = True, method: str = "lm",
            robust: float | None = None, checkpoint=None, resume: bool = False, callback=None,
            on_stage=None, unplaced: str = "hold", max_step: float | None = None,
            **design_options) -> "InferenceResult":
        """Fit the coefficients, then the Gauss–Newton covariance.

        - `method` ``"lm"`` (default): Levenberg–Marquardt over the forward-mode Jacobian
          (``_inference.lsq``; one compiled evaluation of the residuals and their Jacobian per
          iteration, typically 5–15 iterations); ``"lbfgs"``: L-BFGS through :func:`design`
          (`design_options` go to it).
        - With T1s on and `continuation` (the default), the fit starts from that of the model
          without T1s and without force balance (``w = z``): a cheap first stage that brings
          the drive close, before the expensive full model refines it (`max_iter` bounds each
          stage).
        - `robust`: Huber's threshold k in units of σ (``"lm"`` only): observations whose
          residual exceeds ``k σ`` weigh linearly, not quadratically (outliers that passed
          screening). With `noise` None, σ is the robust (median absolute deviation) scale
          of the residuals at the start of the robust stage; without continuation a least
          squares stage runs first.
        - `checkpoint`: a ``.npz`` file the state is written to after every accepted step;
          `resume`: continue from it (same data and model).
        - `max_step` (``"lm"``): the trust radius of a step in the coefficients (units
          1/time); default ``2 / T`` over the basis's time span ``T`` (a step changes the log
          tension by about 2 at most, so that a trial far from the data, which would take the
          integrator through a huge deformation, is never evaluated).
        - `unplaced` (tracks): observations that lie outside the modelled tissue are placed on
          its rim (their labels held there) while the fit moves the tissue out to them;
          ``"hold"`` (default) keeps them, ``"drop"`` refits once without the tracks still held
          on the rim at the end with an RMS residual over 3σ (:meth:`TrackInference.unplaced`;
          ``result.dropped`` lists them).
        - `log`: True prints one line per iteration to stderr; `callback(info)` receives a
          dict per iteration (``stage, n_stages, iteration, loss, step, lam, accepted,
          seconds``; ``loss`` is Φ/N_obs); `on_stage(message)` is told when a stage starts
          (its first evaluation compiles the model).

        Raises :class:`FitError` (naming the failing frames or tracks) when the model is not
        finite at the starting point. Ctrl-C stops at once; the result then holds the best
        iterate so far and ``history.interrupted`` is True.
        """
        from .._design.design import design

        params0 = self.basis.zeros() if params0 is None else jnp.asarray(params0)
        if method not in ("lm", "lbfgs"):
            raise ValueError(f"`method` must be 'lm' or 'lbfgs', got {method!r}")
        if robust is not None and not (method == "lm" and float(robust) > 0):
            raise ValueError(f"`robust` must be a positive Huber threshold (units of σ) with method='lm', "
                             f"got {robust!r}")
        stages = []
        if continuation and self.gamma_t1 > 0:
            stages.append((eqx.tree_at(lambda s: (s.gamma_t1, s.mechanics), self, (0.0, False),
                                       is_leaf=lambda x: x is None), None))
        elif robust is not None:
            stages.append((self, None))
        stages.append((self, None if robust is None else float(robust)))
        if method == "lbfgs":
            for k, (inf, _) in enumerate(stages):
                if log:
                    print(f"  fit: stage {k + 1} of {len(stages)}", file=sys.stderr, flush=True)
                res = design(inf.loss, params0, max_iter=max_iter, log=log, **design_options)
                params0 = res.params
            history = FitHistory(losses=list(np.asarray(res.losses, float)), reason=res.reason,
                                 converged=bool(res.converged), interrupted="interrupted" in res.reason,
                                 iterations=len(res.losses), stages=len(stages))
            return self.uncertainty(res.params, design_result=res, history=history)
        if unplaced not in ("hold", "drop"):
            raise ValueError(f"`unplaced` must be 'hold' or 'drop', got {unplaced!r}")
        if max_step is None:
            span = float(self.basis.t_span[1] - self.basis.t_span[0])
            max_step = 2.0 / span if span > 0 else None
        out = self._fit_lm(stages, params0, max_iter, log, checkpoint, resume, callback, on_stage, max_step)
        if unplaced == "drop" and not out.history.interrupted:
            out = self._drop_unplaced(out, max_iter, log, checkpoint, callback, on_stage, robust, max_step)
        return out

    def _drop_unplaced(self, out, max_iter, log, checkpoint, callback, on_stage, robust, max_step):
        """Refit without the tracks the fitted model cannot place (a track fit only)."""
        if not hasattr(self, "unplaced"):
            return out
        predicted = out.predicted
        if predicted is None:
            predicted = eqx.filter_jit(lambda s, p: s.predict(p))(self, jnp.asarray(out.params))
        raw = np.asarray(self._residuals_of(jax.tree_util.tree_map(jnp.asarray, predicted)))
        drop = self.unplaced(np.asarray(predicted[1]), raw, out.noise if self.noise is None else self.noise)
        if not drop.size:
            return out
        d = self.data
        fitted = np.ones(d.mask.shape[0], bool) if d.fitted is None else np.asarray(d.fitted).copy()
        fitted[drop] = False
        if not fitted.any():
            return out
        data = ObservedTracks.from_arrays(np.asarray(d.times), np.asarray(d.positions), np.asarray(d.mask),
                                          fitted=fitted)
        inf = eqx.tree_at(lambda s: s.data, self, data)
        again = inf._fit_lm([(inf, None if robust is None else float(robust))], jnp.asarray(out.params), max_iter,
                            log, checkpoint, False, callback, on_stage, max_step)
        h0, h1 = out.history, again.history
        history = dataclasses.replace(h1, losses=h0.losses + h1.losses, iterations=h0.iterations + h1.iterations,
                                      stages=h0.stages + 1)
        return dataclasses.replace(again, history=history, dropped=np.asarray(drop))

    def _fit_lm(self, stages, params0, max_iter, log, checkpoint, resume, callback, on_stage, max_step=None):
        from .lsq import FitError, LMState, levenberg_marquardt

        shape = self.basis.shape
        flat = np.asarray(jnp.ravel(params0), float)
        k0, state = 0, None
        if resume:
            if checkpoint is None or not os.path.exists(checkpoint):
                raise FileNotFoundError(f"`resume=True` needs an existing `checkpoint`, got {checkpoint!r}")
            state, extra = LMState.load(checkpoint)
            k0 = int(extra.get("stage", 0))
            if state.params.size != flat.size:
                raise ValueError(f"`checkpoint` {checkpoint} holds {state.params.size} coefficients, the basis has "
                                 f"{flat.size}: it belongs to another fit")
            flat = state.params
        losses, total, reason, converged, interrupted = [], 0, "", False, False
        hessian, resid, predicted = None, None, None
        for k in range(k0, len(stages)):
            inf, robust = stages[k]
            n_obs = inf.data.n_obs
            k_eff = None
            if robust is not None:
                k_eff = robust
                if inf.noise is None:  # σ̂ by the median absolute deviation of the residuals
                    r0 = np.asarray(_residuals_and_jacobian(inf, jnp.asarray(flat))[0])  # compiled anyway
                    n = r0.size // 2
                    s = np.hypot(r0[:n], r0[n:])[np.asarray(inf._weights_flat())]
                    k_eff = robust * max(1.4826 * float(np.median(s)) / np.sqrt(2.0), 1e-300)

            def rj(c, inf=inf):
                r, J, predicted = _residuals_and_jacobian(inf, jnp.asarray(c))
                return np.asarray(r), np.asarray(J), predicted

            prior = None
            if inf.smoothness or inf.amplitude:
                def prior(c, inf=inf):
                    v, g, h = _prior_terms(inf, jnp.asarray(c))
                    return float(v), np.asarray(g), np.asarray(h)

            def report(info, k=k, n_obs=n_obs):
                info = {**info, "loss": info["loss"] / n_obs, "stage": k + 1, "n_stages": len(stages)}
                if log:
                    print(f"  fit: stage {k + 1}/{len(stages)} iter {info['iteration']:3d}  loss "
                          f"{info['loss']:.6e}  step {info['step']:.2e}  ({info['seconds']:.1f} s)",
                          file=sys.stderr, flush=True)
                if callback is not None:
                    callback(info)

            msg = (f"fit: stage {k + 1} of {len(stages)}"
                   f"{' (without T1s and force balance)' if inf.gamma_t1 == 0 and self.gamma_t1 > 0 else ''}"
                   f"{' (robust)' if robust is not None else ''}: compiling the model (first run only) ...")
            if on_stage is not None:
                on_stage(msg)
            elif log:
                print(f"  {msg}", file=sys.stderr, flush=True)
            try:
                dof = max(2 * n_obs - 2 * inf._frames_observed() - flat.size, 1)
                out = levenberg_marquardt(rj, flat, prior=prior, robust=k_eff, max_iter=max_iter, state=state, dof=dof,
                                          callback=report, checkpoint=checkpoint, checkpoint_extra={"stage": k},
                                          max_step=max_step)
            except FitError as err:
                details = inf.diagnose(flat.reshape(shape), as_dict=True)
                raise FitError(f"{err} (stage {k + 1} of {len(stages)}): {inf._explain(details)}", details) from None
            state = None
            flat = out.params
            losses += [v / n_obs for v in out.state.losses]
            total += out.state.iteration
            reason, converged, interrupted = out.reason, out.converged, out.interrupted
            hessian, resid, predicted = out.hessian, out.residuals, out.aux
            if interrupted:
                if hessian is None:  # stopped before its first evaluation: nothing to report
                    raise KeyboardInterrupt
                break
        history = FitHistory(losses=losses, reason=reason, converged=converged, interrupted=interrupted,
                             iterations=total, stages=len(stages))
        out = self.uncertainty(flat.reshape(shape), history=history, hessian=hessian, residuals=resid)
        if predicted is not None and stages[-1][0] is self and not interrupted:
            out = dataclasses.replace(out, predicted=jax.tree_util.tree_map(np.asarray, predicted))
        return out

    def _weights_flat(self):
        return jnp.ravel(self._weights())

    def _weights(self):
        return self.data.mask

    def diagnose(self, params, as_dict: bool = False):
        """Why the model is not finite at `params`: the frames at which the forward map is
        not finite, or the tracks (row indices of the data) whose labels cannot be found."""
        W = np.asarray(eqx.filter_jit(lambda s, p: s.maps(p))(self, jnp.asarray(params)))
        bad_frames = [int(k) for k in np.flatnonzero(~np.all(np.isfinite(W.reshape(W.shape[0], -1)), axis=1))]
        out = {"frames": bad_frames, "times": [float(self.data.times[k]) for k in bad_frames], "tracks": []}
        if not bad_frames:
            out["tracks"] = self._bad_labels(params)
        return out if as_dict else self._explain(out)

    @staticmethod
    def _explain(out) -> str:
        bad_frames = out["frames"]
        if bad_frames:
            return (f"the forward model fails from frame {bad_frames[0]} (simulation time "
                    f"{out['times'][0]:.4g}) on: the drive is too strong or the grid too coarse")
        if out["tracks"]:
            return (f"no label found for {len(out['tracks'])} observation set(s) (data rows {out['tracks'][:10]}"
                    f"{' ...' if len(out['tracks']) > 10 else ''}): their positions lie outside the modelled tissue")
        return "the residuals are not finite although every frame and label is"

    def _bad_labels(self, params):
        """Indices (rows of the data) whose label inversion fails at `params`."""
        _, _, ok = eqx.filter_jit(lambda s, p: s.predict(p))(self, jnp.asarray(params))
        ok = np.asarray(ok)
        return [int(i) for i in np.unique(np.argwhere(~ok)[:, -1] if ok.ndim > 1 else np.flatnonzero(~ok))]

    def uncertainty(self, params, design_result=None, history=None, hessian=None,
                    residuals=None) -> "InferenceResult":
        """Laplace (Gauss–Newton) covariance of the coefficients at `params` and the standard
        deviation of ``m`` on the grid at the frames (`hessian` ``JᵀJ + ∇²R`` and `residuals`
        at `params`, when the fit has them, save one Jacobian evaluation)."""
        shape = self.basis.shape
        flat0 = jnp.ravel(params)
        if hessian is None or residuals is None:
            # one compiled forward-mode pass gives the Jacobian and the residuals
            r, J, _ = _residuals_and_jacobian(self, flat0)
            R = jax.hessian(lambda c: self.regulariser(c.reshape(shape)))(flat0)
            H = J.T @ J + R
        else:
            r, H = jnp.asarray(residuals), jnp.asarray(hessian)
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
        cov = jnp.linalg.inv(H) * scale
        m_mean, m_std = self.rate_statistics(params, cov)
        return InferenceResult(params=np.asarray(params), covariance=np.asarray(cov),
                               std=np.asarray(jnp.sqrt(jnp.diag(cov))).reshape(shape), noise=noise,
                               times=np.asarray(self.data.times), m=np.asarray(m_mean), m_std=np.asarray(m_std),
                               loss=float((0.5 * jnp.sum(r**2) + self.regulariser(params)) / n_obs),
                               design=design_result, history=history)

    def rate_statistics(self, params, cov):
        """``(m, std m)`` on the grid at the frames, shape ``(n_frames, *grid.shape, 2, 2)``; the
        standard deviation propagates `cov` linearly (exact for a basis without ``bound``)."""
        return _rate_statistics(self.basis, jnp.ravel(params), jnp.asarray(cov), self.data.times)


@eqx.filter_jit
def _rate_statistics(basis, flat, cov, times):
    shape = basis.shape

    def m_at(c, t):
        return basis(c.reshape(shape), t)

    def one(t):
        A = jax.jacfwd(m_at)(flat, t)  # (*grid, 2, 2, P)
        var = jnp.einsum("...p,pq,...q->...", A, cov, A)
        return m_at(flat, t), jnp.sqrt(jnp.maximum(var, 0.0))

    return jax.lax.map(one, times)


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
        return int(np.sum(np.any(np.asarray(self._weights()), axis=0)))

    def labels(self, params, maps=None):
        """Lagrangian labels of the tracks: the least-squares label of each track (module docs)."""
        frames = self._frame_maps(self.maps(params) if maps is None else maps)
        return self._labels(frames)

    def _labels(self, frames):
        """Labels under the per-frame translation gauge (module docs): a first pass on the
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
"""Passes of the labels' translation gauge (:meth:`TrackInference._labels`)."""


@eqx.filter_jit
def _held_at_rim(inf, params):
    return inf._labels_and_held(inf._frame_maps(inf.maps(params)))[2]


@dataclasses.dataclass(frozen=True)
class InferenceResult:
    """Outcome of :meth:`TrackInference.fit` (simulation units).

    `params` and `std` (coefficients and their standard deviations, the basis's shape),
    `covariance` (flattened coefficients), `noise` (σ used, or estimated), `times` (frames),
    `m` and `m_std` (the inferred rate tensor field and its standard deviation per component,
    ``(n_frames, *grid.shape, 2, 2)``, units 1/time), `loss`, `design` (the optimiser's
    :class:`DesignResult` with ``method="lbfgs"``, else None), `history` (a
    :class:`FitHistory`).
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
    history: FitHistory | None = None
    predicted: tuple | None = None
    """The model's :meth:`predict` output at `params` (from the fit's last evaluation), or None."""
    dropped: np.ndarray | None = None
    """Tracks (rows of the data) left out of a refit with ``unplaced="drop"``, or None."""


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
