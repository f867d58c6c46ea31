import jax
import jax.numpy as jnp
import numpy as np

import activesolid_jax as asj
from helpers import manufactured_map


def test_beltrami_coefficient_of_affine_map():
    k = 0.3 - 0.2j
    F = asj.jacobian_from_wirtinger(jnp.array(1.0 + 0j), jnp.array(k))
    np.testing.assert_allclose(asj.beltrami_coefficient(F.T @ F), k, atol=1e-15)


def test_flat_anisotropic_example_corrected():
    # docs/theory.md §2: μ_g = s / (1 + sqrt(1 - s²)) for g = diag(1+s, 1-s)
    s = 0.3
    g = jnp.diag(jnp.array([1 + s, 1 - s]))
    np.testing.assert_allclose(asj.beltrami_coefficient(g), s / (1 + np.sqrt(1 - s**2)), rtol=1e-14)


def test_complex_components_roundtrip():
    q = jnp.array([[2.0, 0.3], [0.3, 1.0]])
    tr, qzz = asj.complex_components(q)
    assert tr == 3.0 and qzz == 1.0 + 0.6j
    np.testing.assert_allclose(asj.tensor_from_complex(tr, qzz), q)


def _phi(x, y):
    return 0.3 * jnp.sin(x) * jnp.cos(y) + 0.1 * jnp.cos(2 * x - y)


def test_curvature_conformal_metric_matches_liouville():
    # g = e^{2φ} I has K = -e^{-2φ} Δφ (paper eq. Gaussian_curvature); Δφ by autodiff
    grid = asj.PeriodicGrid(64)
    X, Y = grid.xi.real, grid.xi.imag
    phi = _phi(X, Y)
    g = jnp.exp(2 * phi)[..., None, None] * jnp.eye(2)
    lap = jax.vmap(jax.vmap(lambda x, y: jax.hessian(_phi, 0)(x, y) + jax.hessian(_phi, 1)(x, y)))(X, Y)
    K_exact = -jnp.exp(-2 * phi) * lap
    np.testing.assert_allclose(asj.gaussian_curvature(grid, g), K_exact, atol=1e-8)


def test_curvature_of_pulled_back_metric_matches_liouville_in_isothermal_frame():
    # g = λ² Dzᵀ Dz: Brioschi in ξ against K = -λ⁻² Δ_z log λ, with Δ_z by the chain rule
    grid = asj.PeriodicGrid(64)
    zmap = manufactured_map(grid, amp=0.1)
    X, Y = grid.xi.real, grid.xi.imag
    loglam = 0.2 * jnp.cos(X) * jnp.sin(Y)
    g = jnp.exp(2 * loglam)[..., None, None] * asj.pullback(zmap.jacobian())
    zz, zzb = zmap.wirtinger()
    det = jnp.abs(zz) ** 2 - jnp.abs(zzb) ** 2

    # ∂_ξ f = f_z z_ξ + f_z̄ conj(z_ξ̄),  ∂̄_ξ f = f_z z_ξ̄ + f_z̄ conj(z_ξ): solve the 2×2 system
    def d_z(f):
        return (jnp.conj(zz) * grid.d(f) - jnp.conj(zzb) * grid.dbar(f)) / det

    def dbar_z(f):
        return (zz * grid.dbar(f) - zzb * grid.d(f)) / det

    lap_z = 4 * d_z(dbar_z(loglam))
    K_liouville = -jnp.exp(-2 * loglam) * jnp.real(lap_z)
    np.testing.assert_allclose(asj.gaussian_curvature(grid, g), K_liouville, atol=1e-8)
