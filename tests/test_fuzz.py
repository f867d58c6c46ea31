"""Property-based fuzzing of the static solvers (hypothesis): random smooth tension metrics
(on the tube: up to 3 modes around and 2 waves along), densities and bulk moduli. Every call either raises a clear error or returns a finite
solution whose residuals meet the tolerance it reports.

The default run uses a fixed-seed (derandomized) profile on small grids; ``-m slow`` runs a
longer profile on larger grids.
"""

import warnings

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import activesolid_jax as asj
from activesolid_jax._core.geometry import det2
from helpers import independent_force_residual, random_disk_metric, random_torus_metric, random_tube_metric

CASES = st.tuples(
    st.integers(0, 10_000),  # seed of the random modes
    st.floats(0.0, 0.9),  # max|μ|
    st.floats(0.0, 0.5),  # max|log λ|
    st.floats(0.6, 5.0),  # bulk modulus B
    st.floats(0.0, 0.3),  # density modulation amplitude
)

CLEAR_ERRORS = (asj.ConvergenceError, ValueError)


def _density(grid, seed, amp):
    rng = np.random.default_rng(seed + 7)
    X, Y = grid.xi.real, grid.xi.imag
    if isinstance(grid, asj.PeriodicGrid):
        X, Y = X * (2 * np.pi / grid.length), Y * (2 * np.pi / grid.length)
    a, b, ph = rng.integers(-2, 3), rng.integers(-2, 3), rng.uniform(0, 2 * np.pi)
    return 1.0 + amp * jnp.cos(a * X + b * Y + ph)


def check_case(grid, case):
    seed, mm, lam, B, amp = case
    if isinstance(grid, asj.PeriodicGrid):
        g = random_torus_metric(grid, seed, mm, lam_amp=lam)
    elif isinstance(grid, asj.tube.TubeGrid):
        g = random_tube_metric(grid, seed, mm, lam_amp=lam)
    else:
        g = random_disk_metric(grid, seed, mm, lam_amp=lam)
    dens = _density(grid, seed, amp)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", asj.ResolutionWarning)
        try:
            z = asj.isothermal_coordinates(grid, g)
        except CLEAR_ERRORS as err:
            assert str(err)  # a message, not a bare exception
        else:
            assert bool(jnp.all(jnp.isfinite(z.map.values)))
            assert bool(z.converged)
        try:
            e = asj.equilibrium(grid, g, bulk_modulus=B, density=dens)
        except CLEAR_ERRORS as err:
            assert "equilibrium" in str(err) or "`" in str(err)  # names the solver or the argument
            return "raised"
    assert bool(e.converged)
    assert bool(jnp.all(jnp.isfinite(e.w.values)))
    assert float(jnp.min(det2(e.w.jacobian()))) > 0
    tol = 1e-9 if isinstance(grid, asj.PeriodicGrid) else 1e-8
    assert independent_force_residual(grid, e) < tol, (case, independent_force_residual(grid, e))
    assert np.isfinite(float(e.resolution))
    return "solved"


FAST = settings(max_examples=6, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow])
LONG = settings(max_examples=60, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow])


@FAST
@given(CASES)
def test_fuzz_torus_equilibrium(case):
    check_case(asj.PeriodicGrid(16), case)


@FAST
@given(CASES)
def test_fuzz_disk_equilibrium(case):
    check_case(asj.DiskGrid(8, 16), case)


@pytest.mark.slow
@LONG
@given(CASES)
def test_fuzz_torus_equilibrium_long(case):
    check_case(asj.PeriodicGrid(32), case)


@pytest.mark.slow
@LONG
@given(CASES)
def test_fuzz_disk_equilibrium_long(case):
    check_case(asj.DiskGrid(16, 32), case)


@pytest.mark.slow  # the tube's first solve compiles Newton, the fallback and the preconditioner (~30 s)
@settings(max_examples=12, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(CASES)
def test_fuzz_tube_equilibrium(case):
    check_case(asj.tube.TubeGrid(12, 24), case)
