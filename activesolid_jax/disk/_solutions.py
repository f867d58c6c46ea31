"""The solution objects of the disk's force balance and linear theory (the fields every domain
returns, and the disk's own: the rim's residual, multipliers, truncation and diagnosis).
"""

from __future__ import annotations


import equinox as eqx
import optimistix as optx
from jaxtyping import Array

from .._errors import ConvergenceError  # noqa: F401
from ._grid import DiskMap
from .._core.solutions import EquilibriumSolution, LinearSolution
from .._rims.conditions import AbstractRim, Clamped, Free, Mixed, StressTraction, Traction  # noqa: F401
from ._rims import _boundary_field  # noqa: F401  (registers the disk's rim resolvers)


# --------------------------------------------------------------- solution types
class DiskEquilibriumSolution(EquilibriumSolution):
    """The force balance on the disk (:func:`equilibrium`): the fields of
    :class:`EquilibriumSolution` (`residual` at the interior nodes, without the θ-Nyquist
    component that the collocation replaces) and

    - `boundary_residual`: the max error of the rim condition in the same units (clamped rows
      in units of length × stress scale);
    - `multipliers`: the gauge multipliers (zero for balanced loads; on a free rim a net force
      that only truncation creates, part of `resolution`);
    - `truncation`: the part of ``Div P`` that the collocation does not solve (its θ-Nyquist
      component and the force balance at the rim nodes, where the rim condition stands
      instead; relative like `residual`: a truncation indicator, small when the grid resolves
      the solution);
    - `integrated_residual`: the residual of the integration-preconditioned equations: the
      flat Navier inverse ``P₀⁻¹`` (the linearised collocation operator of a flat, uniform
      disk, inverted exactly per Fourier pair) applied to the whole collocation residual, a
      displacement, over ``max|w|``: an estimate of the relative correction to ``w`` that the
      residual still asks for (it tracked the true error within 1.3× on stopped solves). Its roundoff floor stays near eps on every grid (1e-15 to
      4e-15 from 32×64 to 256×512), where `residual`'s grows like ``eps n_r⁴`` (2e-10 to
      9e-7); docs/theory.md "The disk's residual floor";
    - `diagnosis`: a :class:`RimDiagnosis` of the rim and the interior (what limits the
      resolution; docs/theory.md "The free rim"), computed when a converged solve is not
      resolved or a solve failed, else None;
    - `refinement`, `refinement_stop` (``DiskOptions(refine=True)``): the grid sequence with
      each step's ``(n_r, n_theta, resolution, converged)``, and why it stopped; else None.

    ``w.boundary()`` is the tissue's rim.
    """

    w: DiskMap
    stress: Array
    pressure: Array
    total_stress: Array
    density: Array
    residual: Array
    result: optx.RESULTS
    num_steps: Array
    descent_steps: Array
    resolution: Array
    resolution_tol: float = eqx.field(static=True)
    residual_tol: float = eqx.field(static=True)
    boundary_residual: Array
    multipliers: Array
    truncation: Array
    integrated_residual: Array | None = None
    diagnosis: object = None
    refinement: tuple | None = eqx.field(static=True, default=None)
    refinement_stop: str | None = eqx.field(static=True, default=None)


class DiskLinearSolution(LinearSolution):
    """The linearised response on the disk (:func:`linear_equilibrium`): the fields of
    :class:`LinearSolution` and `conformal` (the conformal part ``ν`` of the
    conformal–isogonal decomposition, complex), `residual` and `result` of the collocated
    solve."""

    displacement: Array
    total_stress: Array
    airy: Array
    resolution: Array
    resolution_tol: float = eqx.field(static=True)
    conformal: Array
    residual: Array
    result: optx.RESULTS

    @property
    def converged(self) -> Array:
        """The collocated linear solve succeeded."""
        return self.result == optx.RESULTS.successful
