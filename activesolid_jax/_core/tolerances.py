"""Every default tolerance of the solvers, per dtype, in one place.

``tolerance(name, dtype)`` returns the float64 or the float32 entry of :data:`TOLERANCES`.
Relative tolerances unless noted. The float32 entries sit a few decades above float32's
roundoff (``1.2e-7``); the float64 ones above the roundoff floors measured on the tests'
grids. Options that a user passes explicitly (``rtol=``, ``solver=GMRES(rtol=...)``,
``resolution_tol=``) override these.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

#: name: (float64, float32, what it is)
TOLERANCES: dict[str, tuple[float, float, str]] = {
    # resolution verdict (all static solutions and trajectories)
    "resolution": (1e-6, 1e-4, "default resolution_tol: largest spectral-tail estimate that counts as resolved"),
    # torus Beltrami solves
    "beltrami_rtol": (1e-13, 2e-6, "torus Neumann/GMRES Beltrami iteration"),
    "beltrami_residual_floor": (1e-12, 1e-4, "torus Beltrami acceptance floor (100 × the iteration's rtol above it)"),
    # disk Beltrami solves
    "disk_krylov_rtol": (1e-11, 1e-5, "KrylovCollocation linear solves (disk Beltrami and Newton adjoints)"),
    "disk_integrate_accept": (1e-9, 1e-4, "disk gradient integration: accepted GMRES floor"),
    # torus force balance
    "torus_newton_rtol": (1e-11, 1e-5, "torus Newton step size"),
    "torus_newton_step_rtol": (1e-7, 1e-3, "torus inexact Newton step (GMRES)"),
    "torus_adjoint_rtol": (1e-10, 1e-4, "torus implicit adjoint (GMRES)"),
    "torus_force_tol": (1e-9, 1e-4, "torus acceptance: relative force residual"),
    # disk force balance
    "disk_newton_rtol": (1e-8, 1e-4, "disk Newton step size"),
    "disk_newton_step_rtol": (1e-8, 1e-4, "disk inexact Newton step (FloorGMRES)"),
    "disk_adjoint_accept": (1e-7, 1e-3, "disk implicit adjoint: accepted GMRES floor"),
    "disk_force_tol": (1e-9, 1e-4, "disk acceptance: relative collocation residual (or 10 eps n_r^4)"),
    "disk_linear_rtol": (1e-10, 1e-5, "disk linearised equilibrium (Newton on a linear problem)"),
    "disk_tracking_tol": (1e-8, 1e-4, "disk tracked force balance (GMRES per ODE evaluation)"),
    # dynamics: the default PIDController of simulate/integrate (float32: above the noise of
    # the static solves inside each evaluation, which a tighter controller cannot resolve)
    "dynamics_rtol": (1e-8, 1e-5, "default PIDController rtol of simulate/integrate"),
    "dynamics_atol": (1e-10, 1e-6, "default PIDController atol of simulate/integrate"),
    # energy-descent fallback (both grids)
    "descent_tol": (1e-8, 1e-5, "L-BFGS energy descent (rtol = atol)"),
}


def is_double(dtype) -> bool:
    """Whether `dtype` is a 64-bit (float64 / complex128) type."""
    return jnp.finfo(dtype).bits == 64


def tolerance(name: str, dtype) -> float:
    """The default tolerance `name` (a key of :data:`TOLERANCES`) for `dtype`."""
    f64, f32, _ = TOLERANCES[name]
    return f64 if is_double(dtype) else f32


def collocation_floor(name: str, dtype, n: int, factor: float = 0.25) -> float:
    """The tolerance `name` for `dtype`, or the roundoff floor of a collocated operator with
    `n` Chebyshev nodes, ``factor · eps · n⁴`` (second derivatives near the end of a
    Chebyshev grid amplify roundoff by ``~n⁴``), whichever is larger. Used where a Krylov
    solve accepts the floor it stagnates at: in float32 the disk map's tangent solves stall at
    a relative residual of 6e-4 on 16×32 and 2e-2 on 32×64 (``0.07`` and ``0.2 × eps n_r⁴``),
    while the tangent itself is within 3e-4 of float64. In float64 this is the table's entry
    up to ``n ≈ 80``."""
    eps = float(jnp.finfo(dtype).eps)
    return max(tolerance(name, dtype), factor * eps * float(n) ** 4)


class SolveControls(eqx.Module):
    """How a static solve runs and what it reports: the solver keywords of
    :func:`activesolid_jax.equilibrium` (`rtol`, `max_steps`, `throw`, `resolution_tol`,
    `require_resolved`, `fallback`), gathered into one object for the domains' solvers. None
    picks the per-dtype default of :data:`TOLERANCES`."""

    rtol: float | None = eqx.field(default=None, static=True)
    max_steps: int = eqx.field(default=50, static=True)
    throw: bool = eqx.field(default=True, static=True)
    resolution_tol: float | None = eqx.field(default=None, static=True)
    require_resolved: bool = eqx.field(default=False, static=True)
    fallback: bool | None = eqx.field(default=None, static=True)

    def newton_rtol(self, name: str, dtype) -> float:
        """`rtol`, or the default ``tolerance(name, dtype)``."""
        return tolerance(name, dtype) if self.rtol is None else self.rtol

    def resolution(self, dtype) -> float:
        """`resolution_tol`, or the default of `dtype`."""
        return float(tolerance("resolution", dtype) if self.resolution_tol is None else self.resolution_tol)
