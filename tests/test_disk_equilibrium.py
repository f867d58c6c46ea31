"""Nonlinear and linearised force balance on the disk, with all boundary conditions."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import activesolid_jax as asj
from activesolid_jax._core.stress import LinearEOS, first_piola

GRID = asj.DiskGrid(12, 24)


def cap_metric(grid, R=1.5):
    xi = grid.xi
    zeta = jnp.stack([xi.real, xi.imag], -1)
    h2 = R**2 - jnp.abs(xi) ** 2
    return jnp.eye(2) + zeta[..., :, None] * zeta[..., None, :] / h2[..., None, None]


def density_field(grid):
    X, Y = grid.xi.real, grid.xi.imag
    return 1.0 + 0.1 * X * Y + 0.05 * X


def refined_residual(grid, sol, g_fn, dens_fn, B, p0=1.0):
    """Force residual of the solution interpolated to a 2x finer grid (independent of the collocation)."""
    fine = asj.DiskGrid(2 * grid.n_r, 2 * grid.n_theta)
    wf = sol.w.interpolate(fine.xi)
    wv = jnp.stack([wf.real, wf.imag], -1)
    P = first_piola(fine.jacobian(wv), g_fn(fine), dens_fn(fine), LinearEOS(B, p0), p0)
    div = fine.tensor_divergence(P)
    scale = float(jnp.max(jnp.abs(P)))
    N = jnp.stack([jnp.cos(fine.theta), jnp.sin(fine.theta)], -1)
    return float(jnp.max(jnp.abs(div[1:]))) / scale, float(jnp.max(jnp.abs(jnp.einsum("kab,kb->ka", P[0], N)))) / scale


def test_free_curved_disk_force_balance_and_residual_stress():
    B = 2.0
    g = cap_metric(GRID)
    sol = asj.equilibrium(GRID, g, density=density_field(GRID), bulk_modulus=B)
    assert bool(sol.converged)
    assert float(sol.residual) <= 1e-9 and float(sol.boundary_residual) <= 1e-9
    assert float(jnp.max(jnp.abs(sol.multipliers))) < 1e-10
    # independent check on a finer grid: interior force balance and traction-free rim
    r_int, r_bc = refined_residual(GRID, sol, cap_metric, density_field, B)
    assert r_int <= 1e-7 and r_bc <= 1e-9, (r_int, r_bc)
    # curvature of g leaves residual stresses (paper Fig. example-stress)
    assert float(jnp.max(jnp.abs(sol.total_stress))) > 1e-2
    # total stress tangential on the boundary: σ·n = 0 on the physical boundary
    tangent, normal, _, _ = sol.w.boundary_geometry()
    n = jnp.stack([normal.real, normal.imag], -1)
    assert float(jnp.max(jnp.abs(jnp.einsum("kab,kb->ka", sol.total_stress[0], n)))) < 1e-9
    # the integration-preconditioned residual (issue 43): near eps at the root, and, on a solve
    # stopped after 4 Newton steps, within 3x of the true relative error of w
    assert float(sol.integrated_residual) < 1e-14
    early = asj.equilibrium(GRID, g, density=density_field(GRID), bulk_modulus=B, max_steps=4, fallback=False,
                            throw=False)
    err = float(jnp.max(jnp.abs(early.w.values - sol.w.values)) / jnp.max(jnp.abs(sol.w.values)))
    assert 1e-12 < err and err / 3 < float(early.integrated_residual) < 3 * err, (err, early.integrated_residual)


@pytest.mark.slow  # long: runs in CI's slow phase (the map's spectral convergence stays in the default suite)
def test_spectral_convergence_of_disk_equilibrium():
    vals = []
    for nr, nt in [(6, 12), (8, 16), (12, 24), (16, 32)]:
        grid = asj.DiskGrid(nr, nt)
        sol = asj.equilibrium(grid, cap_metric(grid), density=density_field(grid), bulk_modulus=2.0, throw=False)
        vals.append(sol.w.interpolate(jnp.array([0.5 + 0.3j, -0.2 + 0.9j, 1.0])))
    errs = [float(jnp.max(jnp.abs(v - vals[-1]))) for v in vals[:-1]]
    assert errs[0] > 1e2 * errs[2] and errs[2] < 1e-9, errs


def test_uniform_anisotropic_free_disk_is_stress_free_and_conformal_to_reference():
    s = 0.3
    g = jnp.broadcast_to(jnp.diag(jnp.array([1 + s, 1 - s])), GRID.shape + (2, 2))
    sol = asj.equilibrium(GRID, g, bulk_modulus=1.5, p0=2.0)
    assert float(jnp.max(jnp.abs(sol.total_stress))) < 1e-11
    z = asj.isothermal_coordinates(GRID, g).values
    np.testing.assert_allclose(z[0, 0].real, np.sqrt(1 + s), rtol=1e-11)  # docs/theory.md §2 exact map
    ratio = sol.w.values / z
    assert float(jnp.max(jnp.abs(ratio - ratio[0, 0]))) < 1e-10  # w = c z: conformal to z
    assert float(jnp.max(jnp.abs(sol.w.beltrami_coefficient() - s / (1 + np.sqrt(1 - s**2))))) < 1e-10


def test_flat_anisotropic_metric_with_top_bottom_traction():
    # App. "Statics: flat tension metric" on a disk: traction σ̄·n with σ̄ = diag(0, b);
    # the exact nonlinear answer is a homogeneous deformation with uniform stress σ̄.
    s, b, B = 0.2, 0.15, 2.0
    g = jnp.broadcast_to(jnp.diag(jnp.array([1 + s, 1 - s])), GRID.shape + (2, 2))
    sig = jnp.diag(jnp.array([0.0, b]))
    sol = asj.equilibrium(GRID, g, bulk_modulus=B, options=asj.DiskOptions(boundary=asj.StressTraction(sig)))
    assert bool(sol.converged)
    err = jnp.max(jnp.abs(sol.total_stress - sig))
    assert float(err) < 1e-10
    F = sol.w.jacobian()
    assert float(jnp.max(jnp.abs(F - F[0, 0]))) < 1e-10  # homogeneous
    # tissue elongates along the pulled direction
    assert float(F[0, 0, 1, 1]) > float(asj.isothermal_coordinates(GRID, g).map.jacobian()[0, 0, 1, 1])
    # linear theory: the same uniform stress, and Airy θ = b Re[z]²/2 up to the gauge
    lin = asj.linear_equilibrium(GRID, 0.0, 0.0, B, options=asj.DiskOptions(boundary=asj.StressTraction(sig)))
    assert float(jnp.max(jnp.abs(lin.total_stress - sig))) < 1e-11
    airy = asj.airy_stress(GRID, lin.airy)
    d = airy - lin.total_stress
    assert float(jnp.max(jnp.abs(d - d[0, 0, 0, 0] * jnp.eye(2)))) < 1e-9  # up to a uniform pressure


@pytest.mark.slow  # long: runs in CI's slow phase (README: the default suite stays short)
def test_dead_load_clamped_and_mixed_boundaries():
    g = cap_metric(GRID)
    th = GRID.theta
    b = 0.1
    t = jnp.stack([0 * th, b * jnp.sin(th)], -1)  # balanced pull on top and bottom
    sol = asj.equilibrium(GRID, g, bulk_modulus=2.0, options=asj.DiskOptions(boundary=asj.Traction(t)))
    assert bool(sol.converged) and float(sol.boundary_residual) < 1e-9
    # clamped: an elliptic boundary
    wb = 1.05 * jnp.cos(th) + 0.95j * jnp.sin(th)
    sol = asj.equilibrium(GRID, g, bulk_modulus=0.4, options=asj.DiskOptions(boundary=asj.Clamped(wb)))  # B < 1/2 is fine when clamped
    assert bool(sol.converged)
    np.testing.assert_allclose(sol.w.boundary(), wb, atol=1e-12)
    # mixed: lower half clamped at rest, upper half free (paper figure of clamped boundaries)
    mask = np.sin(np.asarray(th)) < 0
    sol = asj.equilibrium(GRID, g, bulk_modulus=2.0, options=asj.DiskOptions(boundary=asj.Mixed(mask, GRID.xi[0])))
    assert bool(sol.converged)
    np.testing.assert_allclose(sol.w.boundary()[mask], GRID.xi[0][mask], atol=1e-12)
    P = first_piola(sol.w.jacobian(), g, 1.0, LinearEOS(2.0, 1.0), 1.0)
    N = jnp.stack([jnp.cos(th), jnp.sin(th)], -1)
    assert float(jnp.max(jnp.abs(jnp.einsum("kab,kb->ka", P[0], N)[~mask]))) < 1e-10
    # the sharp clamped/free junction is singular: solved to tolerance, but not resolved (the
    # unsolved part, `truncation`, and the resolution estimate say so; `residual` is the solved one)
    assert float(sol.residual) <= sol.residual_tol
    assert float(sol.truncation) > 1e-6 and not bool(sol.resolved)
    # a smooth clamped-to-free blend is resolved spectrally
    c = lambda t: 0.5 * (1 - np.tanh(np.sin(t) / 0.8))  # noqa: E731
    fine = asj.DiskGrid(16, 48)
    sol = asj.equilibrium(fine, cap_metric(fine), bulk_modulus=2.0, options=asj.DiskOptions(boundary=asj.Mixed(c, fine.xi[0])))
    assert bool(sol.converged) and float(sol.residual) < 1e-9


def test_unbalanced_traction_and_bad_boundary_input():
    g = cap_metric(GRID)
    th = GRID.theta
    with pytest.raises(ValueError, match="not balanced"):
        asj.equilibrium(GRID, g, bulk_modulus=2.0, options=asj.DiskOptions(boundary=asj.Traction(jnp.stack([0 * th + 0.1, 0 * th], -1))))
    with pytest.raises(ValueError, match="`traction` must have shape"):
        asj.equilibrium(GRID, g, bulk_modulus=2.0, options=asj.DiskOptions(boundary=asj.Traction(jnp.zeros((5, 2)))))
    with pytest.raises(TypeError, match="`boundary`"):
        asj.equilibrium(GRID, g, bulk_modulus=2.0, options=asj.DiskOptions(boundary="glued"))
    with pytest.raises(ValueError, match="B must be > 1/2"):
        asj.equilibrium(GRID, g, bulk_modulus=0.4)
    with pytest.raises(ValueError, match="NaN"):
        asj.equilibrium(GRID, g, bulk_modulus=2.0, options=asj.DiskOptions(boundary=asj.Clamped(jnp.full(GRID.n_theta, jnp.nan))))


@pytest.mark.slow  # long: runs in CI's slow phase (README: the default suite stays short)
def test_nonlinear_approaches_linear_theory_quadratically_on_the_disk():
    # g = e^{2εφ} I with φ = 0 on the rim has natural z = ξ and log λ_g = εφ
    grid = GRID
    X, Y = grid.xi.real, grid.xi.imag
    phi = (1 - X**2 - Y**2) * (1 + X + 0.5 * X * Y)
    psi = jnp.cos(X - 2 * Y)
    B = 1.7
    errs, serrs = [], []
    for eps in (4e-3, 2e-3, 1e-3):
        g = jnp.exp(2 * eps * phi)[..., None, None] * jnp.eye(2)
        nl = asj.equilibrium(grid, g, density=1 + eps * psi, bulk_modulus=B)
        lin = asj.linear_equilibrium(grid, eps * phi, eps * psi, B)
        u_nl = nl.w.values - grid.xi
        u_lin = lin.displacement[..., 0] + 1j * lin.displacement[..., 1]
        errs.append(float(jnp.max(jnp.abs(u_nl - u_lin))))
        serrs.append(float(jnp.max(jnp.abs(nl.total_stress - lin.total_stress))))
        assert float(jnp.max(jnp.abs(u_lin))) > 1e-2 * eps
    for e in (errs, serrs):
        rates = np.log2(np.array(e[:-1]) / np.array(e[1:]))
        assert np.all(rates > 1.8), (e, rates)


def test_linear_clamped_and_airy_biharmonic():
    grid = GRID
    X, Y = grid.xi.real, grid.xi.imag
    ll = 0.01 * (1 - X**2 - Y**2) * (1 + X)
    dn = 0.02 * X * Y
    B = 1.3
    for bc in (asj.Free(), asj.Clamped(grid.xi[0] + 0.01 * jnp.exp(2j * grid.theta))):
        lin = asj.linear_equilibrium(grid, ll, dn, B, options=asj.DiskOptions(boundary=bc))
        assert float(lin.residual) < 1e-9
        # Airy: Δ²θ = Δδn - Δ log λ / B (corrected eq. Airy_linear), away from the rim
        lhs = grid.laplacian(grid.laplacian(lin.airy))
        rhs = grid.laplacian(dn) - grid.laplacian(ll) / B
        assert float(jnp.max(jnp.abs(lhs - rhs)[2:])) < 1e-7
        d = asj.airy_stress(grid, lin.airy) - lin.total_stress
        assert float(jnp.max(jnp.abs(d - d[0, 0, 0, 0] * jnp.eye(2)))) < 1e-9
    np.testing.assert_allclose(lin.displacement[0, :, 0] + 1j * lin.displacement[0, :, 1],
                               0.01 * jnp.exp(2j * grid.theta), atol=1e-12)


def test_direct_airy_solve_matches_navier_form():
    grid = GRID
    X, Y = grid.xi.real, grid.xi.imag
    ll = 0.01 * (1 - X**2 - Y**2) * (1 + X)
    dn = 0.02 * X * Y
    th = grid.theta
    bcs = (asj.Free(), asj.Traction(jnp.stack([0 * th, 0.05 * jnp.sin(th)], -1)),
           asj.StressTraction(jnp.array([[0.02, 0.01], [0.01, -0.03]])))
    for bc in bcs:
        lin = asj.linear_equilibrium(grid, ll, dn, 1.3, options=asj.DiskOptions(boundary=bc))
        theta, sig = asj.airy_disk(grid, ll, dn, 1.3, boundary=bc)
        assert float(jnp.max(jnp.abs(sig - lin.total_stress))) < 1e-8 * float(jnp.max(jnp.abs(sig)))
    with pytest.raises(ValueError, match="Airy form"):
        asj.airy_disk(grid, ll, dn, 1.3, boundary=asj.Clamped(grid.xi[0]))


def test_conformal_isogonal_decomposition_recovers_parts():
    grid = asj.DiskGrid(16, 32)
    xi = grid.xi
    X, Y = xi.real, xi.imag
    theta = jnp.exp(0.5 * X) * jnp.cos(Y + 0.5 * X * Y)
    nu = 0.3 * xi**2 + 0.1j * xi**3 + 0.2j * xi  # conformal, ν(0) = 0, Re ν'(0) = 0
    u = grid.gradient(theta) + jnp.stack([nu.real, nu.imag], -1)
    th, nu_rec, defect = asj.conformal_isogonal_decomposition(grid, u)
    assert float(defect) < 1e-8
    assert float(jnp.max(jnp.abs(nu_rec - nu))) < 1e-8
    d = th - theta
    assert float(jnp.max(jnp.abs(d - grid.mean(d)))) < 1e-8


@pytest.mark.slow  # long: runs in CI's slow phase (README: the default suite stays short)
def test_gradients_through_disk_solvers_match_finite_differences():
    grid = asj.DiskGrid(8, 16)
    g0 = cap_metric(grid)
    X, Y = grid.xi.real, grid.xi.imag
    dg = jnp.stack([jnp.stack([X * Y, 0.5 * X], -1), jnp.stack([0.5 * X, Y**2], -1)], -2)

    def iso_loss(e):
        z = asj.isothermal_coordinates(grid, g0 + e * dg).values
        return jnp.sum(jnp.abs(z[0]) ** 2) + jnp.real(jnp.sum(z * jnp.conj(grid.xi)))

    def eq_loss(e, rho):
        sol = asj.equilibrium(grid, g0 + e * dg, density=rho, bulk_modulus=2.0, throw=False)
        return jnp.sum(jnp.abs(sol.w.boundary()) ** 2) + jnp.sum(sol.pressure * grid.weights)

    def flow_loss(a):
        z = asj.isothermal_coordinates(grid, g0).map
        zdot = asj.beltrami_flow(grid, z, a * (0.2 + 0.1j * X), options=asj.DiskOptions(trace_rate=a * 0.05 * jnp.cos(grid.theta))).values
        return jnp.sum(jnp.abs(zdot) ** 2 * grid.weights) * (1 + a)

    def lin_loss(B):
        lin = asj.linear_equilibrium(grid, 0.01 * (1 - X**2 - Y**2) * X, 0.02 * Y, B)
        return jnp.sum(lin.displacement**2) + jnp.sum(lin.total_stress**2)

    h = 1e-5
    cases = [(iso_loss, 0.05), (lambda e: eq_loss(e, 1.0), 0.05), (lambda r: eq_loss(0.0, r), 1.1),
             (flow_loss, 0.7), (lin_loss, 1.4)]
    for f, x0 in cases:
        ad = float(jax.grad(f)(x0))
        fd = float((f(x0 + h) - f(x0 - h)) / (2 * h))
        assert abs(ad - fd) <= 1e-6 * max(abs(fd), 1.0), (ad, fd)


@pytest.mark.slow  # ~35 s on 2 cores (a nonlinear and a linear disk solve); moved out of the default suite for its 8-minute budget
def test_curved_cap_residual_stress_matches_consistent_linear_theory():
    """App. "Statics: non-flat tension metric", consistent version (see notebooks/disk_statics).

    Spherical cap of radius R over the unit disk, Euclidean adjacency (uniform cell
    density n_ξ = 1). In the natural reference z the sources of the linear theory are
    log λ_g (Δ_g log λ = -K_g, zero on the rim) and δn = 1/det Dz - 1; the curvature
    K_g = 1/R² sets ε. The nonlinear displacement w - z must approach the linear one
    as O(ε²), and the total stress is tangential at the rim and non-zero inside.
    """
    grid = GRID
    B = 3.0
    errs, serrs = [], []
    for R in (4.0, 8.0, 16.0):
        g = cap_metric(grid, R)
        z = asj.isothermal_coordinates(grid, g).map
        ll = asj.log_conformal_factor(grid, g)
        dn = 1.0 / jnp.linalg.det(z.jacobian()) - 1.0
        nl = asj.equilibrium(grid, g, bulk_modulus=B)
        lin = asj.linear_equilibrium(grid, ll, dn, B)
        u_lin = lin.displacement[..., 0] + 1j * lin.displacement[..., 1]
        errs.append(float(jnp.max(jnp.abs(nl.w.values - z.values - u_lin))))
        serrs.append(float(jnp.max(jnp.abs(nl.total_stress - lin.total_stress))))
        assert float(jnp.max(jnp.abs(lin.total_stress))) > 0.05 / R**2  # residual stress ∝ K_g
    for e in (errs, serrs):
        rates = np.log(np.array(e[:-1]) / np.array(e[1:])) / np.log(4.0)  # ε = 1/R² falls 4x per step
        assert np.all(rates > 1.8), (e, rates)
