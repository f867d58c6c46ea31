"""One solution type per problem, shared by every domain (no solver imports: the domain
packages import from here). Fields that apply to one kind of domain only are None on the others."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import lineax as lx
import optimistix as optx
from jaxtyping import Array, Complex

from ._domain import AbstractMap


class BeltramiSolution(eqx.Module):
    """Result of a Beltrami solve.

    **Fields:**

    - `map`: the solution, a :class:`PeriodicMap` (affine part + periodic part) on the torus
      or a :class:`DiskMap` on the disk.
    - `result`: a ``lineax.RESULTS`` status; ``successful`` when the relative
      residual of the linear system is below ``max(100·rtol, 1e-12)``.
    - `num_steps`: iterations on the finest grid (each one FFT pair), after the
      nested coarse-grid start.
    - `residual`: relative residual ``‖(I - μS₀)ω - r‖/‖r‖``.
    """

    map: AbstractMap
    result: lx.RESULTS
    num_steps: Array
    residual: Array

    @property
    def values(self) -> Complex[Array, "n n"]:
        return self.map.values

    @property
    def converged(self) -> Array:
        """Boolean array: ``result == lineax.RESULTS.successful``."""
        return self.result == lx.RESULTS.successful

    @property
    def affine(self):
        """``(a, b)`` of ``z = a ξ + b ξ̄ + periodic`` on the torus; ``None`` on the disk (a disk
        map has no affine part: its node positions are the whole map)."""
        return self.map.affine

    @property
    def resolution(self) -> Array:
        """Spectral-tail estimate of the truncation error of the map (``map.resolution()``)."""
        return self.map.resolution()

    @property
    def resolved(self) -> Array:
        """``resolution <= resolution_tol`` at the default tolerance (1e-6 in float64,
        1e-4 in float32); :func:`isothermal_coordinates` warns when this fails."""
        from ._resolution import default_resolution_tol

        return self.resolution <= default_resolution_tol(self.residual.dtype)


class EquilibriumSolution(eqx.Module):
    """A force-balanced configuration (:func:`equilibrium`), on either domain.

    **Fields:**

    - `w`: the physical configuration, the domain's map (``w.values`` are the node positions;
      on the torus ``w.affine_matrix`` is the macroscopic deformation gradient F̄, on the
      disk ``w.boundary()`` is the tissue boundary).
    - `stress`: tensile Cauchy stress σ, ``(*grid.shape, 2, 2)``; `pressure`: ``p = P(n)``;
      `total_stress`: ``σ - p I``; `density`: physical cell density ``n_ξ / det Dw`` (units ``n0``).
    - `residual`: the residual of the equations that are solved, ``max|Div P|`` relative to
      the tensile stress scale (on the disk: at the interior nodes, without the θ-Nyquist
      component that the collocation replaces; see `truncation`); `residual_tol`: the
      tolerance it met when ``converged``.
    - `result`: an ``optimistix.RESULTS`` status; `num_steps`: Newton steps (both attempts);
      `descent_steps`: L-BFGS steps of the energy-descent fallback (0 when Newton from the
      isothermal reference converged).
    - `resolution`: spectral-tail estimate of the truncation error of ``w``; `resolution_tol`
      its threshold (see :attr:`resolved`).
    - Torus only (None on the disk): `mean_stress`, the area-averaged total Cauchy stress over
      the physical cell (zero with free periods; the homogenised stress when F̄ is imposed).
    - Disk only (None on the torus): `boundary_residual`, the max error of the boundary
      condition in the same units (clamped rows in units of length × stress scale),
      `multipliers`, the gauge multipliers (zero for balanced loads; on a free rim a net
      force that only truncation creates, part of `resolution`), `truncation`, the part of
      ``Div P`` that the collocation does not solve (its θ-Nyquist component and the force
      balance at the rim nodes, where the boundary condition stands instead; relative like
      `residual`: a truncation indicator, small when the grid resolves the solution), and
      `diagnosis`, a :class:`RimDiagnosis` of the rim and the interior (what limits the
      resolution; see docs/theory.md "The free rim"), computed when a converged solve is not
      resolved; `refinement` and `refinement_stop` (``refine=True``): the grid sequence with
      each step's ``(n_r, n_theta, resolution, converged)``, and why it stopped.
    """

    w: AbstractMap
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
    mean_stress: Array | None = None
    boundary_residual: Array | None = None
    multipliers: Array | None = None
    truncation: Array | None = None
    diagnosis: "RimDiagnosis | None" = None
    residual_tol: float | None = eqx.field(static=True, default=None)
    refinement: tuple | None = eqx.field(static=True, default=None)
    refinement_stop: str | None = eqx.field(static=True, default=None)

    @property
    def converged(self) -> Array:
        """Boolean array: ``result == optimistix.RESULTS.successful`` (the discrete force
        balance, and on the disk the boundary condition, hold to tolerance)."""
        return self.result == optx.RESULTS.successful

    @property
    def resolved(self) -> Array:
        """Boolean array: ``resolution <= resolution_tol`` (the grid resolves ``w``)."""
        return self.resolution <= self.resolution_tol


class LinearSolution(eqx.Module):
    """Linearised response (:func:`linear_equilibrium`), on either domain.

    **Fields:** `displacement` ``(*grid.shape, 2)``, `total_stress` ``(*grid.shape, 2, 2)``
    (to linear order), `airy` (the Airy / isogonal potential θ), `resolution` (spectral-tail
    estimate of the truncation error of the displacement) and `resolution_tol`.
    Torus only: `dilation` (the uniform strain ``e``; the displacement is ``e z + ∇θ``, its
    periodic part stored). Disk only: `conformal` (the conformal part ``ν`` of the
    conformal–isogonal decomposition, complex), `residual` and `result` of the collocated
    solve. The torus solve is a direct spectral inversion (``converged`` is True).
    """

    displacement: Array
    total_stress: Array
    airy: Array
    resolution: Array
    resolution_tol: float = eqx.field(static=True)
    dilation: Array | None = None
    conformal: Array | None = None
    residual: Array | None = None
    result: optx.RESULTS | None = None

    @property
    def converged(self) -> Array:
        """The linear solve succeeded (always, for the direct spectral solve of the torus)."""
        if self.result is None:
            return jnp.asarray(True)
        return self.result == optx.RESULTS.successful

    @property
    def resolved(self) -> Array:
        """``resolution <= resolution_tol``."""
        return self.resolution <= self.resolution_tol
