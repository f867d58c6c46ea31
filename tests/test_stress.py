import jax
import jax.numpy as jnp
import numpy as np

import activesolid_jax as asj
from activesolid_jax._core.stress import first_piola, stress_from_jacobian
from helpers import manufactured_metric, map_with_max_mu


def test_rectangular_foam_batchelor_stress():
    # paper App. rectangular: g(ξ) = diag(τ2², τ1²), cells of size ℓ1 × ℓ2 ⇒ σ = diag(τ1/ℓ2, τ2/ℓ1)
    grid = asj.PeriodicGrid(8)
    t1, t2, l1, l2 = 1.3, 0.7, 0.9, 1.6
    g = jnp.broadcast_to(jnp.diag(jnp.array([t2**2, t1**2])), (*grid.shape, 2, 2))
    w = asj.PeriodicMap.from_affine_matrix(grid, jnp.diag(jnp.array([l1, l2])))
    sig = asj.cauchy_stress(grid, g, w)
    batchelor = jnp.array([[t1 * l1, 0.0], [0.0, t2 * l2]]) / (l1 * l2)
    np.testing.assert_allclose(sig, jnp.broadcast_to(batchelor, sig.shape), rtol=1e-14, atol=1e-15)
    # unloaded state ℓ_{1,2} = τ_{2,1}/p: σ = p I
    w0 = asj.PeriodicMap.from_affine_matrix(grid, jnp.diag(jnp.array([t2, t1])))
    np.testing.assert_allclose(asj.cauchy_stress(grid, g, w0), jnp.broadcast_to(jnp.eye(2), sig.shape), atol=1e-14)


def test_svd_form_and_energy_form_agree():
    key1, key2 = jax.random.split(jax.random.PRNGKey(3))
    A = jax.random.normal(key1, (20, 2, 2))
    g = A @ jnp.swapaxes(A, -1, -2) + 0.3 * jnp.eye(2)
    F = jnp.eye(2) + 0.3 * jax.random.normal(key2, (20, 2, 2))
    F = jnp.where((jnp.linalg.det(F) > 0.1)[:, None, None], F, jnp.eye(2))
    p0 = 1.7
    sig = stress_from_jacobian(F, g, p0)
    # SVD form (eq. stress_w_cartesian) for the composite map z → w with Dw_z = F (Dz)⁻¹
    s = jnp.linalg.cholesky(g)  # g = s sᵀ: Dz = sᵀ is one isothermal frame with λ = 1
    Dwz = F @ jnp.linalg.inv(jnp.swapaxes(s, -1, -2))
    U, L, _ = jnp.linalg.svd(Dwz)
    svd = p0 * (U * L[:, None, :]) @ jnp.swapaxes(U, -1, -2) / (L[:, 0] * L[:, 1])[:, None, None]
    np.testing.assert_allclose(sig, svd, rtol=1e-11, atol=1e-12)
    # σ = J⁻¹ ∂W_t/∂F Fᵀ (docs/theory.md §3.2); zero pressure EOS isolates the tensile part
    P = first_piola(F, g, jnp.ones(20), lambda n: 0.0 * n, p0)
    np.testing.assert_allclose(P @ jnp.swapaxes(F, -1, -2) / jnp.linalg.det(F)[:, None, None], sig, rtol=1e-10, atol=1e-12)


def test_isothermal_reference_is_stress_free():
    grid = asj.PeriodicGrid(48)
    zt = map_with_max_mu(grid, 0.6)
    g, lam = manufactured_metric(grid, zt)
    z = asj.isothermal_coordinates(grid, g).map
    lam_g = asj.conformal_factor(grid, g, z)
    sig = asj.cauchy_stress(grid, g, z, p0=2.0)
    tot = sig - 2.0 * lam_g[..., None, None] * jnp.eye(2)  # p = p0 λ_g (paper eq. pressure_conformal)
    assert float(jnp.max(jnp.abs(tot))) < 1e-10


def test_pressure_and_total_stress():
    grid = asj.PeriodicGrid(8)
    g = jnp.broadcast_to(jnp.eye(2), (*grid.shape, 2, 2))
    w = asj.PeriodicMap.from_affine_matrix(grid, 1.1 * jnp.eye(2))
    eos = asj.LinearEOS(2.0, 1.0)
    p = asj.pressure(grid, w, eos, density=1.0)
    np.testing.assert_allclose(p, 1 + 2.0 * (1 / 1.21 - 1))
    tot = asj.total_stress(grid, g, w, bulk_modulus=2.0)
    np.testing.assert_allclose(tot[..., 0, 0], 1 / 1.1 - p)
    tot2 = asj.total_stress(grid, g, w, eos=lambda n: 1 + 2.0 * (n - 1))
    np.testing.assert_allclose(tot, tot2)
