"""The options of the torus solvers: one object, passed as ``options=`` to every front door."""

from __future__ import annotations

import equinox as eqx
import numpy as np
from jaxtyping import Array, Float

from .._core.domain import AbstractOptions
from ._beltrami import AbstractBeltramiSolver


class TorusOptions(AbstractOptions):
    """Options of the torus (a :class:`PeriodicGrid`), for ``isothermal_coordinates``,
    ``beltrami_flow``, ``equilibrium``, ``linear_equilibrium`` and ``ActiveSolid(options=...)``.

    **Fields:**

    - `solver`: the linear solver of the Beltrami equation ``(I - μS₀)ω = r`` behind the
      isothermal map and the flow form: :class:`Neumann` (default) or :class:`GMRES`.
    - `macro_deformation`: the macroscopic deformation gradient ``F̄`` (2×2, ``det > 0``)
      imposed on the nonlinear force balance: the periods are then fixed and ``mean_stress``
      is the homogenised stress (docs/theory.md §3.2). Default None: free periods, zero
      macroscopic stress. In the dynamics a fixed ``F̄`` pins the cells on average. The linear
      theory has free periods only.
    - `gmres_restart`: Krylov subspace size per Newton step of the force balance (default 40).
    """

    solver: AbstractBeltramiSolver | None = None
    macro_deformation: Float[Array, "2 2"] | None = None
    gmres_restart: int = eqx.field(static=True, default=40)

    def __check_init__(self):
        if self.solver is not None and not isinstance(self.solver, AbstractBeltramiSolver):
            raise TypeError(f"TorusOptions: `solver` must be a torus Beltrami solver (Neumann, GMRES), got "
                            f"{type(self.solver).__name__}")
        if isinstance(self.gmres_restart, bool) or not isinstance(self.gmres_restart, (int, np.integer)) \
                or self.gmres_restart < 1:
            raise ValueError(f"TorusOptions: `gmres_restart` must be a positive integer, got {self.gmres_restart!r}")
