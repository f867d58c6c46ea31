"""Disk grid, natural-BC and disk-normalised isothermal maps, flow form and Green's function."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import activesolid_jax as asj
from activesolid_jax._core.geometry import tensor_from_complex


def smooth(x, y):
    return jnp.exp(0.7 * x - y**2 + 0.3 * x * y) * jnp.cos(2 * y + x)


def test_disk_grid_spectral_derivatives_quadrature_interpolation():
    errs = []
    for nr, nt in [(8, 16), (12, 24), (16, 32), (24, 48)]:
        grid = asj.DiskGrid(nr, nt)
        X, Y = grid.xi.real, grid.xi.imag
        f = smooth(X, Y)
        fx = jax.vmap(jax.vmap(jax.grad(smooth, 0)))(X, Y)
        fy = jax.vmap(jax.vmap(jax.grad(smooth, 1)))(X, Y)
        e_d = float(jnp.max(jnp.abs(grid.partial(f, 0) - fx)) + jnp.max(jnp.abs(grid.partial(f, 1) - fy)))
        pts = jnp.array([0.0, 0.3 + 0.2j, -0.5 + 0.7j, 1.0, 0.999j, -0.1 - 0.95j])
        e_i = float(jnp.max(jnp.abs(grid.interpolate(f, pts) - smooth(pts.real, pts.imag))))
        errs.append((e_d, e_i))
    e_d, e_i = np.array(errs).T
    assert np.all(np.diff(np.log10(e_d)) < -1.0) and e_d[-1] < 1e-10
    assert np.all(np.diff(np.log10(e_i)) < -1.0) and e_i[-1] < 1e-12
    # ∫_D exp(x) dA = 2π I1(1); ∫_D r² dA = π/2
    grid = asj.DiskGrid(12, 24)
    i1 = 0.565159103992485027  # modified Bessel I1(1)
    assert abs(float(grid.integrate(jnp.exp(grid.xi.real))) - 2 * np.pi * i1) < 1e-13
    assert abs(float(grid.integrate(jnp.abs(grid.xi) ** 2)) - np.pi / 2) < 1e-13


def _manufactured(grid):
    xi = grid.xi
    X, Y = xi.real, xi.imag
    z = xi + 0.15 * xi**2 + 0.1 * jnp.conj(xi) + 0.05j * jnp.conj(xi) ** 2 + 0.05 * jnp.exp(xi) * jnp.conj(xi)
    zt = asj.DiskMap(grid, z)
    lam = jnp.exp(0.3 * (1 - jnp.abs(xi) ** 2) * (1 + 0.5 * X + 0.3 * Y * X))  # λ = 1 on the rim
    return zt, lam[..., None, None] ** 2 * asj.pullback(zt.jacobian())


def test_natural_isothermal_map_recovers_manufactured_solution_spectrally():
    errs = []
    for nr, nt in [(8, 16), (12, 24), (16, 32), (32, 64)]:
        grid = asj.DiskGrid(nr, nt)
        zt, g = _manufactured(grid)
        sol = asj.isothermal_coordinates(grid, g, throw=False)
        assert bool(sol.converged)
        o = jnp.zeros(1, complex)
        z0, dz0 = grid.interpolate(zt.values, o)[0], grid.interpolate(zt.wirtinger()[0], o)[0]
        ref = (zt.values - z0) * jnp.exp(-1j * jnp.angle(dz0))  # gauge z(0)=0, arg ∂z(0)=0; no scaling
        errs.append(float(jnp.max(jnp.abs(sol.values - ref))))
    assert errs[0] > 1e3 * errs[2], errs
    assert errs[1] > 30 * errs[2], errs
    assert errs[-1] <= 1e-10, errs


def _cap(grid, R):
    xi = grid.xi
    zeta = jnp.stack([xi.real, xi.imag], -1)
    h2 = R**2 - jnp.abs(xi) ** 2
    g = jnp.eye(2) + zeta[..., :, None] * zeta[..., None, :] / h2[..., None, None]
    z = (R + np.sqrt(R**2 - 1)) * xi / (R + jnp.sqrt(h2))  # stereographic, λ = 1 on the rim
    return g, z


@pytest.mark.parametrize("R", [1.5, 3.0])
def test_spherical_cap_map_and_curvature(R):
    errs, kerrs = [], []
    for nr, nt in [(8, 16), (12, 24), (24, 48)]:
        grid = asj.DiskGrid(nr, nt)
        g, z = _cap(grid, R)
        kerrs.append(float(jnp.max(jnp.abs(asj.gaussian_curvature(grid, g) - 1 / R**2))))
        errs.append(float(jnp.max(jnp.abs(asj.isothermal_coordinates(grid, g).values - z))))
    if R < 2:  # R = 3 is resolved to roundoff already on the coarsest grid
        assert errs[0] > 1e2 * errs[1] and kerrs[0] > 1e2 * kerrs[1], (errs, kerrs)
    assert errs[-1] <= 1e-10 and kerrs[-1] <= 1e-10, (errs, kerrs)
    lam = asj.conformal_factor(grid, g, asj.isothermal_coordinates(grid, g).map)
    assert float(jnp.max(jnp.abs(lam[0] - 1))) < 1e-8  # natural BC, through spectral derivatives of z


def _qc_disk_map(grid):
    xi = grid.xi
    X, Y = xi.real, xi.imag
    zt = asj.DiskMap(grid, xi * (1 + 0.1 * (1 - jnp.abs(xi) ** 2) * (X + 0.5j * Y + 0.3 * X * Y)))
    lam = jnp.exp(0.2 * X - 0.1 * Y**2 + 0.1 * X * Y)
    return zt, lam[..., None, None] ** 2 * asj.pullback(zt.jacobian())


def test_disk_normalization_and_conformal_map_to_natural_domain():
    grid = asj.DiskGrid(16, 32)
    zt, g = _qc_disk_map(grid)  # zt maps D onto D, so it is ẑ up to a rotation
    dn = asj.disk_normalization(grid, g)
    zh = dn.zhat.values
    rot = jnp.sum(zh * jnp.conj(zt.values))
    rot = rot / jnp.abs(rot)
    assert float(jnp.max(jnp.abs(zh - rot * zt.values))) < 1e-10
    assert float(jnp.max(jnp.abs(jnp.abs(dn.boundary_points()) - 1))) < 1e-11
    same = asj.isothermal_coordinates(grid, g, options=asj.DiskOptions(normalization="disk")).values
    assert float(jnp.max(jnp.abs(same - zh))) < 1e-13
    # appendix tools: Cauchy integral and Poisson kernel reproduce interior values
    pts = zh[8:, ::3].ravel()
    assert float(jnp.max(jnp.abs(dn.cauchy_integral(pts) - dn.z.values[8:, ::3].ravel()))) < 1e-11
    logl = jnp.log(dn.scale_factor())
    assert float(jnp.max(jnp.abs(dn.poisson(logl[0], pts) - logl[8:, ::3].ravel()))) < 1e-11
    # boundary curvature from λ and ∂_n log λ equals the curvature of the curve z(∂D)
    kappa_curve = dn.z.boundary_geometry()[3]
    assert float(jnp.max(jnp.abs(dn.boundary_curvature() - kappa_curve))) < 1e-8


def test_flow_form_natural_bc_matches_time_derivative_and_pde():
    grid = asj.DiskGrid(16, 32)
    xi = grid.xi
    X, Y = xi.real, xi.imag
    zt, g = _qc_disk_map(grid)
    lam = jnp.exp(0.2 * (1 - jnp.abs(xi) ** 2) * (1 + X * Y))
    g = lam[..., None, None] ** 2 * asj.pullback(zt.jacobian())
    z = asj.isothermal_coordinates(grid, g).map
    m_zz = 0.3 * (1 + 0.5j * X + 0.2 * Y**2)
    m_zzbar = 0.2 * (1 + X - 0.5 * Y)  # interior trace part: must not matter
    Dz = z.jacobian()
    lz = asj.conformal_factor(grid, g, z)
    gdot = lz[..., None, None] ** 2 * jnp.swapaxes(Dz, -1, -2) @ tensor_from_complex(m_zzbar, m_zz) @ Dz
    eps = 1e-5
    fd = (asj.isothermal_coordinates(grid, g + eps * gdot).values
          - asj.isothermal_coordinates(grid, g - eps * gdot).values) / (2 * eps)
    flow = asj.beltrami_flow(grid, z, m_zz / 4, options=asj.DiskOptions(trace_rate=m_zzbar[0] / 4))
    assert bool(flow.converged)
    zdot = flow.values
    assert float(jnp.max(jnp.abs(fd - zdot))) < 1e-7
    # the PDE and the boundary condition in the current z-frame
    a, b = z.wirtinger()
    J = jnp.abs(a) ** 2 - jnp.abs(b) ** 2
    Fx, Fxb = grid.d(zdot), grid.dbar(zdot)
    assert float(jnp.max(jnp.abs((a * Fxb - b * Fx) / J - m_zz / 4))) < 1e-10
    F_z = (jnp.conj(a) * Fx - jnp.conj(b) * Fxb) / J
    assert float(jnp.max(jnp.abs(jnp.real(F_z[0]) - m_zzbar[0] / 4))) < 1e-10


def test_greens_function_matches_flow_form_on_the_disk():
    grid = asj.DiskGrid(24, 48)
    xi = grid.xi
    X, Y = xi.real, xi.imag
    nu = 0.1 * (1 + X + 0.5j * Y - 0.3 * X * Y)
    zdot = asj.beltrami_flow(grid, asj.DiskMap(grid, xi), nu, options=asj.DiskOptions(normalization="disk")).values
    pts = np.array([0.3 + 0.2j, -0.4 + 0.1j, 0.1 - 0.5j, 0.6j, -0.2 - 0.2j])
    gf = asj.greens_flow(grid, nu, pts)
    d = gf - grid.interpolate(zdot, jnp.asarray(pts))
    # the two gauges (Green's: fixes 0 and 1; ours: Riemann-map rotation) differ by an
    # infinitesimal rotation i ω z, one real number
    omega = jnp.real(jnp.sum(jnp.conj(1j * pts) * d)) / jnp.sum(jnp.abs(pts) ** 2)
    assert float(jnp.max(jnp.abs(d - 1j * omega * pts))) < 1e-8
    # the disk stays a disk: ż is tangent to the circle at the boundary nodes
    assert float(jnp.max(jnp.abs(jnp.real(jnp.conj(xi[0]) * zdot[0])))) < 1e-11


@pytest.mark.slow
def test_disk_isothermal_map_at_max_mu_0p97_converges_spectrally():
    """max|μ_g| = 0.97 (eigenvalue ratio of g about 4000): the default Krylov backend converges
    on every grid; the error against a 64×128 solution falls spectrally, and the coarse grids
    are reported converged-but-unresolved (a warning, not an error)."""
    import warnings

    from helpers import disk_metric_with_max_mu

    sols = {}
    for nr in (16, 24, 32, 48, 64):
        grid = asj.DiskGrid(nr, 2 * nr)
        with warnings.catch_warnings(record=True) as rec:
            warnings.simplefilter("always")
            sol = asj.isothermal_coordinates(grid, disk_metric_with_max_mu(grid, 0.97))
        assert bool(sol.converged)
        assert (not bool(sol.resolved)) == any(issubclass(w.category, asj.ResolutionWarning) for w in rec)
        sols[nr] = (grid, sol)
    fine = sols[64][1].map
    errs = []
    for nr in (16, 24, 32, 48):
        grid, sol = sols[nr]
        ref = fine.interpolate(grid.xi.ravel()).reshape(grid.shape)
        errs.append(float(jnp.max(jnp.abs(sol.values - ref))))
    assert errs[0] > 10 * errs[1] > 100 * errs[2] > 1000 * errs[3], errs
    assert errs[3] < 1e-7
    assert not bool(sols[16][1].resolved) and bool(sols[64][1].resolved)
    assert float(sols[64][1].residual) < 1e-6
