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
import numpy as np
from jaxtyping import Array, Complex, Float

from .._dynamics.bases import AbstractRateBasis
from .._core.domain import AbstractGrid, domain_of
from .._core.stress import Material
from .._dynamics.dynamics import ActiveSolid, derive_fields, integrate
from .observed import ObservedTracks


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


def _lm_start(flat, saved):
    """``(coefficients, stage, LMState)`` a fit starts from: `flat` at stage 0, or with `saved`
    ``(checkpoint, True)`` the state in the checkpoint (it must hold as many coefficients)."""
    from .lsq import LMState

    checkpoint, resume = saved
    if not resume:
        return flat, 0, None
    if checkpoint is None or not os.path.exists(checkpoint):
        raise FileNotFoundError(f"`resume=True` needs an existing `checkpoint`, got {checkpoint!r}")
    state, extra = LMState.load(checkpoint)
    if state.params.size != flat.size:
        raise ValueError(f"`checkpoint` {checkpoint} holds {state.params.size} coefficients, the basis has "
                         f"{flat.size}: it belongs to another fit")
    return state.params, int(extra.get("stage", 0)), state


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
    material: Material
    smoothness: float
    amplitude: float
    rtol: float
    atol: float
    g0: Array

    def __init__(self, grid, basis, data, *, noise: float | None = None, gamma_t1: float = 0.0,
                 mechanics: bool | None = None, material: Material | None = None, smoothness: float = 0.0,
                 amplitude: float = 0.0, rtol: float = 1e-7, atol: float = 1e-9, g0=None):
        domain_of(grid)
        if basis.grid != grid:
            raise ValueError("`basis` must be built on `grid`")
        if noise is not None and not float(noise) > 0:
            raise ValueError(f"`noise` must be a positive number (simulation units) or None, got {noise!r}")
        self.grid, self.basis, self.data = grid, basis, data
        self.noise = None if noise is None else float(noise)
        self.gamma_t1 = float(gamma_t1)
        self.material = ActiveSolid(material=material).constitutive if material is not None else Material(2.0)
        self.mechanics = None if mechanics is None else bool(mechanics)
        self.smoothness, self.amplitude = float(smoothness), float(amplitude)
        self.rtol, self.atol = float(rtol), float(atol)
        eye = jnp.broadcast_to(jnp.eye(2), grid.shape + (2, 2))
        self.g0 = eye if g0 is None else jnp.asarray(g0)

    def model(self, params) -> ActiveSolid:
        return ActiveSolid(m=self.basis.rate(params), gamma_t1=self.gamma_t1, mechanics=self.mechanics,
                           material=self.material)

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
        out = self._fit_lm(stages, params0, max_iter, (log, callback, on_stage), (checkpoint, resume), max_step)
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
                            (log, callback, on_stage), (checkpoint, False), max_step)
        h0, h1 = out.history, again.history
        history = dataclasses.replace(h1, losses=h0.losses + h1.losses, iterations=h0.iterations + h1.iterations,
                                      stages=h0.stages + 1)
        return dataclasses.replace(again, history=history, dropped=np.asarray(drop))

    def _fit_lm(self, stages, params0, max_iter, hooks, saved, max_step=None):
        """The Levenberg–Marquardt stages of :meth:`fit`: `hooks` ``(log, callback, on_stage)``,
        `saved` ``(checkpoint, resume)``."""
        from .lsq import FitError, levenberg_marquardt

        (log, callback, on_stage), checkpoint = hooks, saved[0]
        shape = self.basis.shape
        flat, k0, state = _lm_start(np.asarray(jnp.ravel(params0), float), saved)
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


"""Passes of the labels' translation gauge (:meth:`TrackInference._labels`)."""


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
