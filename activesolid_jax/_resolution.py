"""Resolution diagnostics shared by the static solvers of both grids.

A solve can *converge* (its discrete equations hold to tolerance) on a grid too coarse for the
data, and then the discrete solution is not the continuum one. The two questions are reported
separately on every equilibrium:

- ``converged``: the force and boundary residuals of the collocated equations meet the
  solver's tolerance;
- ``resolved``: the spectral-tail estimate ``resolution`` of the truncation error is at most
  ``resolution_tol``.

The estimate is the relative size of the top fifth of the spectrum of the solution (on the
torus, of its periodic part),

    resolution = max|w - P_{0.8} w| / max|w - mean(w)|,

with ``P_{0.8}`` the sharp spectral projection of the grid that keeps the modes below 0.8 of
the Nyquist wavenumber (``grid.dealias(f, 0.8)``; on the disk, Chebyshev degrees below 0.8 of
the maximum as well). For a spectrally converging solution the last band decays like the
truncation error, so the estimate is a conservative (larger) stand-in for
``max|w_n - w_∞| / max|w|``. Against a two-grid check on random metrics (torus 64², disk
32×64), it agreed on about 9 cases in 10, and every listed disagreement was on the
safe side: "not resolved" where the two-grid error was just below the tolerance
(``benchmarks/bench_robust.py``, tables in ``benchmarks/RESULTS.md``). On the disk the rigid-motion multipliers of the free rim (a net
force that only truncation can create) enter the estimate too.
"""

from __future__ import annotations

import warnings

import jax.numpy as jnp
from jaxtyping import Array, Shaped

from ._validate import is_concrete

#: default ``resolution_tol``: float64, float32
RESOLUTION_TOL = {64: 1e-6, 32: 1e-4}


class ResolutionWarning(UserWarning):
    """A solve converged but its spectral-tail estimate exceeds ``resolution_tol``."""


def default_resolution_tol(dtype) -> float:
    return RESOLUTION_TOL[jnp.finfo(dtype).bits]


class ResolutionError(ValueError):
    """Raised with ``require_resolved=True`` when a converged solve is not resolved."""


TAIL_FRACTION = 0.8


def spectral_tail(grid, values: Shaped[Array, "*grid"], scale=None) -> Array:
    """``max|f - P_{0.8} f| / scale`` of a (real or complex) nodal field, ``scale`` defaulting
    to ``max|f - mean f|`` (on the torus pass the periodic part of ``w`` and the size of ``w``)."""
    f = jnp.asarray(values)
    tail = f - grid.dealias(f, TAIL_FRACTION)
    if scale is None:
        scale = jnp.max(jnp.abs(f - jnp.mean(f)))
    return jnp.max(jnp.abs(tail)) / jnp.where(scale > 0, scale, 1.0)


def report_resolution(where: str, grid, converged, estimate, tol, require_resolved: bool) -> None:
    """Eagerly: warn (or raise :class:`ResolutionError` with ``require_resolved``) when a converged solve
    is not resolved. Under ``jit`` nothing is raised; the fields carry the verdict."""
    if not (is_concrete(converged) and is_concrete(estimate)):
        return
    if not bool(converged) or float(estimate) <= tol:
        return
    shape = tuple(2 * s for s in grid.shape)
    msg = (f"{where}: converged, but not resolved on the {grid.shape[0]}×{grid.shape[1]} grid: spectral-tail "
           f"estimate {float(estimate):.1e} > resolution_tol {tol:.0e}; try a {shape[0]}×{shape[1]} grid")
    if require_resolved:
        raise ResolutionError(msg)
    warnings.warn(msg, ResolutionWarning, stacklevel=3)
