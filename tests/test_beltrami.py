import jax
import jax.numpy as jnp
import numpy as np
import pytest

import activesolid_jax as asj
from helpers import manufactured_metric, map_with_max_mu, max_mu

SOLVERS = [asj.Neumann(), asj.GMRES()]


def _error(n, target, solver=asj.Neumann()):
    grid = asj.PeriodicGrid(n)
    zt = map_with_max_mu(grid, target)
    g, _ = manufactured_metric(grid, zt)
    sol = asj.isothermal_coordinates(grid, g, options=asj.TorusOptions(solver=solver))
    return float(jnp.max(jnp.abs(sol.values - zt.values))), sol


def test_spectral_convergence():
    ns = (8, 12, 16, 32)
    errs = [_error(n, 0.6)[0] for n in ns]
    assert all(b < a for a, b in zip(errs, errs[1:])), errs
    assert errs[-1] < 1e-10
    assert errs[0] / errs[-1] > 1e6  # orders of magnitude per doubling, not a power law
    # fitted decay rate: log error is (close to) linear in n for analytic data
    slope = np.polyfit(ns, np.log10(errs), 1)[0]
    assert slope < -0.25, slope


@pytest.mark.parametrize("solver", SOLVERS, ids=["neumann", "gmres"])
def test_accuracy_n64_mu06(solver):
    err, sol = _error(64, 0.6, solver)
    assert err <= 1e-10
    assert bool(sol.converged)
    np.testing.assert_allclose(sol.map.affine[0], 1.0)


@pytest.mark.parametrize("target", [0.9, 0.95, 0.97])
@pytest.mark.parametrize("solver", SOLVERS, ids=["neumann", "gmres"])
def test_converges_at_large_mu(target, solver):
    grid = asj.PeriodicGrid(64)
    zt = map_with_max_mu(grid, target)
    assert max_mu(zt) > target - 0.01
    g, _ = manufactured_metric(grid, zt)
    sol = asj.isothermal_coordinates(grid, g, options=asj.TorusOptions(solver=solver))
    assert float(jnp.max(jnp.abs(sol.values - zt.values))) < 1e-9
    assert float(sol.residual) < 1e-11


def test_nonconvergence_is_an_error():
    grid = asj.PeriodicGrid(32)
    zt = map_with_max_mu(grid, 0.9)
    g, _ = manufactured_metric(grid, zt)
    with pytest.raises(asj.ConvergenceError, match="did not converge"):
        asj.isothermal_coordinates(grid, g, options=asj.TorusOptions(solver=asj.Neumann(max_steps=3)))
    sol = asj.isothermal_coordinates(grid, g, options=asj.TorusOptions(solver=asj.Neumann(max_steps=3)), throw=False)
    assert not bool(sol.converged)
    with pytest.raises(Exception, match="did not converge"):
        jax.jit(lambda g: asj.isothermal_coordinates(grid, g, options=asj.TorusOptions(solver=asj.GMRES(max_steps=1, restart=2))).values)(g)


def test_isothermal_frame_is_conformal_and_lambda():
    grid = asj.PeriodicGrid(48)
    zt = map_with_max_mu(grid, 0.6)
    g, lam = manufactured_metric(grid, zt)
    sol = asj.isothermal_coordinates(grid, g)
    np.testing.assert_allclose(asj.conformal_factor(grid, g, sol.map), lam, rtol=1e-10)
    # pulled back to z, g is λ² I: its Beltrami coefficient in z vanishes
    mu_z = asj.beltrami_coefficient(g) - sol.map.beltrami_coefficient()
    assert float(jnp.max(jnp.abs(mu_z))) < 1e-10


def test_flow_form_manufactured():
    grid = asj.PeriodicGrid(48)
    z = map_with_max_mu(grid, 0.6)
    X, Y = grid.xi.real, grid.xi.imag
    hdot = 0.3 * jnp.exp(jnp.sin(X - Y)) + 0.2j * jnp.cos(2 * X)
    zdot = asj.PeriodicMap(grid, jnp.array(0j), jnp.array(0.15 - 0.05j), hdot - jnp.mean(hdot))
    a, b = zdot.wirtinger()
    zz, zzb = z.wirtinger()
    f = (zz * b - zzb * a) / (jnp.abs(zz) ** 2 - jnp.abs(zzb) ** 2)  # ∂̄_z ż by the chain rule
    sol = asj.beltrami_flow(grid, z, f)
    np.testing.assert_allclose(sol.values, zdot.values, atol=1e-10)


def test_gradient_matches_central_differences():
    grid = asj.PeriodicGrid(16)
    zt = map_with_max_mu(grid, 0.5)
    g, _ = manufactured_metric(grid, zt)
    X, Y = grid.xi.real, grid.xi.imag
    wgt = jnp.cos(X) + 0.5 * jnp.sin(2 * Y)

    def loss(g):
        sol = asj.isothermal_coordinates(grid, g)
        return jnp.sum(wgt * jnp.abs(sol.map.periodic) ** 2) + jnp.real(sol.map.affine[1]) * 3.0 + jnp.imag(sol.map.affine[1])

    dg = jax.random.normal(jax.random.PRNGKey(0), g.shape)
    dg = 0.5 * (dg + jnp.swapaxes(dg, -1, -2))
    grad = jax.grad(loss)(g)
    ad = float(jnp.sum(grad * dg))
    h = 1e-5
    fd = float((loss(g + h * dg) - loss(g - h * dg)) / (2 * h))
    assert abs(ad - fd) <= 1e-6 * abs(fd)
    # forward mode agrees too
    _, jv = jax.jvp(loss, (g,), (dg,))
    assert abs(float(jv) - fd) <= 1e-6 * abs(fd)
