"""Inverse design: rate bases, losses, the optax driver, shape design, flow inference, gradients."""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import activesolid_jax as asj

TORUS = asj.PeriodicGrid(8)
DISK = asj.DiskGrid(8, 16)


# ------------------------------------------------------------------ bases
def test_rate_bases_shapes_values_and_errors():
    fb = asj.FourierRate(TORUS, 1, n_time=2, t_span=(0.0, 2.0), components=("shear", "trace"))
    assert fb.shape == (2, 9, 3)
    assert float(jnp.max(jnp.abs(fb(fb.zeros(), 0.3)))) == 0.0
    p = fb.zeros().at[0, 0, 0].set(0.5).at[1, 0, 2].set(0.2)  # P0 shear + P1 trace
    m = fb(p, 2.0)  # P1(1) = 1
    np.testing.assert_allclose(np.asarray(m[..., 0, 0] - m[..., 1, 1]), 0.5, atol=1e-14)
    np.testing.assert_allclose(np.asarray(m[..., 0, 0] + m[..., 1, 1]), 0.2, atol=1e-14)
    zb = asj.ZernikeRate(DISK, 3)
    assert zb.shape == (1, 10, 2)
    modes = np.asarray(zb.modes)
    # R_n^k(1) = 1 on the rim; at θ = 0 the cos modes are 1 and the sin modes 0
    np.testing.assert_allclose(modes[:, 0, 0], [1.0 if k >= 0 else 0.0 for (n, k) in zb.orders], atol=1e-12)
    # regularisers: a uniform drive has amplitude |m|² and no gradient; a mode k has |∇m|² = k² |m|²
    u = fb.zeros().at[0, 0, 0].set(0.5)
    assert abs(float(fb.amplitude(u)) - 2 * 0.25**2) < 1e-12 and abs(float(fb.smoothness(u))) < 1e-20
    c = fb.zeros().at[0, 5, 0].set(0.5)  # cos(x): mean over space of |m|² halves, k = 1
    assert abs(float(fb.smoothness(c)) - float(fb.amplitude(c))) < 1e-12 and float(fb.amplitude(c)) > 0
    with pytest.raises(ValueError, match="params"):
        fb(jnp.zeros((1, 9, 3)), 0.0)
    with pytest.raises(ValueError, match="t_span"):
        asj.FourierRate(TORUS, 1, t_span=(1.0, 0.0))
    with pytest.raises(ValueError, match="components"):
        asj.FourierRate(TORUS, 1, components=("trace",))
    with pytest.raises(ValueError, match="max_mode"):
        asj.FourierRate(TORUS, 4)
    with pytest.raises(TypeError, match="DiskGrid"):
        asj.ZernikeRate(TORUS, 2)
    with pytest.raises(ValueError, match="bound"):
        asj.ZernikeRate(DISK, 2, bound=-1.0)
    # the force-balanced shape design: a rim condition, and a material only with one
    with pytest.raises(TypeError, match="`rim`"):
        asj.ShapeDesign(DISK, asj.bean_curve(), rim="free")
    with pytest.raises(TypeError, match="`material`"):
        asj.ShapeDesign(DISK, asj.bean_curve(), rim=asj.Free(), material=2.0)
    with pytest.raises(ValueError, match="`material` needs a `rim`"):
        asj.ShapeDesign(DISK, asj.bean_curve(), material=asj.Material(bulk_modulus=2.0))
    assert asj.ShapeDesign(DISK, asj.bean_curve(), rim=asj.Free(bending=0.01)).material == asj.Material(bulk_modulus=2.0)


def test_squashed_basis_keeps_anisotropy_below_the_documented_bound():
    grid = asj.PeriodicGrid(16)
    basis = asj.FourierRate(grid, 1, t_span=(0.0, 2.0), bound=1.0)
    p = 20.0 * jax.random.normal(jax.random.PRNGKey(1), basis.shape)  # far beyond the bound
    m_zz, _ = basis.complex_rate(p, 0.0)
    assert float(jnp.max(jnp.abs(m_zz))) <= 1.0 + 1e-12
    eye = jnp.broadcast_to(jnp.eye(2), grid.shape + (2, 2))
    ts = np.linspace(0.0, 2.0, 5)
    tr = asj.simulate(grid, eye, model=asj.ActiveSolid(m=basis.rate(p)), ts=ts, progress=False)
    for t, g in zip(ts, tr.g):
        mu = float(jnp.max(jnp.abs(asj.beltrami_coefficient(g))))
        # the continuum bound, up to the grid's truncation error (3e-4 at 16², 2e-5 at 32²)
        assert mu <= basis.mu_bound(t) * (1 + 2e-3)
    assert float(jnp.max(jnp.abs(asj.beltrami_coefficient(tr.g[-1])))) > 0.9 * basis.mu_bound(2.0)  # nearly sharp


# ------------------------------------------------------------------ losses
def test_boundary_loss_is_parametrization_and_optionally_rigid_invariant():
    a, b = 1.4, 0.7
    s = np.linspace(0, 2 * np.pi, 32, endpoint=False)
    nodes = jnp.asarray(a * np.cos(s) + 1j * b * np.sin(s))  # the "simulated" boundary at 32 nodes
    u = np.linspace(0, 2 * np.pi, 700, endpoint=False)
    u = u + 0.4 * np.sin(u) + 1.3  # a non-uniform, shifted parametrization of the same ellipse
    target = jnp.asarray(a * np.cos(u) + 1j * b * np.sin(u))
    assert float(asj.boundary_loss(nodes, target)) < 1e-7
    assert asj.boundary_error(nodes, target) < 1e-4
    moved = nodes * np.exp(0.7j) + (0.3 - 0.2j)
    assert float(asj.boundary_loss(moved, target)) > 1e-2
    assert float(asj.boundary_loss(moved, target, rigid=True)) < 1e-7
    # a circle of radius 1.01 against the unit circle: Hausdorff 0.01, diameter 2
    circ = jnp.exp(1j * jnp.asarray(s))
    assert abs(asj.boundary_error(1.01 * circ, asj.ellipse_curve(1.0)) - 0.005) < 1e-5
    with pytest.raises(ValueError, match="same shape"):
        asj.field_loss(jnp.zeros(3), jnp.zeros(4))
    assert float(asj.landmark_loss(jnp.array([1 + 1j]), jnp.array([1 + 0j]))) == 1.0


def test_bean_target_is_non_convex_and_simple():
    c = np.asarray(asj.bean_curve(n_points=2048))
    d = (np.roll(c, -1) - np.roll(c, 1)) / 2
    dd = np.roll(c, -1) - 2 * c + np.roll(c, 1)
    curvature = np.imag(np.conj(d) * dd)
    assert curvature.min() < 0 < curvature.max()
    assert abs(0.5 * np.sum(c.real * np.roll(c.imag, -1) - np.roll(c.real, -1) * c.imag) - np.pi) < 1e-9


# ------------------------------------------------------------------ driver
def _quadratic(p):
    return jnp.sum(jnp.arange(1.0, 4.0) * (p - 1.0) ** 2) + 0.1 * jnp.sum(p**4)


def test_design_lbfgs_adam_early_stopping_and_exact_resume(tmp_path):
    r = asj.design(_quadratic, jnp.zeros(3), log=False, gtol=1e-8)
    assert r.converged and "gtol" in r.reason and float(jnp.max(jnp.abs(jax.grad(_quadratic)(r.params)))) < 1e-8
    ra = asj.design(lambda p: jnp.sum((p - 1.0) ** 2), jnp.zeros(3), optimizer="adam", learning_rate=0.1,
                    max_iter=400, log=False, ftol=1e-10)
    assert ra.converged and ra.loss < 1e-10
    logged = []
    full = asj.design(_quadratic, jnp.zeros(3), max_iter=6, gtol=0.0, log=lambda *a: logged.append(a))
    assert len(logged) == 6 and len(full.losses) == 6 and np.all(np.diff(full.losses) <= 0)
    ck = tmp_path / "state.eqx"
    asj.design(_quadratic, jnp.zeros(3), max_iter=3, gtol=0.0, log=False, checkpoint=ck)
    resumed = asj.design(_quadratic, jnp.zeros(3), max_iter=3, gtol=0.0, log=False, checkpoint=ck, resume=True)
    np.testing.assert_array_equal(np.asarray(resumed.params), np.asarray(full.params))
    np.testing.assert_array_equal(resumed.losses, full.losses)
    cont = asj.design(_quadratic, jnp.zeros(3), max_iter=3, gtol=0.0, log=False,
                      state=asj.design(_quadratic, jnp.zeros(3), max_iter=3, gtol=0.0, log=False).state)
    np.testing.assert_array_equal(np.asarray(cont.params), np.asarray(full.params))
    # Ctrl-C: the result holds the last completed iterate, and its state continues exactly
    def interrupt(it, value, gnorm):
        if it == 3:
            raise KeyboardInterrupt

    cut = asj.design(_quadratic, jnp.zeros(3), max_iter=6, gtol=0.0, log=interrupt)
    assert cut.reason.startswith("interrupted") and len(cut.losses) == 3
    rest = asj.design(_quadratic, jnp.zeros(3), max_iter=3, gtol=0.0, log=False, state=cut.state)
    np.testing.assert_array_equal(np.asarray(rest.params), np.asarray(full.params))
    with pytest.raises(ValueError, match="optimizer"):
        asj.design(_quadratic, jnp.zeros(3), optimizer="sgd")
    with pytest.raises(ValueError, match="NaN"):
        asj.design(_quadratic, jnp.full(3, jnp.nan))
    with pytest.raises(FileNotFoundError, match="checkpoint"):
        asj.design(_quadratic, jnp.zeros(3), resume=True, checkpoint=tmp_path / "missing.eqx")


# ------------------------------------------------------------------ demos
@pytest.mark.slow  # long: runs in CI's slow phase (README: the default suite stays short)
def test_shape_design_disk_to_ellipse_of_aspect_ratio_two():
    target = asj.ellipse_curve(2.0)
    prob = asj.ShapeDesign(DISK, target, max_order=2)
    res = asj.design(prob.loss, prob.basis.zeros(), max_iter=60, ftol=1e-6, log=False)
    err = prob.error(res.params)
    assert err <= 0.01, (err, res.reason)
    # an independent check: the adaptive integrator with the designed drive gives the same shape
    eye = jnp.broadcast_to(jnp.eye(2), DISK.shape + (2, 2))
    tr = asj.simulate(DISK, eye, model=asj.ActiveSolid(m=prob.basis.rate(res.params)), ts=[0.0, 1.0], progress=False)
    assert asj.boundary_error(tr.boundary[-1], target) <= 0.01
    assert abs(asj.shape_aspect_ratio(np.asarray(asj.upsample_closed_curve(tr.boundary[-1], 256))) - 2.0) < 0.04


@pytest.mark.slow
def test_shape_design_disk_to_non_convex_bean():
    target = asj.bean_curve()
    prob = asj.ShapeDesign(DISK, target, max_order=4, rigid=True)
    res = asj.design(prob.loss, prob.basis.zeros(), max_iter=80, ftol=1e-5, log=False)
    err = prob.error(res.params)
    assert err <= 0.01, (err, res.reason)


@pytest.mark.slow
def test_flow_inference_twin_experiment_recovers_the_drive():
    basis = asj.FourierRate(TORUS, 1)
    p_true = basis.zeros().at[0, 0, 0].set(0.6).at[0, 1, 1].set(0.3).at[0, 5, 0].set(-0.25).at[0, 6, 1].set(0.2)
    prob = asj.FlowInference(TORUS, basis, ts=[0.0, 0.5, 1.0], gamma_t1=1.0).with_twin_data(p_true, noise=0.01)
    res = asj.design(prob.loss, basis.zeros(), max_iter=40, gtol=1e-6, log=False)
    m_err, u_err = prob.errors(res.params, p_true)
    assert m_err <= 0.05, (m_err, res.reason)
    assert u_err <= 0.01


# ------------------------------------------------------------------ gradients (50 fixed steps, T1s on)
def _fd_check(loss, p, h=1e-5, rtol=1e-5):
    grad = np.asarray(jax.jit(jax.grad(loss))(p))
    f = jax.jit(loss)
    for i in range(p.size):
        e = np.zeros(p.size)
        e[i] = h
        fd = (float(f(p + e)) - float(f(p - e))) / (2 * h)
        assert abs(grad[i] - fd) <= rtol * max(abs(fd), 1e-3 * np.max(np.abs(grad))), (i, grad[i], fd)
    return grad


@pytest.mark.slow  # long: runs in CI's slow phase (README: the default suite stays short)
def test_50_step_gradients_on_the_torus_with_t1s_and_force_balance():
    """d/d(drive coefficients, γ_T1, B, β, initial anisotropy) of a 50-step Heun simulation."""
    basis = asj.FourierRate(TORUS, 1)
    X, Y = TORUS.xi.real, TORUS.xi.imag

    def loss(p):
        coeffs = basis.zeros().at[0, 0, 0].set(p[0]).at[0, 5, 1].set(p[1])
        g0 = asj.metric_from_beltrami(p[5] * jnp.exp(1j * jnp.sin(X)), jnp.exp(0.05 * jnp.cos(Y)))
        model = asj.ActiveSolid(m=basis.rate(coeffs), gamma_t1=p[2], bulk_modulus=p[3], beta=p[4], mechanics=True)
        g, a = asj.integrate(TORUS, g0, g0, model=model, ts=jnp.array([0.0, 0.5]), solver=diffrax.Heun(),
                             stepsize_controller=diffrax.ConstantStepSize(), dt0=0.01, max_steps=50)
        f = asj.derive_fields(TORUS, model, 0.5, g[-1], a[-1])
        return jnp.mean(jnp.abs(f.w - TORUS.xi) ** 2) + jnp.mean(jnp.abs(f.mu_zeta_w) ** 2) + jnp.mean(f.pressure**2)

    grad = _fd_check(loss, np.array([0.6, 0.2, 0.8, 2.0, 0.1, 0.1]))
    assert np.all(np.abs(grad) > 0)


@pytest.mark.slow  # long: runs in CI's slow phase (README: the default suite stays short)
def test_50_step_gradients_on_the_disk_with_t1s():
    """d/d(drive coefficients, γ_T1, β, initial anisotropy) of a 50-step Heun simulation on the disk."""
    basis = asj.ZernikeRate(DISK, 2, components=("shear", "trace"), bound=3.0)
    X = DISK.xi.real

    def loss(p):
        coeffs = basis.zeros().at[0, 0, 0].set(p[0]).at[0, 4, 1].set(p[1]).at[0, 2, 2].set(p[2])
        g0 = asj.metric_from_beltrami(p[5] * X + 0j, jnp.ones(DISK.shape))
        model = asj.ActiveSolid(m=basis.rate(coeffs), gamma_t1=p[3], beta=p[4], mechanics=False)
        g, a = asj.integrate(DISK, g0, g0, model=model, ts=jnp.array([0.0, 0.5]), solver=diffrax.Heun(),
                             stepsize_controller=diffrax.ConstantStepSize(), dt0=0.01, max_steps=50)
        f = asj.derive_fields(DISK, model, 0.5, g[-1], a[-1])
        shape = asj.boundary_loss(f.boundary, asj.ellipse_curve(1.5))
        return shape + jnp.mean(jnp.abs(f.mu_zeta_z) ** 2)

    grad = _fd_check(loss, np.array([0.8, 0.2, 0.1, 1.0, 0.05, 0.1]))
    assert np.all(np.abs(grad) > 0)
