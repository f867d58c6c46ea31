import jax
import jax.numpy as jnp
import numpy as np
import pytest

import activesolid_jax as asj
from helpers import manufactured_metric, map_with_max_mu


def _curved_metric(grid, target=0.4):
    zt = map_with_max_mu(grid, target)
    g, _ = manufactured_metric(grid, zt, lam_amp=0.15)
    return g


def test_force_balance_residual_and_zero_mean_stress():
    grid = asj.PeriodicGrid(32)
    g = _curved_metric(grid)
    X, Y = grid.xi.real, grid.xi.imag
    density = 1.0 + 0.1 * jnp.cos(X + Y)
    sol = asj.equilibrium(grid, g, density=density, bulk_modulus=2.0, p0=1.5)
    assert bool(sol.converged)
    assert float(sol.residual) <= 1e-9
    # independent check: divergence of the *Cauchy* total stress in physical coordinates,
    # ∂_r σ = J⁻¹ ∂_ξ(J σ F⁻ᵀ); compare with the stress scale
    F = sol.w.jacobian()
    J = jnp.linalg.det(F)
    Pt = J[..., None, None] * sol.total_stress @ jnp.swapaxes(jnp.linalg.inv(F), -1, -2)
    force = grid.tensor_divergence(Pt) / J[..., None]
    scale = float(jnp.max(jnp.abs(sol.stress))) * 2 * np.pi / grid.length
    assert float(jnp.max(jnp.abs(force))) <= 1e-9 * scale
    assert float(jnp.max(jnp.abs(sol.mean_stress))) <= 1e-10
    # the solution is not trivially the reference: there are residual stresses
    assert float(jnp.max(jnp.abs(sol.total_stress))) > 1e-3


@pytest.mark.parametrize("B", [0.8, 2.0])
def test_linear_moduli_from_imposed_deformation(B):
    grid = asj.PeriodicGrid(8)
    p0 = 1.3
    g = jnp.broadcast_to(jnp.eye(2), (*grid.shape, 2, 2))
    eps = 1e-4

    def mean_stress(F):
        return asj.equilibrium(grid, g, bulk_modulus=B, p0=p0, options=asj.TorusOptions(macro_deformation=F)).mean_stress

    shear = jnp.array([[0.0, 1.0], [1.0, 0.0]])
    s_p, s_m = mean_stress(jnp.eye(2) + eps * shear), mean_stress(jnp.eye(2) - eps * shear)
    G = float((s_p[0, 1] - s_m[0, 1]) / (4 * eps))  # σ12 = 2 G ε12
    b_p, b_m = mean_stress((1 + eps) * jnp.eye(2)), mean_stress((1 - eps) * jnp.eye(2))
    K = float((b_p[0, 0] - b_m[0, 0]) / (4 * eps))  # σ_ii/2 = K tr ε, tr ε = 2ε
    assert abs(G - p0 / 2) <= 1e-6 * p0 / 2
    assert abs(K - (B - 0.5) * p0) <= 1e-6 * abs(B - 0.5) * p0


def test_unstable_settings_are_rejected():
    grid = asj.PeriodicGrid(8)
    g = jnp.broadcast_to(jnp.eye(2), (*grid.shape, 2, 2))
    with pytest.raises(ValueError, match="B must be > 1/2"):
        asj.equilibrium(grid, g, bulk_modulus=0.4)
    with pytest.raises(ValueError, match="B must be > 0"):
        asj.equilibrium(grid, g, bulk_modulus=0.0, options=asj.TorusOptions(macro_deformation=jnp.eye(2)))
    with pytest.raises(ValueError, match="either `eos` or `bulk_modulus`"):
        asj.equilibrium(grid, g, bulk_modulus=2.0, eos=lambda n: n)
    with pytest.raises(ValueError, match="macro_deformation"):
        asj.equilibrium(grid, g, bulk_modulus=2.0, options=asj.TorusOptions(macro_deformation=jnp.array([[1.0, 0], [0, -1.0]])))
    # with the area fixed, 0 < B < 1/2 is allowed
    sol = asj.equilibrium(grid, g, bulk_modulus=0.3, options=asj.TorusOptions(macro_deformation=jnp.eye(2)))
    assert bool(sol.converged)


def test_callable_eos_matches_linear_eos():
    grid = asj.PeriodicGrid(16)
    g = _curved_metric(grid)
    a = asj.equilibrium(grid, g, bulk_modulus=1.5)
    b = asj.equilibrium(grid, g, eos=lambda n: 1.0 + 1.5 * (n - 1.0))
    np.testing.assert_allclose(a.w.values, b.w.values, atol=1e-10)


def test_gradients_wrt_metric_and_density():
    grid = asj.PeriodicGrid(16)
    g = _curved_metric(grid, 0.3)
    X, Y = grid.xi.real, grid.xi.imag
    density = 1.0 + 0.1 * jnp.sin(X)
    wgt = jnp.cos(X) * jnp.sin(Y) + 0.3

    def loss(g, density):
        sol = asj.equilibrium(grid, g, density=density, bulk_modulus=2.0)
        return jnp.sum(wgt * jnp.real(sol.w.periodic)) + 2.0 * jnp.real(sol.w.a) + jnp.mean(sol.pressure)

    gg, gd = jax.grad(loss, argnums=(0, 1))(g, density)
    dg = jax.random.normal(jax.random.PRNGKey(1), g.shape)
    dg = 0.5 * (dg + jnp.swapaxes(dg, -1, -2))
    dd = jax.random.normal(jax.random.PRNGKey(2), density.shape)
    h = 1e-5
    fd_g = (loss(g + h * dg, density) - loss(g - h * dg, density)) / (2 * h)
    fd_d = (loss(g, density + h * dd) - loss(g, density - h * dd)) / (2 * h)
    np.testing.assert_allclose(jnp.sum(gg * dg), fd_g, rtol=1e-6)
    np.testing.assert_allclose(jnp.sum(gd * dd), fd_d, rtol=1e-6)


def test_nonlinear_approaches_linear_theory_quadratically():
    # conformal g = e^{2εφ} I has z = ξ and log λ_g = εφ; density 1 + εψ
    grid = asj.PeriodicGrid(32)
    X, Y = grid.xi.real, grid.xi.imag
    phi = jnp.cos(X) * jnp.sin(2 * Y) + 0.5 * jnp.sin(X + Y)
    psi = jnp.cos(X - Y)
    B = 1.7
    errs, stress_errs = [], []
    for eps in (4e-3, 2e-3, 1e-3):
        g = jnp.exp(2 * eps * phi)[..., None, None] * jnp.eye(2)
        nl = asj.equilibrium(grid, g, density=1 + eps * psi, bulk_modulus=B)
        lin = asj.linear_equilibrium(grid, eps * phi, eps * psi, B)
        e_nav, u_nav = asj.navier_displacement(grid, eps * phi, eps * psi, B)
        np.testing.assert_allclose(u_nav, lin.displacement, atol=1e-14)
        np.testing.assert_allclose(e_nav, lin.dilation, atol=1e-15)
        u_nl = jnp.stack([nl.w.periodic.real, nl.w.periodic.imag], -1)
        F_nl = nl.w.affine_matrix - jnp.eye(2)
        errs.append(float(jnp.max(jnp.abs(u_nl - lin.displacement)) + jnp.max(jnp.abs(F_nl - lin.dilation * jnp.eye(2)))))
        stress_errs.append(float(jnp.max(jnp.abs(nl.total_stress - lin.total_stress))))
        assert float(jnp.max(jnp.abs(lin.displacement))) > 1e-2 * eps  # a genuine response
    for e in (errs, stress_errs):
        rates = np.log2(np.array(e[:-1]) / np.array(e[1:]))
        assert np.all(rates > 1.8), (e, rates)
