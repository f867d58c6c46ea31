"""The bending cable of a rim: the rim energy ∮ (Γ + ½Kκ²) ds (docs/theory.md "The bending
cable"): the closed form of a uniform disk, the linear theory as its derivative, gradients in
K and Γ, the preconditioner's exactness, and bad input."""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import activesolid_jax as asj
from activesolid_jax._core.tolerances import SolveControls
from activesolid_jax._rims.cable import RimCable
from activesolid_jax.disk import _equilibrium as de
from activesolid_jax.disk import _cable_force as de_cable_force
from activesolid_jax.disk import _linear_theory as de_linear_theory
from activesolid_jax.disk import _modes as de_modes
from activesolid_jax.disk._modes import NavierPreconditioner
from helpers import assert_grad_matches_central_fd, disk_metric_with_max_mu, disk_tracking_rate_against_fd


def _uniform(grid, c):
    return jnp.broadcast_to(c**2 * jnp.eye(2), grid.shape + (2, 2))


def _bending_radius(c, n, B, gamma, K, p0=1.0):
    """The closed form of a uniform disk (g = c² I, density n, linear EOS of modulus B) whose
    rim carries a cable with line tension Γ and bending stiffness K: w = R ξ, σ = p0 c/R, and
    on a circle the rim energy 2πΓR + πK/R makes bending the line tension Γ - K/(2R²), so the
    Laplace law σ^tot_rr = σ - P(n/R²) = -(Γ - K/(2R²))/R gives

        f(R) = p0 (1 - B) R² - (p0 c + Γ) R + K/(2R) + p0 B n = 0

    (the root that continues the K = 0 root; found by Newton to roundoff)."""
    a = p0 * (1 - B)
    R = (p0 * c + gamma) / (2 * a) * (1 - np.sqrt(1 - 4 * a * p0 * B * n / (p0 * c + gamma) ** 2)) if a else \
        p0 * B * n / (p0 * c + gamma)
    for _ in range(60):
        f = a * R**2 - (p0 * c + gamma) * R + K / (2 * R) + p0 * B * n
        df = 2 * a * R - (p0 * c + gamma) - K / (2 * R**2)
        R = R - f / df
    return R


def test_a_bent_circle_is_a_negative_line_tension():
    """The discrete rim energy of a circle of radius R is 2πΓR + πK/R to roundoff, and its
    force is -(Γ - K/(2R²)) N."""
    grid = asj.DiskGrid(4, 32)
    R, gam, K = 1.7, 0.3, 0.8
    w_b = de_modes._vec(R * grid.xi[0])
    cab = RimCable(jnp.full(grid.n_theta, gam), jnp.full(grid.n_theta, K))
    assert abs(float(de_cable_force.cable_energy(grid, w_b, cab)) - (2 * np.pi * gam * R + np.pi * K / R)) < 1e-12
    N = de_modes._vec(grid.xi[0])
    f = de_cable_force.cable_force(grid, w_b, cab)
    assert float(jnp.max(jnp.abs(f + (gam - K / (2 * R**2)) * N))) < 1e-11  # roundoff of the second derivatives
    # K = 0: the bending path and the line-tension formula agree
    bare = RimCable(jnp.full(grid.n_theta, gam), jnp.zeros(grid.n_theta))
    w_wavy = w_b * (1 + 0.1 * jnp.cos(3 * grid.theta))[:, None]
    assert float(jnp.max(jnp.abs(de_cable_force.cable_force(grid, w_wavy, bare) - de_cable_force.cable_force(grid, w_wavy, bare.tension)))) < 1e-12


def test_bending_obeys_the_laplace_law_of_a_uniform_disk():
    grid = asj.DiskGrid(8, 16)
    c, n, B = 1.3, 1.1, 2.0
    N = jnp.stack([jnp.cos(grid.theta), jnp.sin(grid.theta)], -1)
    for gamma, K in ((0.5, 0.3), (0.5, 2.0)):  # one compiled solve (Γ and K are data)
        e = asj.equilibrium(grid, _uniform(grid, c), density=n, bulk_modulus=B,
                            options=asj.DiskOptions(boundary=asj.Free(line_tension=gamma, bending=K)))
        R = _bending_radius(c, n, B, gamma, K)
        assert bool(e.converged) and bool(e.resolved)
        assert float(jnp.max(jnp.abs(e.w.values - R * grid.xi))) < 1e-10
        geff = gamma - K / (2 * R**2)
        assert float(jnp.max(jnp.abs(e.pressure - (c + geff) / R))) < 1e-10
        s_nn = jnp.einsum("ka,kab,kb->k", N, e.total_stress[0], N)
        assert float(jnp.max(jnp.abs(s_nn + geff / R))) < 1e-10


def test_linear_theory_of_bending_is_the_derivative_of_the_closed_form():
    grid = asj.DiskGrid(8, 16)
    B, K = 2.0, 1e-3
    lin = asj.linear_equilibrium(grid, jnp.zeros(grid.shape), jnp.zeros(grid.shape), B,
                                 options=asj.DiskOptions(boundary=asj.Free(bending=K)))
    h = 1e-6
    dR = (_bending_radius(1.0, 1.0, B, 0.0, h) - _bending_radius(1.0, 1.0, B, 0.0, -h)) / (2 * h)
    assert abs(dR - 1 / 6) < 1e-8  # -½ dR/dΓ = 1/6 at B = 2
    u = lin.displacement[..., 0] + 1j * lin.displacement[..., 1]
    assert float(jnp.max(jnp.abs(u - K * dR * grid.xi))) < 1e-12


def test_gradient_in_bending_and_line_tension_matches_central_differences():
    grid = asj.DiskGrid(8, 16)
    g = disk_metric_with_max_mu(grid, 0.3)

    def loss(p):
        K = p[0] + p[1] * jnp.cos(2 * grid.theta)
        e = asj.equilibrium(grid, g, bulk_modulus=2.0, throw=False,
                            options=asj.DiskOptions(boundary=asj.Free(line_tension=p[2], bending=K)))
        return jnp.mean(e.pressure) + jnp.sum(jnp.abs(e.w.values[0]) ** 2) / grid.n_theta

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", asj.ResolutionWarning)
        assert_grad_matches_central_fd(loss, jnp.array([0.02, 0.005, 0.1]), h=1e-6, rtol=1e-6)


@pytest.mark.slow  # 2 min: two compiles of the whole fallback program (forward, gradient)
def test_the_bending_continuation_runs_under_jit_and_its_gradient_matches_central_differences():
    """Newton from the reference fails with K = 0.01 on this 8×16 metric (max|μ| 0.6), so the
    eager solve climbs the K ladder. Under ``jit`` with ``fallback=True`` the same ladder runs
    as one traced loop: the same equilibrium, and d/d(amplitude of μ) through the final solve's
    implicit adjoint matches central differences (ShapeDesign(rim=Free(bending=K)) relies on it)."""
    from helpers import bending_amplitude_solve

    _, solve = bending_amplitude_solve(0.01)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", asj.ResolutionWarning)
        eager = solve(0.6)
        traced = jax.jit(lambda a: solve(a, fallback=True))
        t = traced(0.6)
        assert bool(eager.converged) and bool(t.converged)
        assert int(t.num_steps) > 50  # more than one Newton solve's max_steps: it climbed the ladder
        assert float(jnp.max(jnp.abs(t.w.values - eager.w.values))) < 1e-12

        def loss(p):
            return jnp.mean(jnp.abs(traced(p[0]).w.values[0]) ** 4)

        assert_grad_matches_central_fd(loss, jnp.array([0.6]), h=1e-5, rtol=1e-6)


@pytest.mark.parametrize("clamp,free", [(0.0, True), (0.4, False)])
def test_navier_blocks_with_a_bending_cable_invert_the_linear_collocation_operator(clamp, free):
    """The bending cable's force linearised at w = ξ, measured per mode (cable_pair_response),
    makes the pair blocks the exact inverse of the linear collocation system with a cable,
    including the grid's shortest waves and the self-paired modes; away from those it is
    the closed form: line tension -K/2 plus -½K m²(2-m)² on both coefficients."""
    grid = asj.DiskGrid(8, 16)
    B, p0, gam, K = 1.7, 1.3, 0.7, 0.4
    xi = de_modes._vec(grid.xi)
    P_fn = lambda H: de_linear_theory._linear_stress_from_grad(H - jnp.eye(2), 0.0, 0.0, B, p0)  # noqa: E731
    mask = np.full(grid.n_theta, clamp)
    tfn = lambda F: jnp.zeros((grid.n_theta, 2))  # noqa: E731
    cab = RimCable(jnp.full(grid.n_theta, gam), jnp.full(grid.n_theta, K))
    lin_cable = lambda w_b: jax.jvp(lambda v: de_cable_force.cable_force(grid, v, cab), (xi[0],), (w_b - xi[0],))[1]  # noqa: E731
    rng = np.random.default_rng(3)
    u = jnp.asarray(rng.standard_normal(grid.shape + (2,)))
    u = u - grid.nyquist(u)
    lam = jnp.asarray(rng.standard_normal(3)) if free else jnp.zeros(3)
    res, gauge, _, _ = de._collocation_residual(grid, P_fn, (xi + u, lam), (mask, xi[0], tfn, lin_cable), free, p0)
    resp = de_cable_force.cable_pair_response(grid, gam, K, jnp.float64)
    pre = NavierPreconditioner.build(grid, jnp.asarray(B), jnp.asarray(p0), clamp, free, jnp.float64,
                                     rim_response=resp)
    u2, lam2 = pre.apply(res, gauge)
    assert float(jnp.max(jnp.abs(u2 - u))) < 1e-10
    assert float(jnp.max(jnp.abs(lam2 - lam))) < 1e-10
    m = np.arange(2, 7)  # low modes: the closed form
    alpha = -0.5 * (gam - K / 2) * m**2 - 0.5 * K * (m * (2 - m)) ** 2
    beta = 0.5 * (gam - K / 2) * m * (2 - m) - 0.5 * K * (m * (2 - m)) ** 2
    assert np.allclose(np.asarray(resp[0])[m], alpha, atol=1e-10)
    assert np.allclose(np.asarray(resp[1])[m], beta, atol=1e-10)


@pytest.mark.parametrize("kw,name", [(dict(bending=-0.1), "bending"), (dict(line_tension=-0.2), "line_tension"),
                                     (dict(bending=np.full(16, np.nan)), "bending")])
def test_negative_or_nan_cable_data_name_the_argument(kw, name):
    grid = asj.DiskGrid(8, 16)
    with pytest.raises(ValueError, match=f"`{name}`"):
        asj.equilibrium(grid, _uniform(grid, 1.0), bulk_modulus=2.0, options=asj.DiskOptions(boundary=asj.Free(**kw)))


@pytest.mark.slow
def test_bending_regularises_a_crease_that_the_bare_rim_cannot_resolve():
    """Strong plane-wave case 2 of benchmarks/bench_robust.py (seed 6002, max|μ| 0.73): on
    32×64 the bare free rim creases (diagnosed); with a bending cable K = 0.003 (K/(p0 R³),
    R ≈ 1) the estimate falls ≥ 10× on the doubling to 64×128 and the two-grid error agrees
    with the 32×64 estimate within 10×: a spectrally converging equilibrium."""
    from helpers import plane_wave_disk_metric
    rng = np.random.default_rng(2026 + 1)
    draws = [(float(rng.uniform(0.6, 0.9)), float(rng.uniform(0.05, 0.5))) for _ in range(3)]
    mm, lam = draws[2]
    grid, fine = asj.DiskGrid(32, 64), asj.DiskGrid(64, 128)
    gc, gf = plane_wave_disk_metric(grid, 6002, mm, lam), plane_wave_disk_metric(fine, 6002, mm, lam)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        bare = asj.equilibrium(grid, gc, bulk_modulus=2.0, throw=False)
        assert bare.diagnosis is not None and bare.diagnosis.creased
        bc = asj.Free(bending=0.003)
        ec = asj.equilibrium(grid, gc, bulk_modulus=2.0, throw=False, options=asj.DiskOptions(boundary=bc))
        assert bool(ec.converged)
        start = ec.w.interpolate(fine.xi.ravel()).reshape(fine.shape)
        ef = de.disk_equilibrium(fine, gf, asj.Material(bulk_modulus=2.0), asj.DiskOptions(boundary=bc),
                                 SolveControls(throw=False), initial=start)
    assert bool(ef.converged)
    wf = ef.w.interpolate(grid.xi.ravel()).reshape(grid.shape)
    two = float(jnp.max(jnp.abs(ec.w.values - wf)) / jnp.max(jnp.abs(ef.w.values)))
    rc, rf = float(ec.resolution), float(ef.resolution)
    assert rf <= 0.1 * rc and 0.1 * rc <= two <= 10 * rc
    assert ef.diagnosis is None or not ef.diagnosis.creased


def test_tracking_rate_follows_a_time_dependent_bending_stiffness():
    """K(θ, t) in the dynamics (``boundary`` a callable of t, a cable that stiffens over the
    movie): the tracked rate ẏ with ġ = ṅ = 0 is the central difference in t of fresh solves."""
    grid = asj.DiskGrid(8, 16)
    g = disk_metric_with_max_mu(grid, 0.3)

    def bc(t):
        return asj.Free(line_tension=0.1, bending=lambda th: (0.01 + 0.005 * jnp.cos(th)) * (1 + 0.5 * t))

    dy, fd, ok = disk_tracking_rate_against_fd(grid, g, bc)
    assert bool(ok)
    assert float(jnp.max(jnp.abs(fd))) > 1e-3  # the cable moves the rim
    assert float(jnp.max(jnp.abs(dy - fd))) <= 1e-5 * float(jnp.max(jnp.abs(fd)))


def _tube_uniform_cable_state(gamma, H, B=2.0):
    """The closed form of a uniform tube (g = I, density 1, linear EOS B) with free rims that
    each carry a cable Γ (any K: the rims stay straight, κ = 0): the homogeneous state
    F = diag(a, b) with P_22 = 0 (free rims) and H P_11 + 2Γ = 0 (the energy stationary in
    the period: the two cables, each of energy Γ|P|, pull the circumference in), by Newton on
    the two scalar equations."""
    from activesolid_jax._core.stress import first_piola, resolve_eos

    eos = resolve_eos(None, B, 1.0)

    def f(x):
        P = first_piola(jnp.diag(x), jnp.eye(2), 1.0, eos, 1.0)
        return jnp.array([P[0, 0] + 2 * gamma / H, P[1, 1]])

    x = jnp.ones(2)
    for _ in range(40):
        x = x - jnp.linalg.solve(jax.jacfwd(f)(x), f(x))
    return np.asarray(x)


def test_a_uniform_tube_with_rim_cables_is_the_homogeneous_closed_form():
    from activesolid_jax import tube

    C, H = 3.0, 2.0
    G = tube.TubeGrid(8, 16, C, H)
    g = jnp.broadcast_to(jnp.eye(2), G.shape + (2, 2))
    for gamma, K in ((0.3, 0.5), (0.6, 0.5)):  # one compiled solve
        bc = asj.Free(line_tension=gamma, bending=K)
        e = asj.equilibrium(G, g, bulk_modulus=2.0, options=tube.TubeOptions(bc))
        a, b = _tube_uniform_cable_state(gamma, H)
        F = np.asarray(e.w.jacobian())
        assert bool(e.converged)
        assert np.max(np.abs(F[..., 0, 0] - a)) < 1e-10 and np.max(np.abs(F[..., 1, 1] - b)) < 1e-10
        assert np.max(np.abs(F[..., 0, 1])) < 1e-10 and abs(float(e.w.period.real) - a * C) < 1e-10


def test_tube_gradient_in_bending_and_line_tension_matches_central_differences():
    from activesolid_jax import tube
    from helpers import random_tube_metric

    G = tube.TubeGrid(8, 16, 3.0, 2.0)
    g = random_tube_metric(G, 3, 0.3)

    def loss(p):
        rim0 = asj.Free(line_tension=p[2], bending=p[0] + p[1] * jnp.cos(2 * np.pi * G.xi[0].real / 3.0))
        e = asj.equilibrium(G, g, bulk_modulus=2.0, throw=False, options=tube.TubeOptions((rim0, asj.Free())))
        return jnp.mean(e.pressure) + jnp.sum(jnp.abs(e.w.periodic[0]) ** 2) / G.n_theta + 0.1 * jnp.real(e.w.period)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", asj.ResolutionWarning)
        assert_grad_matches_central_fd(loss, jnp.array([0.02, 0.005, 0.1]), h=1e-6, rtol=1e-6)
