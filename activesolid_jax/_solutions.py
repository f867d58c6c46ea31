"""Solution types shared by the torus and disk solvers (no solver imports: both grids'
modules import from here, so there is no import cycle between them)."""

from __future__ import annotations

import equinox as eqx
import lineax as lx
from jaxtyping import Array, Complex

from ._disk import DiskMap
from ._maps import PeriodicMap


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

    map: PeriodicMap | DiskMap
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
        return self.map.affine if isinstance(self.map, PeriodicMap) else None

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
