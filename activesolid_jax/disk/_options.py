"""The options of the disk solvers: one object, passed as ``options=`` to every front door."""

from __future__ import annotations

import equinox as eqx
import numpy as np
from jaxtyping import Array, Float

from .._core.domain import AbstractOptions
from .._rims.conditions import AbstractRim as AbstractBoundary
from ._modes import AbstractDiskSolver


class DiskOptions(AbstractOptions):
    """Options of the disk (a :class:`DiskGrid`), for ``isothermal_coordinates``,
    ``beltrami_flow``, ``equilibrium``, ``linear_equilibrium`` and ``ActiveSolid(options=...)``.

    **Fields:**

    - `boundary`: the mechanical rim condition of the force balance: ``"free"`` (default) or
      one of :class:`Free` (with an optional rim cable ``line_tension``), :class:`Traction`
      (dead load per unit Lagrangian length), :class:`StressTraction` (follower load
      ``σ̄·n``), :class:`Clamped` (prescribed positions) and :class:`Mixed`. In
      ``ActiveSolid(options=...)`` it may also be a callable ``t ↦ boundary`` for rim data that
      change in time (the clamped part of the rim must not change). ``B > 1/2`` is required
      unless part of the rim is clamped.
    - `solver`: the collocation backend of every disk solve: :class:`KrylovCollocation`
      (default: per-Fourier-mode flat solves and preconditioned GMRES, matrix-free
      gradients) or :class:`DenseCollocation` (dense LU, the small-grid reference).
    - `normalization`: the gauge of the isothermal map and of the flow form: ``"natural"``
      (default, paper eq. natural_bcs: ``λ_g = 1`` on the rim, ``z(0) = 0``,
      ``arg ∂_ξ z(0) = 0``; the physical domain is an output) or ``"disk"`` (onto the unit
      disk; see :func:`disk_normalization`).
    - `residual_tol`: gross-failure threshold of the isothermal map on its relative Beltrami
      residual, which includes the grid's truncation error (default 1e-1).
    - `trace_rate`: the flow form's rim data ``Re ∂_z ż = trace_rate`` on ``∂Ω`` with the
      natural normalisation (``m_zz̄/4`` at the rim nodes; scalar or ``(n_theta,)``; default 0).
    - `refine`, `max_grid`: with `refine=True` the force balance is re-solved on doubled grids,
      from the interpolated coarse solution, until it is resolved, `max_grid` (default
      ``(128, 256)``) is reached, the estimate stops falling, or the diagnosis says no grid can
      resolve it (docs/theory.md "The free rim"). `g` and `density` may then be callables of ξ.
    """

    boundary: object = "free"
    solver: AbstractDiskSolver | None = None
    normalization: str = eqx.field(static=True, default="natural")
    residual_tol: float | None = eqx.field(static=True, default=None)
    trace_rate: float | Float[Array, " n_theta"] = 0.0
    refine: bool = eqx.field(static=True, default=False)
    max_grid: tuple[int, int] = eqx.field(static=True, default=(128, 256))

    def __check_init__(self):
        b = self.boundary
        if not (isinstance(b, AbstractBoundary) or (isinstance(b, str) and b == "free") or callable(b)):
            raise TypeError("DiskOptions: `boundary` must be 'free' or one of Free(), Traction(t), "
                            f"StressTraction(σ), Clamped(w_b), Mixed(mask, w_b, t) (or a callable t ↦ boundary "
                            f"in the dynamics); got {b!r}")
        if self.solver is not None and not isinstance(self.solver, AbstractDiskSolver):
            raise TypeError("DiskOptions: `solver` must be KrylovCollocation() or DenseCollocation(), got "
                            f"{type(self.solver).__name__} (Neumann() and GMRES() are the torus Beltrami solvers)")
        if self.normalization not in ("natural", "disk"):
            raise ValueError(f"DiskOptions: `normalization` must be 'natural' or 'disk', got {self.normalization!r}")
        if self.residual_tol is not None and not (np.isfinite(self.residual_tol) and self.residual_tol > 0):
            raise ValueError(f"DiskOptions: `residual_tol` must be None or a positive number, got "
                             f"{self.residual_tol!r}")
        if not isinstance(self.refine, (bool, np.bool_)):
            raise TypeError(f"DiskOptions: `refine` must be a bool, got {self.refine!r}")
        mg = self.max_grid
        if not (isinstance(mg, tuple) and len(mg) == 2 and all(isinstance(n, (int, np.integer)) and n > 0
                                                                for n in mg)):
            raise ValueError(f"DiskOptions: `max_grid` must be a pair of positive integers (n_r, n_theta), got {mg!r}")
