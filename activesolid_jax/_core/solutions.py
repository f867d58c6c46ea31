"""One solution type per problem, shared by every domain (no solver imports: the domain
packages import from here). Where a domain returns more than the common fields, the type here
is abstract and the domain defines its final subclass (no field is None on some domain)."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import lineax as lx
import optimistix as optx
from jaxtyping import Array, Complex

from .domain import AbstractMap


class BeltramiSolution(eqx.Module):
    """Result of a Beltrami solve.

    **Fields:**

    - `map`: the solution, a :class:`PeriodicMap` (affine part + periodic part) on the torus
      or a :class:`DiskMap` on the disk.
    - `result`: a ``lineax.RESULTS`` status; ``successful`` when the relative
      residual of the linear system is below ``max(100·rtol, 1e-12)``.
    - `num_steps`: on the torus, iterations on the finest grid (each one FFT pair), after
      the nested coarse-grid start; on the disk, GMRES cycles (of ``restart`` Krylov
      vectors) of the ``Δ_g`` solves (1 with ``DenseCollocation``).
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
    def resolution(self) -> Array:
        """Spectral-tail estimate of the truncation error of the map (``map.resolution()``)."""
        return self.map.resolution()

    @property
    def resolved(self) -> Array:
        """``resolution <= resolution_tol`` at the default tolerance (1e-6 in float64,
        1e-4 in float32); :func:`isothermal_coordinates` warns when this fails."""
        from .resolution import default_resolution_tol

        return self.resolution <= default_resolution_tol(self.residual.dtype)


class EquilibriumSolution(eqx.Module):
    """A force-balanced configuration (:func:`equilibrium`): the fields every domain returns.

    Abstract: each domain returns its own final subclass (``TorusEquilibriumSolution``,
    ``DiskEquilibriumSolution``), which adds what only that domain has; ``isinstance(sol,
    EquilibriumSolution)`` holds on every domain.

    **Fields:**

    - `w`: the physical configuration, the domain's map (``w.values`` are the node positions).
    - `stress`: tensile Cauchy stress σ, ``(*grid.shape, 2, 2)``; `pressure`: ``p = P(n)``;
      `total_stress`: ``σ - p I``; `density`: physical cell density ``n_ξ / det Dw`` (units ``n0``).
    - `residual`: the residual of the equations that are solved, ``max|Div P|`` relative to
      the tensile stress scale; `residual_tol`: the tolerance it met when ``converged``.
    - `result`: an ``optimistix.RESULTS`` status; `num_steps`: Newton steps (both attempts);
      `descent_steps`: L-BFGS steps of the energy-descent fallback (0 when Newton from the
      isothermal reference converged).
    - `resolution`: spectral-tail estimate of the truncation error of ``w``; `resolution_tol`
      its threshold (see :attr:`resolved`).
    """

    w: eqx.AbstractVar[AbstractMap]
    stress: eqx.AbstractVar[Array]
    pressure: eqx.AbstractVar[Array]
    total_stress: eqx.AbstractVar[Array]
    density: eqx.AbstractVar[Array]
    residual: eqx.AbstractVar[Array]
    result: eqx.AbstractVar[optx.RESULTS]
    num_steps: eqx.AbstractVar[Array]
    descent_steps: eqx.AbstractVar[Array]
    resolution: eqx.AbstractVar[Array]
    resolution_tol: eqx.AbstractVar[float]
    residual_tol: eqx.AbstractVar[float]

    @property
    def converged(self) -> Array:
        """Boolean array: ``result == optimistix.RESULTS.successful`` (the discrete force
        balance, and where the domain has a rim its condition, hold to tolerance)."""
        return self.result == optx.RESULTS.successful

    @property
    def resolved(self) -> Array:
        """Boolean array: ``resolution <= resolution_tol`` (the grid resolves ``w``)."""
        return self.resolution <= self.resolution_tol


class LinearSolution(eqx.Module):
    """Linearised response (:func:`linear_equilibrium`): the fields every domain returns.

    Abstract: each domain returns its own final subclass (``TorusLinearSolution``,
    ``DiskLinearSolution``).

    **Fields:** `displacement` ``(*grid.shape, 2)``, `total_stress` ``(*grid.shape, 2, 2)``
    (to linear order), `airy` (the Airy / isogonal potential θ), `resolution` (spectral-tail
    estimate of the truncation error of the displacement) and `resolution_tol`; the
    property `converged` says the linear solve succeeded.
    """

    displacement: eqx.AbstractVar[Array]
    total_stress: eqx.AbstractVar[Array]
    airy: eqx.AbstractVar[Array]
    resolution: eqx.AbstractVar[Array]
    resolution_tol: eqx.AbstractVar[float]

    @property
    def converged(self) -> Array:
        """The linear solve succeeded."""
        return jnp.asarray(True)

    @property
    def resolved(self) -> Array:
        """``resolution <= resolution_tol``."""
        return self.resolution <= self.resolution_tol
