"""Linearised statics on the torus: the Navier form and the Airy biharmonic
(paper Sect. "Linearized theory", eqs. navier, PN_condition, Airy_linear,
Airy_stress_continuum).

Fields are functions of the isothermal reference coordinates ``z``, sampled on a
:class:`PeriodicGrid` whose coordinates are taken to be ``z``. Sources are
``log λ_g`` and the density excess ``δn = n(z)/n0 - 1``.

**Sign conventions (corrected, see docs/theory.md §2).** With the physical density
``n(r) = n_ξ/det(∂r/∂ξ)`` a density excess *raises* the pressure, and the
linearised force balance derived from the stress–metric relation is

    Δu + (2B - 1) ∇(∇·u) = 2 ∇(B δn - log λ_g),                      (Navier)

    u = ∇θ + ν,  Δθ = -(1 - 1/(2B)) ∇·ν + δn - log λ_g / B + C,       (PN)

    Δ²θ = Δδn - Δ log λ_g / B = Δδn + λ_g² K_g / B,                   (Airy)

    σ^tot = p0 (∂α∂β θ - Δθ δαβ).                                     (Airy stress)

The paper prints ``-2∇(Bδn + log λ)`` in eq. navier and ``Δδn - K_g/B`` in eq.
Airy_linear; both signs are inconsistent with its own eq. PN_condition and with
the nonlinear theory (our tests compare the two to O(ε²)). On the torus the only
periodic conformal fields are constants, and with free periods the affine part
of ``ν`` is the uniform dilation ``ν = e z`` with ``e = mean(Bδn - log λ)/(2B - 1)``
that makes the mean stress vanish.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._grid import PeriodicGrid
from .._core.resolution import default_resolution_tol, report_resolution, spectral_tail
from .._core.solutions import LinearSolution
from .._core.stress import airy_stress
from .._core.validate import _fail, check_scalar_field


class TorusLinearSolution(LinearSolution):
    """The linearised response on the torus (:func:`linear_equilibrium`): the fields of
    :class:`LinearSolution` and `dilation`, the uniform strain ``e`` of ``u = e z + ∇θ``
    (`displacement` stores the periodic part ``∇θ``). The solve is a direct spectral
    inversion (``converged`` is True)."""

    displacement: Array
    total_stress: Array
    airy: Array
    resolution: Array
    resolution_tol: float = eqx.field(static=True)
    dilation: Array





def _check_B(B):
    B = jnp.asarray(B)
    return _fail(B, ~(B > 0.5), "`bulk_modulus` must be > 1/2 for the free-period linear problem")


def navier_displacement(
    grid: PeriodicGrid, log_lambda, delta_n, bulk_modulus
) -> tuple[Array, Float[Array, "n n 2"]]:
    """Solve the Navier form (corrected eq. navier) for the periodic displacement.

    Returns ``(e, u)``: the uniform dilation ``e`` fixed by zero mean stress and the
    zero-mean periodic displacement ``u`` of shape ``(*grid.shape, 2)``.
    """
    B = _check_B(bulk_modulus)
    ll = check_scalar_field(grid, log_lambda, "log_lambda")
    dn = check_scalar_field(grid, delta_n, "delta_n")
    src = B * dn - ll
    # Fourier: -(|k|² I + (2B-1) k kᵀ) û = 2 i k ŝ  ⇒  û = -2 i k ŝ / (2B |k|²)
    k1, k2 = grid.wavenumbers
    kk = k1**2 + k2**2
    inv = jnp.where(kk == 0, 0.0, 1.0 / jnp.where(kk == 0, 1.0, kk))
    sh = grid.fft(src)
    coef = -2j * sh * inv / (2 * B)
    u = jnp.real(grid.ifft(jnp.stack([k1 * coef, k2 * coef], -1)))
    e = jnp.mean(src) / (2 * B - 1)
    return e, u


def airy_source(grid: PeriodicGrid, log_lambda, delta_n, bulk_modulus) -> Float[Array, "n n"]:
    """Right-hand side ``Δδn - Δ log λ_g / B`` of the Airy biharmonic (corrected eq. Airy_linear)."""
    ll = check_scalar_field(grid, log_lambda, "log_lambda")
    dn = check_scalar_field(grid, delta_n, "delta_n")
    return grid.laplacian(dn) - grid.laplacian(ll) / bulk_modulus


def solve_biharmonic(grid: PeriodicGrid, source) -> Float[Array, "n n"]:
    """Zero-mean periodic solution of ``Δ²θ = source - mean(source)``."""
    return grid.inverse_laplacian(grid.inverse_laplacian(source))


def torus_linear_equilibrium(grid: PeriodicGrid, log_lambda, delta_n, bulk_modulus, p0=1.0, *,
                             resolution_tol: float | None = None,
                             require_resolved: bool = False) -> TorusLinearSolution:
    """Linearised free-period equilibrium via the Airy function: ``u = e z + ∇θ`` (corrected
    eq. Airy_linear, docs/theory.md §2).

    `resolution_tol`, `require_resolved`: as in :func:`equilibrium` (a displacement the
    grid does not resolve warns, or raises with `require_resolved`)."""
    B = _check_B(bulk_modulus)
    ll = check_scalar_field(grid, log_lambda, "log_lambda")
    dn = check_scalar_field(grid, delta_n, "delta_n")
    theta = solve_biharmonic(grid, airy_source(grid, ll, dn, B))
    e = jnp.mean(B * dn - ll) / (2 * B - 1)
    u = grid.gradient(theta)
    tol = default_resolution_tol(u.dtype) if resolution_tol is None else float(resolution_tol)
    sol = TorusLinearSolution(u, airy_stress(grid, theta, p0), theta,
                              spectral_tail(grid, u[..., 0] + 1j * u[..., 1]), tol, e)
    report_resolution("linear_equilibrium", grid, True, sol.resolution, tol, require_resolved)
    return sol
