"""Disk dynamics with force balance: the equilibrium ``w`` is carried in the ODE state and
integrated along its tangent (``activesolid_jax.disk._equilibrium._tracking_rate``); checked against fresh
Newton solves, central finite differences and an uninterrupted run."""

import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_grad_matches_central_fd, disk_metric_with_max_mu

import activesolid_jax as asj
import activesolid_jax._dynamics.dynamics as _dynamics
from activesolid_jax.disk._tracking import _tracking_preconditioner, _tracking_rate
from activesolid_jax.disk._modes import _vec
from activesolid_jax._dynamics.examples import convergent_extension

GRID = asj.DiskGrid(8, 16)


def _smooth(grid, seed):
    """A smooth symmetric tensor field and a smooth scalar field (rates of g and n)."""
    rng = np.random.default_rng(seed)
    x, y = grid.xi.real, grid.xi.imag
    c = rng.standard_normal((3, 3))
    f = [c[i, 0] + c[i, 1] * x + c[i, 2] * y * x for i in range(3)]
    dg = jnp.stack([jnp.stack([f[0], f[1]], -1), jnp.stack([f[1], f[2]], -1)], -1)
    return 0.3 * dg, 0.1 * (x * y + 0.5 * y)


@pytest.mark.parametrize("boundary", ["free", asj.StressTraction(jnp.array([[0.3, 0.1], [0.1, -0.2]])),
                                      asj.Clamped(lambda th: 0.95 * jnp.exp(1j * th) + 0.05 * jnp.exp(-1j * th)),
                                      asj.Free(line_tension=lambda th: 0.2 + 0.05 * jnp.cos(th))])
def test_tracking_rate_is_the_derivative_of_the_equilibrium(boundary):
    """ẏ from the tangent solve equals the central difference of fresh Newton solves along (ġ, ṅ)."""
    g = disk_metric_with_max_mu(GRID, 0.3)
    n = 1.0 + 0.1 * GRID.xi.real
    dg, dn = _smooth(GRID, 1)
    kw = dict(bulk_modulus=2.0, p0=1.0, boundary=boundary)

    def solve(h):
        eq = asj.equilibrium(GRID, g + h * dg, density=n + h * dn, bulk_modulus=2.0, p0=1.0,
                             options=asj.DiskOptions(boundary=boundary))
        return _vec(eq.w.values), eq.multipliers

    y = solve(0.0)
    pre = _tracking_preconditioner(GRID, n, dtype=g.dtype, **kw)
    mat = asj.Material(bulk_modulus=2.0, p0=1.0)
    dy, ok = _tracking_rate(GRID, (g, n, y), (dg, dn), material=mat, boundary=boundary, relax=0.0, pre=pre)
    assert bool(ok)
    h = 1e-5
    fd = (solve(h)[0] - solve(-h)[0]) / (2 * h)
    assert float(jnp.max(jnp.abs(dy[0] - fd))) <= 1e-6 * float(jnp.max(jnp.abs(fd)))
    # off the equilibrium, the stabilisation term points back at it: with ġ = ṅ = 0 the rate
    # is -relax times the Newton correction, so one explicit step of 1/relax lands on w
    shifted = (y[0] + 1e-4 * jnp.stack([GRID.xi.real * GRID.xi.imag, 0 * GRID.xi.real], -1), y[1])
    if isinstance(boundary, asj.Clamped):
        shifted = (shifted[0].at[0].set(y[0][0]), y[1])
    back, ok = _tracking_rate(GRID, (g, n, shifted), (0 * dg, 0 * dn), material=mat, boundary=boundary, relax=1.0,
                              pre=pre)
    assert bool(ok)
    err = jnp.max(jnp.abs(shifted[0] + back[0] - y[0]))
    assert float(err) <= 1e-2 * float(jnp.max(jnp.abs(shifted[0] - y[0])))  # a Newton step: O(δ²) left


@pytest.mark.slow  # long: runs in CI's slow phase (README: the default suite stays short)
def test_tracked_run_matches_fresh_solves_and_resumes_bit_for_bit(tmp_path):
    grid = GRID
    g0, a0, model = convergent_extension(grid, rate=0.5, gamma_t1=1.0, mechanics=True)
    ts = np.array([0.0, 0.5, 1.0])
    ck = tmp_path / "ck.npz"
    full = asj.simulate(grid, g0, a0, model=model, ts=ts, progress=False, rtol=1e-9, atol=1e-11, checkpoint=ck)
    with np.load(ck) as f:
        tracked = f["saved_w"]
    for k in range(ts.size):
        fresh = asj.equilibrium(grid, full.g[k], density=jnp.sqrt(jnp.linalg.det(full.a[k])), bulk_modulus=2.0)
        # the trajectory's w is a Newton solve warm-started from the tracked state: exact
        assert float(jnp.max(jnp.abs(full.w[k] - fresh.w.values))) < 1e-10
        # the tracked state itself follows the equilibrium to the integration tolerance
        assert float(jnp.max(jnp.abs(tracked[k] - _vec(fresh.w.values)))) < 1e-7
    assert float(jnp.max(jnp.abs(full.mu_z_w[-1]))) > 1e-3  # mechanics matter: w differs from z
    part_ck = tmp_path / "part.npz"
    asj.simulate(grid, g0, a0, model=model, ts=ts, progress=False, rtol=1e-9, atol=1e-11, checkpoint=part_ck,
                 max_segments=1)
    resumed = asj.simulate(grid, g0, a0, model=model, ts=ts, progress=False, rtol=1e-9, atol=1e-11,
                           checkpoint=part_ck, resume=True)
    for name in ("g", "a", "w"):
        np.testing.assert_array_equal(np.asarray(getattr(resumed, name)), np.asarray(getattr(full, name)))
    # a checkpoint without the tracked state cannot resume a run that needs it
    lean = tmp_path / "lean.npz"
    asj.simulate(grid, g0, a0, model=asj.ActiveSolid(m=model.m, gamma_t1=1.0, mechanics=False), ts=ts, progress=False,
                 checkpoint=lean, max_segments=1)
    with pytest.raises(ValueError, match="force-balanced"):
        asj.simulate(grid, g0, a0, model=model, ts=ts, progress=False, checkpoint=lean, resume=True)


@pytest.mark.slow
def test_gradient_through_tracked_disk_dynamics_matches_finite_differences():
    """Reverse mode through diffrax and the tangent solves (lineax transposes the GMRES)."""
    grid = asj.DiskGrid(6, 12)
    x = grid.xi.real

    def loss(p):
        amp, gamma = p
        m = asj.rate_from_complex(amp * (1 + 0.3 * x) + 0j * x, 0.0)
        model = asj.ActiveSolid(m=m, gamma_t1=gamma, mechanics=True, bulk_modulus=2.0)
        g0 = jnp.broadcast_to(jnp.eye(2), grid.shape + (2, 2))
        g, a = asj.integrate(grid, g0, g0, model=model, ts=jnp.array([0.0, 0.3]), rtol=1e-10, atol=1e-12)
        f = asj.derive_fields(grid, model, 0.3, g[-1], a[-1])
        return jnp.mean(jnp.abs(f.w) ** 2) + jnp.mean(jnp.abs(f.mu_zeta_w) ** 2)

    assert_grad_matches_central_fd(loss, jnp.array([0.6, 0.8]))


@pytest.mark.slow  # long: runs in CI's slow phase (README: the default suite stays short)
def test_tracking_state_is_internal_to_integrate():
    """``integrate`` still returns ``(g, a)`` on the disk with mechanics."""
    g0, a0, model = convergent_extension(GRID, mechanics=True)
    out = asj.integrate(GRID, g0, a0, model=model, ts=jnp.array([0.0, 0.1]))
    assert len(out) == 2 and out[0].shape == (2,) + GRID.shape + (2, 2)
    assert _dynamics._tracks(GRID, model) and not _dynamics._tracks(asj.PeriodicGrid(8), model)
