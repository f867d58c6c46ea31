"""Levenberg–Marquardt for the few-coefficient least-squares fits of the inference.

The inference fits (docs/theory.md §3.3, "Inference") have a handful of coefficients and
hundreds to tens of thousands of residuals, each residual the output of an adaptive
integration of the tension dynamics. The Jacobian is therefore cheapest in forward mode
(one JVP per coefficient, vmapped, compiled once), and the damped normal equations are a
P×P system solved on the host (P ≤ a few hundred). The loop lives in Python, between
compiled evaluations, so that it can report every iteration, stop at Ctrl-C with the best
iterate, checkpoint and resume, and treat a failed (non-finite) trial point as a rejected
step instead of an error.

Algorithm: Levenberg–Marquardt with Marquardt's diagonal scaling and Nielsen's damping
update (Madsen, Nielsen & Tingleff, *Methods for non-linear least squares problems*, 2004,
Sect. 3.2). The objective is ``Φ(c) = Σ_i ρ(|r_i(c)|) + R(c)`` with ``r_i`` the weighted
2-vector residual of observation ``i``, ``ρ(s) = s²/2`` (least squares) or Huber's
``ρ(s) = k s - k²/2`` for ``s > k`` (``robust=k``), and ``R`` a smooth prior whose gradient
and Hessian are given. With Huber's ρ each step is an iteratively-reweighted Gauss–Newton
step (weights ``min(1, k/s_i)``, Triggs et al., *Bundle adjustment — a modern synthesis*,
2000, Sect. 4.3).

Why not ``optimistix.LevenbergMarquardt``: its steps run inside one compiled loop, which
gives no progress, no interruption and no checkpoint between iterations, and a trial point
at which the forward model fails stops the whole solve with a runtime error.
"""

from __future__ import annotations

import dataclasses
import os
import time
from typing import Callable

import numpy as np

from .._errors import FitError  # noqa: F401  (defined with the package's other errors)


@dataclasses.dataclass
class LMState:
    """Where a Levenberg–Marquardt fit stands (enough to resume it exactly): the current
    `params` (flat), the damping `lam` and its growth factor `nu`, the `iteration` count,
    and the objective after every accepted step (`losses`)."""

    params: np.ndarray
    lam: float = -1.0
    nu: float = 2.0
    iteration: int = 0
    losses: list = dataclasses.field(default_factory=list)

    def save(self, path: str, **extra) -> None:
        """Write the state atomically to `path` (``.npz``)."""
        from .._results.atomic import atomic_path

        with atomic_path(path, ".npz") as tmp:
            np.savez(tmp, params=self.params, lam=self.lam, nu=self.nu, iteration=self.iteration,
                     losses=np.asarray(self.losses, float), **extra)

    def begin(self, phi) -> None:
        """The objective `phi` at the start: the first loss of a fresh fit, and its damping."""
        if self.lam < 0:
            self.lam = 1e-3  # dimensionless: the damping is λ diag(A) (Marquardt's scaling)
        if not self.losses:
            self.losses.append(phi)

    def accept(self, params, phi, rho) -> None:
        """An accepted step to `params` (objective `phi`, gain ratio `rho`): the damping falls
        (Nielsen's update)."""
        self.params = params
        self.losses.append(phi)
        self.lam *= max(1 / 3, 1 - (2 * rho - 1) ** 3)
        self.nu = 2.0

    def reject(self) -> None:
        """A rejected step: the damping grows, faster each time in a row."""
        self.lam *= self.nu
        self.nu *= 2.0

    @classmethod
    def load(cls, path: str):
        """``(state, extra)`` from a file written by :meth:`save`."""
        with np.load(os.fspath(path)) as f:
            d = {k: f[k] for k in f.files}
        state = cls(np.asarray(d.pop("params"), float), float(d.pop("lam")), float(d.pop("nu")),
                    int(d.pop("iteration")), list(np.asarray(d.pop("losses"), float)))
        return state, d


@dataclasses.dataclass(frozen=True)
class LMResult:
    """Outcome of :func:`levenberg_marquardt`: the best `params`, its objective `loss`, the
    `state` to resume from, the stop `reason`, whether it `converged` or was `interrupted`
    (Ctrl-C), the wall time `seconds`, and at `params` the Gauss–Newton `hessian`
    ``JᵀWJ + ∇²R``, the `residuals` and the `aux` output (None if interrupted before the
    first evaluation)."""

    params: np.ndarray
    loss: float
    state: LMState
    reason: str
    converged: bool
    interrupted: bool
    seconds: float
    hessian: np.ndarray | None = None
    residuals: np.ndarray | None = None
    aux: object = None


def huber_weights(r: np.ndarray, k: float | None) -> np.ndarray:
    """IRLS weights of the real residual vector ``r = [Re r_i..., Im r_i...]``: 1 for least
    squares (`k` None), ``min(1, k/|r_i|)`` per observation for Huber's loss."""
    if k is None:
        return np.ones_like(r)
    n = r.size // 2
    s = np.hypot(r[:n], r[n:])
    w = np.where(s > k, k / np.maximum(s, 1e-300), 1.0)
    return np.concatenate([w, w])


def robust_objective(r: np.ndarray, k: float | None) -> float:
    """``Σ ρ(|r_i|)`` (see the module docs)."""
    if k is None:
        return 0.5 * float(np.dot(r, r))
    n = r.size // 2
    s = np.hypot(r[:n], r[n:])
    return float(np.sum(np.where(s <= k, 0.5 * s**2, k * s - 0.5 * k**2)))


def _evaluator(residual_and_jacobian, prior, robust):
    """``evaluate(c) -> (Φ, ∇Φ, A, r, aux)`` of :func:`levenberg_marquardt` (A the
    Gauss–Newton matrix with the Huber weights and the prior's Hessian), or None where the
    model is not finite."""

    def evaluate(c):
        r, J, *aux = residual_and_jacobian(c)
        r, J = np.asarray(r, float), np.asarray(J, float)
        if not (np.all(np.isfinite(r)) and np.all(np.isfinite(J))):
            return None
        w = huber_weights(r, robust)
        phi = robust_objective(r, robust)
        A, g = (J * w[:, None]).T @ J, J.T @ (w * r)
        if prior is not None:
            R, dR, d2R = prior(c)
            phi, g, A = phi + float(R), g + np.asarray(dR, float), A + np.asarray(d2R, float)
        return phi, g, A, r, (aux[0] if aux else None)

    return evaluate


def _damped_step(A, g, lam, max_step):
    """The Marquardt step ``(A + λ diag A) δ = -g``, shortened to the trust radius
    `max_step`; None where the system is singular or the step not finite."""
    D = np.maximum(np.diag(A), 1e-12 * max(float(np.max(np.diag(A))), 1e-300))
    try:
        delta = np.linalg.solve(A + lam * np.diag(D), -g)
    except np.linalg.LinAlgError:
        return None
    if not np.all(np.isfinite(delta)):
        return None
    if max_step is not None:
        norm = float(np.linalg.norm(delta))
        if norm > max_step:
            delta = delta * (max_step / norm)
    return delta


def _trial(evaluate, c, delta, model):
    """``(accepted, gain ratio ρ, evaluation)`` of the step `delta` from `c`, where `model` is
    ``(Φ, ∇Φ, A)``: accepted when the objective falls (ρ > 0, against the quadratic model's
    predicted decrease)."""
    if delta is None:
        return False, -1.0, None
    phi, g, A = model
    predicted = -(g @ delta + 0.5 * delta @ A @ delta)
    trial = evaluate(c + delta)
    if trial is None or not predicted > 0:
        return False, -1.0, trial
    rho = (phi - trial[0]) / predicted
    return rho > 0, rho, trial


def _stalled(A, g, phi, ftol) -> tuple[str, bool]:
    """``(reason, converged)`` of a fit whose damping grew past 1e16 (no step decreases Φ):
    converged if the gradient is below ``1e-6 max(Φ, 1)``, or if the undamped Gauss–Newton step
    predicts a relative decrease ``½ gᵀ A⁺ g / Φ`` below `ftol` (Φ flat to its noise)."""
    if np.max(np.abs(g)) <= 1e-6 * max(abs(phi), 1.0):
        return "no decrease found (the damping grew without bound)", True
    try:
        pred = 0.5 * float(g @ np.linalg.lstsq(A, g, rcond=1e-12)[0])
    except np.linalg.LinAlgError:
        pred = float("inf")
    if np.isfinite(pred) and pred <= ftol * max(abs(phi), 1e-300):
        return ("no decrease found, and the Gauss-Newton model predicts a relative decrease below "
                f"ftol = {ftol:g}: the loss is flat to its evaluation noise"), True
    return "no decrease found (the damping grew without bound)", False


def _converged_step(losses, step_of, A, tols) -> str | None:
    """Why the fit stops after an accepted step, or None: `losses` ``(Φ before, Φ after)``,
    `step_of` ``(c, δ, |δ|)``, `tols` ``(ftol, xtol, dof, stat_tol)``."""
    (old, phi), (c, delta, step), (ftol, xtol, dof, stat_tol) = losses, step_of, tols
    if old - phi <= ftol * max(abs(old), 1e-300):
        return f"relative decrease below ftol = {ftol:g}"
    if step <= xtol * (np.linalg.norm(c) + xtol):
        return f"step below xtol = {xtol:g}"
    if dof is not None and old > 0 and old - phi <= 1e-4 * old:
        # near convergence only (the loss no longer falls): far from it σ̂ holds the
        # misfit, not the noise, and a damped first step can look small
        mahal = float(delta @ A @ delta) * dof / (2 * old)
        if mahal < stat_tol**2:
            return f"step below {stat_tol:g} standard deviations of the estimate ({np.sqrt(mahal):.2g})"
    return None


def levenberg_marquardt(residual_and_jacobian: Callable, params0, *, prior: Callable | None = None,
                        robust: float | None = None, max_iter: int = 50, ftol: float = 1e-10,
                        xtol: float = 1e-9, gtol: float = 1e-10, dof: int | None = None,
                        stat_tol: float = 1e-2, state: LMState | None = None,
                        callback: Callable | None = None, checkpoint: str | None = None,
                        checkpoint_extra: dict | None = None, max_step: float | None = None) -> LMResult:
    """Minimise ``Φ(c) = Σ ρ(|r_i(c)|) + R(c)`` (module docs).

    - `residual_and_jacobian(c)`: ``(r, J)`` as NumPy arrays (``r`` (n,), ``J`` (n, P)), or
      ``(r, J, aux)`` (the result's `aux` is that of its `params`); a non-finite ``r`` or
      ``J`` marks a point where the model failed.
    - `prior(c)`: ``(R, ∇R, ∇²R)`` or None.
    - `robust`: Huber's threshold ``k`` in units of the weighted residuals (None: least squares).
    - `dof`: the residual degrees of freedom; with it the fit also stops when an accepted
      step is below `stat_tol` posterior standard deviations, ``δᵀ A δ / σ̂² < stat_tol²``
      with ``σ̂² = 2Φ/dof``, and Φ fell by less than 1e-4 of itself (iterating further moves
      the estimate by less than a hundredth of its error bar).
    - Stops when the relative decrease of Φ over an accepted step is below `ftol`, the step
      is below ``xtol (|c| + xtol)``, or the scaled gradient is below `gtol`; after
      `max_iter` iterations (accepted or rejected) in this call otherwise. When no step
      decreases Φ, it has converged if Φ is flat to its evaluation noise (:func:`_stalled`).
    - `max_step`: a trust radius, the largest Euclidean norm of a step (a longer one is
      shortened to it): a model whose cost grows with the step (an integration through a
      huge deformation) is never tried far from the current point. None: no bound.
    - `state`: resume from an :class:`LMState`; `checkpoint`: write the state there after
      every accepted step (with the arrays of `checkpoint_extra`); `callback(info)`: called
      after every iteration with a dict
      (``iteration, loss, step, lam, accepted, seconds``).

    Raises :class:`FitError` when the model is not finite at the starting point. Ctrl-C
    ends the loop at once and returns the best iterate with ``interrupted=True``.
    """
    t0 = time.perf_counter()
    st = LMState(np.asarray(params0, float).ravel().copy()) if state is None else dataclasses.replace(
        state, params=np.asarray(state.params, float).copy(), losses=list(state.losses))

    evaluate = _evaluator(residual_and_jacobian, prior, robust)
    reason, converged, interrupted = f"max_iter = {max_iter} reached", False, False
    c = st.params
    A = r_cur = aux_cur = None
    try:
        cur = evaluate(c)
        if cur is None:
            raise FitError("the model is not finite at the starting point of the fit")
        phi, g, A, r_cur, aux_cur = cur
        st.begin(phi)
        for _ in range(int(max_iter)):
            if np.max(np.abs(g)) <= gtol * max(phi, 1.0):
                reason, converged = f"gradient below gtol = {gtol:g}", True
                break
            delta = _damped_step(A, g, st.lam, max_step)
            accepted, rho, trial = _trial(evaluate, c, delta, (phi, g, A))
            st.iteration += 1
            step = float(np.linalg.norm(delta)) if delta is not None else float("nan")
            if accepted:
                old, c = phi, c + delta
                phi, g, A, r_cur, aux_cur = trial
                st.accept(c, phi, rho)
                if checkpoint is not None:
                    st.save(checkpoint, **(checkpoint_extra or {}))
            else:
                st.reject()
            if callback is not None:
                callback({"iteration": st.iteration, "loss": phi, "step": step, "lam": st.lam,
                          "accepted": accepted, "seconds": time.perf_counter() - t0})
            if accepted:
                stop = _converged_step((old, phi), (c, delta, step), A, (ftol, xtol, dof, stat_tol))
                if stop is not None:
                    reason, converged = stop, True
                    break
            elif st.lam > 1e16:
                reason, converged = _stalled(A, g, phi, ftol)
                break
    except KeyboardInterrupt:
        reason, interrupted = f"interrupted at iteration {st.iteration} (the best iterate so far)", True
    st.params = c
    return LMResult(params=c.copy(), loss=float(st.losses[-1]) if st.losses else float("nan"), state=st,
                    reason=reason, converged=converged, interrupted=interrupted,
                    seconds=time.perf_counter() - t0, hessian=A, residuals=r_cur, aux=aux_cur)
