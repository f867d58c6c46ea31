"""Resolution diagnostics shared by the static solvers of both grids.

A solve can *converge* (its discrete equations hold to tolerance) on a grid too coarse for the
data, and then the discrete solution is not the continuum one. The two questions are reported
separately on every equilibrium:

- ``converged``: the force and boundary residuals of the collocated equations meet the
  solver's tolerance;
- ``resolved``: the spectral-tail estimate ``resolution`` of the truncation error is at most
  ``resolution_tol``.

The estimate extrapolates the decay of the solution's spectrum (on the torus, of its
periodic part) to the edge of the grid. With ``P_a`` the sharp spectral projection that keeps
the modes below the fraction ``a`` of the grid's wavenumbers (``grid.dealias(f, a)``; on the
disk, θ-modes and Chebyshev degrees alike), the tail above ``a`` is
``b(a) = max|f - P_a f| / max|f - mean f|``. For two cuts ``a_lo < a_hi`` near the top of the
spectrum (0.8 and 0.9 of ``grid.spectral_modes``, moved down on coarse grids so that each
band holds a mode below Nyquist), the band ratio ``r = b(a_hi)/b(a_lo) ≤ 1`` is the decay per
band, and

    resolution = 2 b(a_hi) √r,

the top band extrapolated half a band further, with a safety factor 2: a stand-in for the
truncation error ``max|w_n - w_∞| / max|w|``. A spectrum that does not decay (``r ≈ 1``)
gives ``2 b(a_hi)``. Against a two-grid check (the same metric solved at ``n`` and ``2n``)
on random metrics, torus 64² and disk 32×64, the estimate is typically within a factor 3
of the two-grid error and on the larger side on the torus; the tables are in
``benchmarks/RESULTS.md`` (``benchmarks/bench_robust.py``). On the disk the rigid-motion
multipliers of the free rim (a net force that only truncation can create) enter the
estimate too.
"""

from __future__ import annotations

import warnings

import equinox as eqx
import jax.numpy as jnp
from jax import lax
from jaxtyping import Array, Shaped

from .._errors import ResolutionError, ResolutionWarning  # noqa: F401  (re-exported)
from .tolerances import TOLERANCES
from .validate import is_concrete

#: default ``resolution_tol``: float64, float32 (``_tolerances.TOLERANCES["resolution"]``)
RESOLUTION_TOL = {64: TOLERANCES["resolution"][0], 32: TOLERANCES["resolution"][1]}


def default_resolution_tol(dtype) -> float:
    return RESOLUTION_TOL[jnp.finfo(dtype).bits]


def tail_fractions(grid) -> tuple[float, float]:
    """The two spectral cuts ``(a_lo, a_hi)`` of the estimate: 0.8 and 0.9 of the grid's
    wavenumbers, lowered on coarse grids so that the top band keeps a mode below Nyquist."""
    m = grid.spectral_modes
    hi = min(0.9, 1.0 - 1.5 / m)
    return hi - max(0.1, 1.0 / m), hi


@eqx.filter_jit
def spectral_tail(grid, values: Shaped[Array, "*grid"], scale=None) -> Array:
    """The resolution estimate of a (real or complex) nodal field: ``2 b_hi √(b_hi/b_lo)``
    (module docstring), relative to `scale` (default ``max|f - mean f|``; on the torus pass
    the periodic part of ``w`` and the size of ``w``). A diagnostic: no gradient flows
    through it."""
    f = lax.stop_gradient(jnp.asarray(values))
    lo, hi = tail_fractions(grid)
    b_lo = jnp.max(jnp.abs(f - grid.dealias(f, lo)))
    b_hi = jnp.max(jnp.abs(f - grid.dealias(f, hi)))
    ratio = jnp.where(b_lo > 0, jnp.minimum(b_hi / jnp.where(b_lo > 0, b_lo, 1.0), 1.0), 1.0)
    if scale is None:
        scale = jnp.max(jnp.abs(f - jnp.mean(f)))
    scale = lax.stop_gradient(scale)
    return 2.0 * b_hi * jnp.sqrt(ratio) / jnp.where(scale > 0, scale, 1.0)


def report_resolution(where: str, grid, converged, estimate, tol, require_resolved: bool, diagnosis=None) -> None:
    """Eagerly: warn (or raise :class:`ResolutionError` with ``require_resolved``) when a converged solve
    is not resolved. Under ``jit`` nothing is raised; the fields carry the verdict. With a
    `diagnosis` (:class:`~activesolid_jax._rims.diagnosis.RimDiagnosis`) the message names the cause, and
    recommends a finer grid only where one can help."""
    if not (is_concrete(converged) and is_concrete(estimate)):
        return
    if not bool(converged) or float(estimate) <= tol:
        return
    shape = tuple(2 * s for s in grid.shape)
    msg = (f"{where}: converged, but not resolved on the {grid.shape[0]}×{grid.shape[1]} grid: spectral-tail "
           f"estimate {float(estimate):.1e} > resolution_tol {tol:.0e}; ")
    if diagnosis is not None and diagnosis.refinement_cannot_converge:
        msg += diagnosis.message()
    elif diagnosis is not None:
        msg += f"{diagnosis.message()}; try a {shape[0]}×{shape[1]} grid (or refine=True)"
    else:
        msg += f"try a {shape[0]}×{shape[1]} grid"
    if require_resolved:
        raise ResolutionError(msg)
    warnings.warn(msg, ResolutionWarning, stacklevel=3)


def interpolate_field(coarse, fine, f):
    """A nodal field ``(*coarse.shape, *rest)`` of `coarse` at the nodes of `fine`, by the
    grid's spectral interpolation (the refinement of a solve onto a doubled grid); scalars and
    fields of another shape are returned as they are (a constant is the same on every grid)."""
    import jax.numpy as jnp

    f = jnp.asarray(f)
    n = len(coarse.shape)
    if f.ndim < n or f.shape[:n] != tuple(coarse.shape):
        return f
    rest = f.shape[n:]
    flat = f.reshape(tuple(coarse.shape) + (-1,))
    pts = fine.xi.ravel()
    cols = [coarse.interpolate(flat[..., k], pts).reshape(fine.shape) for k in range(flat.shape[-1])]
    out = jnp.stack(cols, -1).reshape(tuple(fine.shape) + rest)
    return out if jnp.iscomplexobj(f) else jnp.real(out).astype(f.dtype)
