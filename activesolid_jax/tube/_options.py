"""The options of the tube solvers: one object, passed as ``options=`` to every front door."""

from __future__ import annotations

import equinox as eqx
import numpy as np

from .._core.domain import AbstractOptions
from ._rims import AbstractRim, Free

_SOLVERS = ("krylov", "dense")


class TubeOptions(AbstractOptions):
    """Options of the tube (a :class:`TubeGrid`).

    **Fields:**

    - `rims`: the mechanical conditions of rim 0 (``ξ2 = 0``) and rim 1 (``ξ2 = H``), a pair
      of :class:`Free` (the default), :class:`Traction` (dead load per unit Lagrangian
      length), :class:`Clamped` (held by a ring of a given circumference) or :class:`Mixed`;
      one condition stands for both rims. ``B > 1/2`` is required unless a rim is clamped.
    - `solver`: ``"krylov"`` (default: Newton–Krylov preconditioned by the per-mode Navier
      blocks, matrix-free gradients) or ``"dense"`` (an LU of the assembled collocation
      Jacobian; the small-grid reference).
    - `residual_tol`: gross-failure threshold of the isothermal map on its relative Beltrami
      residual, which includes the grid's truncation error (default 1e-1).
    - `refine`, `max_grid`: with `refine=True` the force balance is re-solved on doubled grids
      ``(2 n_s, 2 n_theta)`` until it is converged and resolved, `max_grid` ``(n_s, n_theta)``
      (default ``(128, 256)``) is reached, or the estimate stops falling; a grid on which it
      does not converge (or whose isothermal reference folds) is followed by the next one,
      from that grid's own start, a converged one by the interpolated solution (and, if Newton
      fails from there, again from the grid's own start). If the last grid fails, the finest
      converged solution is returned (``refinement_stop`` "finer grid failed"; docs/theory.md
      §3.5). Eager calls only; `g` and
      `density` may then be callables of the complex labels, and the rim data must be numbers
      or callables of ``ξ1`` (not arrays of one grid's nodes).
    """

    rims: tuple = (Free(), Free())
    solver: str = eqx.field(static=True, default="krylov")
    residual_tol: float | None = eqx.field(static=True, default=None)
    refine: bool = eqx.field(static=True, default=False)
    max_grid: tuple[int, int] = eqx.field(static=True, default=(128, 256))

    def __init__(self, rims=None, solver: str = "krylov", residual_tol: float | None = None, refine: bool = False,
                 max_grid: tuple[int, int] = (128, 256)):
        if rims is None or (isinstance(rims, str) and rims == "free"):
            rims = (Free(), Free())
        if isinstance(rims, AbstractRim):
            rims = (rims, rims)
        if not (isinstance(rims, (tuple, list)) and len(rims) == 2 and all(isinstance(r, AbstractRim) for r in rims)):
            raise TypeError("TubeOptions: `rims` must be one rim condition or a pair (rim 0, rim 1) of "
                            "Free(), Traction(t), Clamped(period, offset) or Mixed(weights, period, ...) (the rim "
                            f"conditions shared by every domain: activesolid_jax.Free, ...); got {rims!r}")
        self.rims = tuple(rims)
        self.solver = solver
        self.residual_tol = residual_tol
        self.refine = refine
        self.max_grid = tuple(max_grid) if isinstance(max_grid, list) else max_grid

    def __check_init__(self):
        if self.solver not in _SOLVERS:
            raise ValueError(f"TubeOptions: `solver` must be one of {_SOLVERS}, got {self.solver!r}")
        if self.residual_tol is not None and not (np.isfinite(self.residual_tol) and self.residual_tol > 0):
            raise ValueError(f"TubeOptions: `residual_tol` must be None or a positive number, got "
                             f"{self.residual_tol!r}")
        if not isinstance(self.refine, (bool, np.bool_)):
            raise TypeError(f"TubeOptions: `refine` must be a bool, got {self.refine!r}")
        mg = self.max_grid
        if not (isinstance(mg, tuple) and len(mg) == 2 and all(isinstance(n, (int, np.integer)) and not
                                                                isinstance(n, bool) and n > 0 for n in mg)):
            raise ValueError(f"TubeOptions: `max_grid` must be a pair of positive integers (n_s, n_theta), got {mg!r}")
