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
Newton step) stops at once with ``nonlinear_divergence`` instead of running to
``max_steps``.

It is an ``optimistix.AbstractGaussNewton`` (``NewtonDescent`` + ``BacktrackingArmijo``),
so ``optimistix.root_find`` drives it and ``ImplicitAdjoint`` differentiates the root as
before (one transposed Krylov solve; no iteration is unrolled).
"""

from __future__ import annotations

from typing import Any, Callable

import jax.numpy as jnp
import lineax as lx
import optimistix as optx


# An inexact Newton step is accepted when its Krylov solve reduced the linear residual to
# this fraction of max|R| (any fraction < 1 gives a descent direction of ½‖R‖²; the line
# search does the rest). Without it, a Krylov solve that stalls at 1e-5 on a stiff first
# step aborted the whole nonlinear solve: the "stops after one step" failure on random metrics.
_NEWTON_STEP_ACCEPT = 1e-2


def _silent(**kwargs):
    del kwargs


class DampedNewton(optx.AbstractGaussNewton):
    """Newton's method with a backtracking Armijo line search on ``½‖R‖²``.

    **Arguments:** `rtol`, `atol` (optimistix's Cauchy termination on the step and on the
    residual), `linear_solver` (the Krylov solver of each Newton step), `max_backtracks`
    (consecutive rejected trial steps before the solve is declared divergent),
    `norm` (default max-norm).
    """

    rtol: float
    atol: float
    norm: Callable
    descent: optx.NewtonDescent
    search: optx.BacktrackingArmijo
    verbose: Any
    max_backtracks: int

    def __init__(self, rtol: float, atol: float, linear_solver: lx.AbstractLinearSolver, *,
                 max_backtracks: int = 10, norm: Callable = optx.max_norm):
        self.rtol = rtol
        self.atol = atol
        self.norm = norm
        self.descent = optx.NewtonDescent(linear_solver=linear_solver)
        self.search = optx.BacktrackingArmijo(decrease_factor=0.5, slope=1e-4)
        self.verbose = _silent
        self.max_backtracks = max_backtracks

    def terminate(self, fn, y, args, options, state, tags):
        done, result = super().terminate(fn, y, args, options, state, tags)
        stuck = state.num_steps_since_acceptance >= self.max_backtracks
        result = optx.RESULTS.where(stuck & jnp.invert(done), optx.RESULTS.nonlinear_divergence, result)
        return done | stuck, result
