"""Lagrangian labels of observed points: the inverse of a domain map by Newton in the labels (a 2×2
solve per point), and the least-squares label of a track given the model's maps.
"""

from __future__ import annotations


import jax
import jax.numpy as jnp
import lineax as lx
import optimistix as optx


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
