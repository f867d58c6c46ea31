"""The solution object of the tube's force balance: the fields every domain returns, both rims'
residual and the translation multipliers, the refinement record and the rim diagnosis.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import optimistix as optx

from .._core.solutions import EquilibriumSolution
from ._grid import TubeMap


class TubeEquilibriumSolution(EquilibriumSolution):
    """The force balance on the tube (:func:`equilibrium`): the fields of
    :class:`EquilibriumSolution`, `boundary_residual` (the rim-row error in the units of
    `residual`) and `multipliers` (the two translation multipliers ``λ``, the net force that
    truncation leaves on a tube with no clamp; zero in the continuum, part of `resolution`).
    ``w.period`` is the physical circumference. With ``TubeOptions(refine=True)``,
    `refinement` lists the grids as ``(n_s, n_theta, resolution, converged)`` and
    `refinement_stop` says why it stopped ("resolved", "stalled", "grid limit", "finer grid
    failed": the finest converged solution, "cannot converge": the diagnosis says no grid
    resolves it, or "not converged"); the solution lives on its grid (``w.grid``). An
    unresolved or failed eager solve carries `diagnosis`, the
    :class:`~activesolid_jax._rims.diagnosis.RimDiagnosis` of a free rim that crosses itself, else of the
    free rim with the smaller surface-stability margin (:mod:`activesolid_jax.tube._diagnosis`);
    None otherwise."""

    w: TubeMap
    stress: jnp.ndarray
    pressure: jnp.ndarray
    total_stress: jnp.ndarray
    density: jnp.ndarray
    residual: jnp.ndarray
    result: optx.RESULTS
    num_steps: jnp.ndarray
    descent_steps: jnp.ndarray
    resolution: jnp.ndarray
    resolution_tol: float = eqx.field(static=True)
    residual_tol: float = eqx.field(static=True)
    boundary_residual: jnp.ndarray
    multipliers: jnp.ndarray
    refinement: tuple | None = eqx.field(static=True, default=None)
    refinement_stop: str | None = eqx.field(static=True, default=None)
    diagnosis: object = None
