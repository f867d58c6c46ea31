"""The integration's options are diffrax objects (issue 42): `simulate` and `integrate` take a
`solver` and a `stepsize_controller`, with ``rtol=``/``atol=`` a shorthand for the default
controller's tolerances."""

import diffrax
import jax.numpy as jnp
import numpy as np
import pytest

import activesolid_jax as asj

GRID = asj.PeriodicGrid(8)
EYE = jnp.broadcast_to(jnp.eye(2), GRID.shape + (2, 2))
MODEL = asj.ActiveSolid(m=jnp.diag(jnp.array([0.1, -0.1])))


def test_the_shorthand_is_the_controller_object():
    ts = [0.0, 0.5]
    a = asj.simulate(GRID, EYE, model=MODEL, ts=ts, rtol=1e-6)
    b = asj.simulate(GRID, EYE, model=MODEL, ts=ts, stepsize_controller=diffrax.PIDController(rtol=1e-6, atol=1e-10))
    np.testing.assert_array_equal(a.g, b.g)
    ga, _ = asj.integrate(GRID, EYE, EYE, model=MODEL, ts=jnp.asarray(ts), atol=1e-9)
    gb, _ = asj.integrate(GRID, EYE, EYE, model=MODEL, ts=jnp.asarray(ts),
                          stepsize_controller=diffrax.PIDController(rtol=1e-8, atol=1e-9))
    np.testing.assert_array_equal(ga, gb)
    np.testing.assert_allclose(a.g[-1], ga[-1], atol=1e-5)  # the same run, the looser tolerance


@pytest.mark.parametrize("kwargs, error, match", [
    (dict(rtol=1e-6, stepsize_controller=diffrax.PIDController(rtol=1e-6, atol=1e-8)), ValueError,
     r"simulate: give `stepsize_controller` or the shorthand `rtol`, not both"),
    (dict(rtol=-1.0), ValueError, r"simulate: `rtol` must be a positive number, got -1.0"),
    (dict(atol=float("nan")), ValueError, r"simulate: `atol` must be a positive number"),
    (dict(rtl=1e-3), TypeError, r"simulate\(\) got an unexpected keyword argument 'rtl'"),
    (dict(stepsize_controller="pid"), TypeError, r"`stepsize_controller` must be a diffrax step-size controller"),
])
def test_bad_integration_options_are_refused_before_the_run(kwargs, error, match):
    with pytest.raises(error, match=match):
        asj.simulate(GRID, EYE, model=MODEL, ts=[0.0, 0.5], **kwargs)
