import jax.numpy as jnp
import numpy as np
import pytest

import activesolid_jax as asj


def test_derivatives_of_trig_fields_are_exact():
    grid = asj.PeriodicGrid(16, 2.0)
    X, Y = grid.xi.real, grid.xi.imag
    k = 2 * np.pi / 2.0
    f = jnp.sin(k * X) * jnp.cos(2 * k * Y)
    df1 = k * jnp.cos(k * X) * jnp.cos(2 * k * Y)
    df2 = -2 * k * jnp.sin(k * X) * jnp.sin(2 * k * Y)
    np.testing.assert_allclose(grid.gradient(f), jnp.stack([df1, df2], -1), atol=1e-12)
    np.testing.assert_allclose(grid.d(f), (df1 - 1j * df2) / 2, atol=1e-12)
    np.testing.assert_allclose(grid.dbar(f), (df1 + 1j * df2) / 2, atol=1e-12)
    np.testing.assert_allclose(grid.laplacian(f), -5 * k**2 * f, atol=1e-10)
    np.testing.assert_allclose(grid.inverse_laplacian(grid.laplacian(f)), f, atol=1e-12)
    v = jnp.stack([f, 2 * f], -1)
    np.testing.assert_allclose(grid.divergence(v), df1 + 2 * df2, atol=1e-11)
    # 4∂∂̄ = Δ
    np.testing.assert_allclose(4 * grid.d(grid.dbar(f)), grid.laplacian(f), atol=1e-10)


def test_inverse_dbar_and_dealias():
    grid = asj.PeriodicGrid(32)
    X, Y = grid.xi.real, grid.xi.imag
    h = jnp.exp(1j * (X + 2 * Y)) + jnp.cos(3 * X)
    np.testing.assert_allclose(grid.inverse_dbar(grid.dbar(h)), h - jnp.mean(h), atol=1e-12)
    # product of two modes with |k| = 7 aliases onto a resolved mode unless dealiased
    a = jnp.cos(7 * X)
    p = grid.product(a, a)  # = (1 + cos 14X)/2, 14 > 32/3 is filtered
    np.testing.assert_allclose(p, 0.5 * jnp.ones_like(p), atol=1e-12)


@pytest.mark.parametrize("n", [3, 5, 2])
def test_bad_grid_size(n):
    with pytest.raises(ValueError, match="`n`"):
        asj.PeriodicGrid(n)


def test_bad_length():
    with pytest.raises(ValueError, match="`length`"):
        asj.PeriodicGrid(8, -1.0)
