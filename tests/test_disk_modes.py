"""The scalable disk backend: per-mode flat solves, Navier pair blocks, Krylov map and
Newton–Krylov equilibrium against the dense collocation reference."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import activesolid_jax as asj
from activesolid_jax.disk import _beltrami as db
from activesolid_jax.disk import _equilibrium as de
from activesolid_jax.disk import _cable_force as de_cable_force
from activesolid_jax.disk import _linear_theory as de_linear_theory
from activesolid_jax.disk import _modes as de_modes
from activesolid_jax.disk._modes import NavierPreconditioner, airy_solve, dirichlet_solve

from helpers import disk_metric_with_max_mu

K, D = asj.KrylovCollocation(), asj.DenseCollocation()


def _rel(a, b):
    return float(jnp.max(jnp.abs(a - b)) / jnp.max(jnp.abs(b)))


@pytest.mark.parametrize("shape", [(8, 16), (16, 32)])
def test_per_mode_flat_solves_reproduce_the_dense_collocation_solves(shape):
    grid = asj.DiskGrid(*shape)
    rng = np.random.default_rng(0)
    v1, v2, rhs = (jnp.asarray(rng.standard_normal(grid.shape)) for _ in range(3))
    bc = jnp.asarray(rng.standard_normal(grid.n_theta))
    # gradient integration (Dirichlet data from the rim antiderivative): the same flat Dirichlet
    # system as below, on random data, so the same bound
    assert _rel(db._integrate_gradient(grid, v1, v2, K)[0], db._integrate_gradient(grid, v1, v2, D)[0]) < 5e-12
    # flat Dirichlet: the g = I case of the Laplace–Beltrami operator, solved densely
    eye = jnp.broadcast_to(jnp.eye(2), grid.shape + (2, 2))
    ud, _, _ = db._laplace_beltrami_dirichlet(grid, eye, rhs, bc, D)
    b = rhs.at[0].set(bc)
    # both are direct solves of a collocation operator whose condition grows like n_r⁴: on
    # 16×32 they agree to ~1e-12, the last digits depending on the BLAS and XLA build
    assert _rel(dirichlet_solve(grid, b - grid.nyquist(b)), ud) < 5e-12
    # biharmonic (Airy) pair: its collocation system is far worse conditioned (two nested
    # Laplacians), so the two solves agree to its conditioning and the per-mode one leaves
    # no larger a residual in the collocation operator than the dense LU
    th_b, dth_b = jnp.asarray(rng.standard_normal(grid.n_theta)), jnp.asarray(rng.standard_normal(grid.n_theta))
    tk, _ = de_linear_theory._airy_core(grid, rhs, th_b, dth_b, K)
    td, _ = de_linear_theory._airy_core(grid, rhs, th_b, dth_b, D)
    assert _rel(tk, td) < 1e-12 if grid.n_r <= 8 else _rel(tk, td) < 1e-11

    def airy_residual(t):
        r = grid.laplacian(grid.laplacian(t))[1:] - rhs[1:]
        return float(jnp.max(jnp.abs(r - grid.nyquist(r))))

    assert airy_residual(tk) <= 10 * airy_residual(td) + 1e-9
    # the per-mode Airy solve is the exact inverse of its collocation operator
    t2, p2 = airy_solve(grid, jnp.zeros(grid.shape).at[0].set(th_b), rhs.at[0].set(dth_b))
    assert float(jnp.max(jnp.abs(t2[0] - th_b))) < 1e-12  # the Nyquist block is the identity


@pytest.mark.parametrize("shape", [(6, 12), (16, 32)])
@pytest.mark.parametrize("clamp,free", [(0.0, True), (1.0, False), (0.4, False)])
def test_navier_pair_blocks_invert_the_linear_collocation_operator(shape, clamp, free):
    """The Navier operator couples mode m of U = u1 + i u2 with mode 2 - m of Ū; the blocks,
    bordered by the rigid-motion multipliers, are the exact inverse of the collocation system."""
    grid = asj.DiskGrid(*shape)
    B, p0 = 1.7, 1.3
    xi = de_modes._vec(grid.xi)
    P_fn = lambda H: de_linear_theory._linear_stress_from_grad(H - jnp.eye(2), 0.0, 0.0, B, p0)  # noqa: E731
    mask = np.full(grid.n_theta, clamp)
    tfn = lambda F: jnp.zeros((grid.n_theta, 2))  # noqa: E731
    rng = np.random.default_rng(1)
    u = jnp.asarray(rng.standard_normal(grid.shape + (2,)))
    lam = jnp.asarray(rng.standard_normal(3)) if free else jnp.zeros(3)
    res, gauge, _, _ = de._collocation_residual(grid, P_fn, (xi + u, lam), (mask, xi[0], tfn, None), free, p0)
    pre = NavierPreconditioner.build(grid, jnp.asarray(B), jnp.asarray(p0), clamp, free, jnp.float64)
    u2, lam2 = pre.apply(res, gauge)
    assert float(jnp.max(jnp.abs(u2 - u))) < 1e-10
    assert float(jnp.max(jnp.abs(lam2 - lam))) < 1e-10
    # transposable (the implicit adjoints use its transpose)
    ct = jax.linear_transpose(lambda r, gg: pre.apply(r, gg), res, gauge)((u, lam))
    assert all(bool(jnp.all(jnp.isfinite(c))) for c in ct)


@pytest.mark.parametrize("clamp,free", [(0.0, True), (0.4, False)])
def test_navier_blocks_with_a_rim_cable_invert_the_linear_collocation_operator(clamp, free):
    """A rim line tension Γ: its force ∂_θ(Γ t̂) linearised at w = ξ enters the traction
    rows of the blocks, which stay the exact inverse of the (linear) collocation system."""
    grid = asj.DiskGrid(8, 16)
    B, p0, gam = 1.7, 1.3, 0.7
    xi = de_modes._vec(grid.xi)
    P_fn = lambda H: de_linear_theory._linear_stress_from_grad(H - jnp.eye(2), 0.0, 0.0, B, p0)  # noqa: E731
    mask = np.full(grid.n_theta, clamp)
    tfn = lambda F: jnp.zeros((grid.n_theta, 2))  # noqa: E731
    gamma = jnp.full(grid.n_theta, gam)
    lin_cable = lambda w_b: jax.jvp(lambda v: de_cable_force.cable_force(grid, v, gamma), (xi[0],), (w_b - xi[0],))[1]  # noqa: E731
    rng = np.random.default_rng(2)
    u = jnp.asarray(rng.standard_normal(grid.shape + (2,)))
    u = u - grid.nyquist(u)  # the θ-Nyquist mode of the rim has no θ-derivative: the cable cannot see it
    lam = jnp.asarray(rng.standard_normal(3)) if free else jnp.zeros(3)
    res, gauge, _, _ = de._collocation_residual(grid, P_fn, (xi + u, lam), (mask, xi[0], tfn, lin_cable), free, p0)
    pre = NavierPreconditioner.build(grid, jnp.asarray(B), jnp.asarray(p0), clamp, free, jnp.float64, cable=gam)
    u2, lam2 = pre.apply(res, gauge)
    assert float(jnp.max(jnp.abs(u2 - u))) < 1e-10
    assert float(jnp.max(jnp.abs(lam2 - lam))) < 1e-10
    bare = NavierPreconditioner.build(grid, jnp.asarray(B), jnp.asarray(p0), clamp, free, jnp.float64)
    assert float(jnp.max(jnp.abs(bare.apply(res, gauge)[0] - u))) > 1e-2  # without the cable term: not the inverse


@pytest.mark.parametrize("shape", [(8, 16), (16, 32)])
@pytest.mark.parametrize("max_mu", [0.3, 0.6, 0.9])
def test_krylov_isothermal_map_matches_the_dense_path(shape, max_mu):
    grid = asj.DiskGrid(*shape)
    g = disk_metric_with_max_mu(grid, max_mu)
    zk = asj.isothermal_coordinates(grid, g, options=asj.DiskOptions(solver=K), throw=False)
    zd = asj.isothermal_coordinates(grid, g, options=asj.DiskOptions(solver=D), throw=False)
    assert float(jnp.max(jnp.abs(zk.values - zd.values))) < 1e-10
    # the same truncation-limited Beltrami residual, or smaller (the dense LU loses digits at 32×64)
    assert float(zk.residual) <= 1.01 * float(zd.residual) + 1e-9


@pytest.mark.slow
@pytest.mark.parametrize("max_mu", [0.3, 0.6, 0.9])
def test_krylov_isothermal_map_matches_the_dense_path_at_32x64(max_mu):
    test_krylov_isothermal_map_matches_the_dense_path((32, 64), max_mu)


@pytest.mark.parametrize("shape,max_mu", [pytest.param((8, 16), 0.3, marks=pytest.mark.slow),
                                           pytest.param((8, 16), 0.6, marks=pytest.mark.slow), ((8, 16), 0.9),
                                           pytest.param((16, 32), 0.3, marks=pytest.mark.slow),
                                           pytest.param((16, 32), 0.6, marks=pytest.mark.slow)])
def test_newton_krylov_equilibrium_matches_the_dense_path(shape, max_mu):
    """max|μ| = 0.6 at 16×32 needs the line search (plain Newton diverged with both
    backends); at 0.9 Newton from the isothermal reference fails with the Krylov backend and
    the energy-descent fallback (then Newton–Krylov with GMRES(60)) finds the dense root."""
    grid = asj.DiskGrid(*shape)
    g = disk_metric_with_max_mu(grid, max_mu)
    # throw=False: 8×16 does not resolve max|μ| = 0.6 (the gauge multipliers pick up the
    # truncation error); the claim here is that both backends solve the same discrete system
    ek = asj.equilibrium(grid, g, bulk_modulus=2.0, options=asj.DiskOptions(solver=K), throw=False)
    ed = asj.equilibrium(grid, g, bulk_modulus=2.0, options=asj.DiskOptions(solver=D), throw=False)
    assert bool(ek.converged) and bool(ed.converged)
    assert float(jnp.max(jnp.abs(ek.w.values - ed.w.values))) < 1e-10
    assert float(jnp.max(jnp.abs(ek.stress - ed.stress))) < 1e-9
    # the integration-preconditioned residual is near eps on both backends (issue 43)
    assert max(float(ek.integrated_residual), float(ed.integrated_residual)) < 1e-13


@pytest.mark.slow
@pytest.mark.parametrize("shape,max_mu", [((16, 32), 0.9), ((32, 64), 0.3), ((32, 64), 0.6), ((32, 64), 0.9)])
def test_newton_krylov_equilibrium_matches_the_dense_path_on_larger_grids(shape, max_mu):
    test_newton_krylov_equilibrium_matches_the_dense_path(shape, max_mu)


def test_mixed_boundary_newton_krylov_matches_dense():
    grid = asj.DiskGrid(8, 16)
    g = disk_metric_with_max_mu(grid, 0.3)
    # a sharp clamped/free mask: the preconditioner uses the mean clamping weight, GMRES
    # absorbs the rest; stresses are singular where clamped meets free (see Mixed), so the
    # spectral residual is O(1) while both backends solve the same collocation system
    bc = asj.Mixed(np.cos(np.asarray(grid.theta)) > 0, lambda th: 0.9 * jnp.exp(1j * th))
    ek = asj.equilibrium(grid, g, bulk_modulus=2.0, options=asj.DiskOptions(boundary=bc, solver=K))
    ed = asj.equilibrium(grid, g, bulk_modulus=2.0, options=asj.DiskOptions(boundary=bc, solver=D))
    assert float(jnp.max(jnp.abs(ek.w.values - ed.w.values))) < 1e-10
    assert float(ek.boundary_residual) < 1e-9


def test_dealias_is_an_idempotent_projection_that_keeps_resolved_fields():
    grid = asj.DiskGrid(12, 24)
    rng = np.random.default_rng(3)
    f = jnp.asarray(rng.standard_normal(grid.shape))
    d = grid.dealias(f)
    assert float(jnp.max(jnp.abs(grid.dealias(d) - d))) < 1e-13
    assert float(jnp.max(jnp.abs(d - f))) > 0.1  # it does remove the top third of a random field
    X, Y = grid.xi.real, grid.xi.imag
    smooth = 1 + 0.3 * X - 0.2 * X * Y + 0.1 * Y**3  # low degree: exactly in the kept space
    assert float(jnp.max(jnp.abs(grid.dealias(smooth) - smooth))) < 1e-13
    t = jnp.broadcast_to(jnp.eye(2), grid.shape + (2, 2)) * smooth[..., None, None]  # tensor fields too
    assert float(jnp.max(jnp.abs(grid.dealias(t) - t))) < 1e-13


def test_the_flat_disk_solves_carry_no_per_mode_constants_and_integrate_gradients_to_roundoff():
    """Issue 43: the natural-BC map compiles with O(n_r²) constants (the per-parity
    diagonalisation), not the O(n_θ n_r²) per-mode inverse blocks (9 MB on 96×192 before; 271 MB
    on 256×512); the gradient integration uses no rim-derivative row, whose eps·n_r² roundoff
    was a relative scale error of 9e-12 on 128×256 (2e-10 on 256×512)."""
    from helpers import largest_constant_bytes

    grid = asj.DiskGrid(96, 192)
    g = disk_metric_with_max_mu(grid, 0.3)
    lowered = jax.jit(lambda g: asj.isothermal_coordinates(grid, g, throw=False).values).lower(g)
    assert largest_constant_bytes(lowered) <= 96 * 96 * 16  # one n_r × n_r complex matrix
    grid = asj.DiskGrid(128, 256)
    X, Y = grid.xi.real, grid.xi.imag
    f = X + 0.15 * (X * X - Y * Y) + 0.05 * jnp.exp(X) * jnp.cos(Y)
    v1, v2 = 1 + 0.3 * X + 0.05 * jnp.exp(X) * jnp.cos(Y), -0.3 * Y - 0.05 * jnp.exp(X) * jnp.sin(Y)
    w = grid.weights
    F = jax.jit(lambda a, b: db._integrate_gradient(grid, a, b)[0])(v1, v2)
    assert float(jnp.max(jnp.abs(F - (f - jnp.sum(w * f) / jnp.sum(w))))) < 5e-13


def test_the_diagonalised_dirichlet_solve_is_accurate_in_float32():
    """The flat Dirichlet solve in float32 (no iterative refinement there): a manufactured
    solution to 20 eps on 64×128 (the per-mode inverse blocks with refinement gave 80 eps)."""
    grid = asj.DiskGrid(64, 128)
    X, Y = grid.xi.real, grid.xi.imag
    u = jnp.exp(0.7 * X - Y**2) * jnp.cos(3 * Y + 2 * X) + 0.1 * jnp.sin(7 * X * Y)
    u = u - grid.nyquist(u)
    b = grid.laplacian(u).at[0].set(u[0])
    b = b - grid.nyquist(b)
    u32 = dirichlet_solve(grid, b.astype(jnp.float32))
    assert u32.dtype == jnp.float32
    assert _rel(u32.astype(jnp.float64), u) < 20 * float(jnp.finfo(jnp.float32).eps)
