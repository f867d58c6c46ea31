"""Globalised Newton–Krylov for the force balance on both grids.

Plain Newton from the isothermal reference overshoots on ordinary random tension metrics
(max|μ| ≈ 0.4): the first full step folds the configuration and the iteration diverges.
:class:`DampedNewton` is Newton's method on the (preconditioned) collocation residual ``R``
with a backtracking Armijo line search on the merit function ``½‖R‖²``: the Newton direction
``-J⁻¹R`` (one matrix-free Krylov solve) is a descent direction of the merit, so the step is
halved until the merit decreases by a fixed fraction of the predicted amount. Rejected
trial steps cost one residual evaluation each, not a Krylov solve. Far from the solution
the iteration moves along the Newton direction by a safe fraction; near it the full step
is accepted and convergence is quadratic, as for plain Newton. A run that rejects
`max_backtracks` trial steps in a row (a step shorter than ``2^-max_backtracks`` of the
Newton step) stops at once instead of running to ``max_steps``; the caller's residual
test then decides between "converged to the roundoff floor" and divergence (the
force-balance solvers report ``nonlinear_divergence`` for the latter).

It is an ``optimistix.AbstractGaussNewton`` (``NewtonDescent`` + ``BacktrackingArmijo``),
so ``optimistix.root_find`` drives it and ``ImplicitAdjoint`` differentiates the root as
before (one transposed Krylov solve; no iteration is unrolled).
"""

from __future__ import annotations

from typing import Any, Callable

import equinox as eqx
import jax
import lineax as lx
import optimistix as optx
from jax import lax

from .._errors import check_converged


# An inexact Newton step is accepted when its Krylov solve reduced the linear residual to
# this fraction of max|R| (any fraction < 1 gives a descent direction of ½‖R‖²; the line
# search does the rest). Without it, a Krylov solve that stalls at 1e-5 on a stiff first
# step aborted the whole nonlinear solve: the "stops after one step" failure on random metrics.
_NEWTON_STEP_ACCEPT = 1e-2


def _silent(**kwargs):
    del kwargs


class _ArmijoGaussNewton(optx.AbstractGaussNewton):
    """The iteration: optimistix's Gauss–Newton machinery with a Newton descent (a square
    system, so the Gauss–Newton step is the Newton step) and a backtracking Armijo search."""

    rtol: float
    atol: float
    norm: Callable
    descent: optx.NewtonDescent
    search: optx.BacktrackingArmijo
    verbose: Any


class DampedNewton(optx.AbstractRootFinder):
    """Newton's method with a backtracking Armijo line search on ``½‖R‖²``.

    **Arguments:** `rtol`, `atol` (optimistix's Cauchy termination on the step and on the
    residual), `linear_solver` (the Krylov solver of each Newton step), `max_backtracks`
    (consecutive rejected trial steps before the iteration stops; see the module docs),
    `norm` (default max-norm).

    A root finder (not a least-squares solver), so ``optimistix.root_find`` differentiates
    it through the root condition ``R(y) = 0``: the implicit adjoint is one transposed
    Krylov solve with ``∂R/∂y``, not with the normal equations (which would square the
    condition number: measured 33× the forward solve for the torus at 128²).
    """

    rtol: float
    atol: float
    norm: Callable
    max_backtracks: int
    _gn: _ArmijoGaussNewton

    def __init__(self, rtol: float, atol: float, linear_solver: lx.AbstractLinearSolver, *,
                 max_backtracks: int = 10, norm: Callable = optx.max_norm):
        self.rtol = rtol
        self.atol = atol
        self.norm = norm
        self.max_backtracks = max_backtracks
        self._gn = _ArmijoGaussNewton(rtol, atol, norm, optx.NewtonDescent(linear_solver=linear_solver),
                                      optx.BacktrackingArmijo(decrease_factor=0.5, slope=1e-4), _silent)

    def init(self, fn, y, args, options, f_struct, aux_struct, tags):
        return self._gn.init(fn, y, args, options, f_struct, aux_struct, tags)

    def step(self, fn, y, args, options, state, tags):
        return self._gn.step(fn, y, args, options, state, tags)

    def terminate(self, fn, y, args, options, state, tags):
        # A stalled line search stops the iteration at once. It is reported as success:
        # at the roundoff floor no trial step can decrease the merit either, so only the
        # caller's own residual test (both force-balance cores apply one) can tell "converged
        # to the floor" from "stuck far from a root"; the cores then report divergence.
        done, result = self._gn.terminate(fn, y, args, options, state, tags)
        stuck = state.num_steps_since_acceptance >= self.max_backtracks
        return done | stuck, result

    def postprocess(self, fn, y, aux, args, options, state, tags, result):
        return self._gn.postprocess(fn, y, aux, args, options, state, tags, result)


def _check_reference(x, finite):
    """Raise (eagerly) or ``error_if`` (under jit) when the starting configuration is not finite:
    the discrete isothermal reference of `g` folds (``det Dz ≤ 0`` at a node), which happens when
    the grid does not resolve `g` (e.g. a random metric with max|μ| = 0.9 on 16²)."""
    msg = ("equilibrium: the isothermal reference z of `g` folds on this grid (det Dz <= 0 at some node, so the "
           "conformal factor is undefined): the grid does not resolve `g`; use a finer grid or a smoother `g`")
    return check_converged(x, finite, msg)


def _stop(tree):
    """``lax.stop_gradient`` on the array leaves of a pytree (an EOS may hold callables)."""
    return jax.tree_util.tree_map(lambda x: lax.stop_gradient(x) if eqx.is_array(x) else x, tree)
