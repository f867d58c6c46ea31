import equinox as eqx
import jax
import jax.numpy as jnp
import pytest

import activesolid_jax as asj

GRID = asj.PeriodicGrid(8)
EYE = jnp.broadcast_to(jnp.eye(2), (8, 8, 2, 2))


def test_non_spd_metric():
    g = EYE.at[2, 3].set(jnp.array([[1.0, 2.0], [2.0, 1.0]]))
    with pytest.raises(ValueError, match="`g` is not positive definite"):
        asj.isothermal_coordinates(GRID, g)
    with pytest.raises(ValueError, match="not positive definite"):
        asj.equilibrium(GRID, g, bulk_modulus=2.0)


def test_asymmetric_metric():
    g = EYE.at[1, 1, 0, 1].set(0.3)
    with pytest.raises(ValueError, match="not symmetric"):
        asj.gaussian_curvature(GRID, g)


def test_nan_metric():
    g = EYE.at[0, 0, 0, 0].set(jnp.nan)
    with pytest.raises(ValueError, match="`g` contains NaN"):
        asj.isothermal_coordinates(GRID, g)


def test_mu_out_of_range():
    mu = jnp.zeros((8, 8), complex).at[4, 4].set(1.0)
    with pytest.raises(ValueError, match=r"max\|mu\| < 1"):
        asj.solve_beltrami(GRID, mu)


def test_wrong_shape_and_grid_mismatch():
    with pytest.raises(ValueError, match=r"`g` must have shape \(8, 8, 2, 2\)"):
        asj.isothermal_coordinates(GRID, jnp.eye(2))
    other = asj.PeriodicGrid(16)
    with pytest.raises(ValueError, match="on this 16x16 grid"):
        asj.isothermal_coordinates(other, EYE)
    with pytest.raises(ValueError, match="vmap"):
        asj.isothermal_coordinates(GRID, jnp.stack([EYE, EYE]))
    with pytest.raises(ValueError, match="`density`"):
        asj.equilibrium(GRID, EYE, density=jnp.ones((4, 4)), bulk_modulus=2.0)
    with pytest.raises(ValueError, match="`density` must be positive"):
        asj.equilibrium(GRID, EYE, density=-1.0, bulk_modulus=2.0)


def test_errors_inside_jit_surface_at_runtime():
    g = EYE.at[2, 3].set(jnp.array([[1.0, 2.0], [2.0, 1.0]]))
    f = eqx.filter_jit(lambda g: asj.isothermal_coordinates(GRID, g).values)
    with pytest.raises(eqx.EquinoxRuntimeError, match="not positive definite"):
        f(g)
    assert jnp.all(jnp.isfinite(f(EYE)))
    h = jax.jit(lambda B: asj.equilibrium(GRID, EYE, bulk_modulus=B).w.values)
    with pytest.raises(Exception, match="B must be > 1/2"):  # plain jax.jit: an XLA runtime error
        h(jnp.asarray(0.3))


def test_folding_map_rejected_by_stress():
    w = asj.PeriodicMap.from_affine_matrix(GRID, jnp.array([[1.0, 0.0], [0.0, -1.0]]))
    with pytest.raises(ValueError, match="folds"):
        asj.cauchy_stress(GRID, EYE, w)
