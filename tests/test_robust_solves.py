"""Globalised force balance: the energy-descent fallback on strongly anisotropic random metrics."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import activesolid_jax as asj
from activesolid_jax._core.geometry import det2, inv2
from activesolid_jax._core.stress import pressure_energy_density, resolve_eos
from helpers import assert_grad_matches_central_fd, independent_force_residual, random_disk_metric, random_torus_metric


def test_pressure_energy_is_the_antiderivative_of_minus_the_pressure():
    eos = resolve_eos(None, 2.0, jnp.asarray(1.0))
    J = jnp.linspace(0.2, 5.0, 9)
    n, B = 1.3, 2.0
    exact = -((1 - B) * (J - 1) + B * n * jnp.log(J))  # closed form for the linear EOS
    assert float(jnp.max(jnp.abs(pressure_energy_density(J, n, eos) - exact))) < 1e-13
    dW = jax.vmap(jax.grad(lambda j: pressure_energy_density(j, n, eos)))(J)
    assert float(jnp.max(jnp.abs(dW + eos(n / J)))) < 1e-12


@pytest.mark.parametrize("seed", [0, pytest.param(1, marks=pytest.mark.slow), pytest.param(2, marks=pytest.mark.slow)])
def test_torus_equilibrium_solves_random_metrics_at_max_mu_0p9(seed):
    """Plain Newton stalls on these (indefinite Hessian at the isothermal reference); the
    L-BFGS descent of the energy brings it into Newton's basin."""
    grid = asj.PeriodicGrid(32)
    g = random_torus_metric(grid, seed, 0.9)
    e = asj.equilibrium(grid, g, bulk_modulus=2.0)  # throws on failure
    assert int(e.descent_steps) > 0
    # independent check of the force balance: div of the total Cauchy stress in physical
    # coordinates, via the Piola identity Div P = 0 with P = J σ_tot F^{-T}
    F = e.w.jacobian()
    J = det2(F)
    P = J[..., None, None] * jnp.einsum("...ab,...cb->...ac", e.total_stress, inv2(F))
    div = grid.tensor_divergence(P)
    assert float(jnp.max(jnp.abs(div))) < 1e-8 * float(jnp.max(jnp.abs(P)))
    assert float(jnp.min(J)) > 0


def test_an_unresolved_metric_whose_reference_folds_gets_a_clear_error():
    grid = asj.PeriodicGrid(16)
    g = random_torus_metric(grid, 0, 0.9)  # the discrete isothermal map folds at one node
    with pytest.raises(asj.ConvergenceError, match="folds on this grid"):
        asj.equilibrium(grid, g, bulk_modulus=2.0)
    with pytest.raises(Exception, match="folds on this grid"):
        jax.jit(lambda g_: asj.equilibrium(grid, g_, bulk_modulus=2.0).w.values)(g)


def test_traced_calls_without_fallback_report_failure():
    """Under jit the default is plain damped Newton (no lax.cond); a metric that needs the
    fallback is then a clear runtime error, not a silent result."""
    grid = asj.PeriodicGrid(16)
    g = random_torus_metric(grid, 2, 0.9)
    f = jax.jit(lambda g_: asj.equilibrium(grid, g_, bulk_modulus=2.0, throw=False).converged)
    assert not bool(f(g))
    assert int(asj.equilibrium(grid, g, bulk_modulus=2.0).descent_steps) > 0  # eager: the fallback runs


def test_torus_fallback_is_not_taken_when_newton_converges():
    grid = asj.PeriodicGrid(16)
    g = random_torus_metric(grid, 2, 0.2)
    e = asj.equilibrium(grid, g, bulk_modulus=2.0)
    assert int(e.descent_steps) == 0


@pytest.mark.slow  # long: runs in CI's slow phase (README: the default suite stays short)
def test_torus_gradient_through_the_fallback_matches_central_differences():
    """The fallback only moves the starting point: the implicit adjoint at the root is the
    same, so the gradient is exact whichever branch found the root. Under ``grad`` the
    fallback is opt-in (``fallback=True``: both branches in a ``lax.cond``)."""
    grid = asj.PeriodicGrid(16)
    g = random_torus_metric(grid, 2, 0.9)
    assert int(asj.equilibrium(grid, g, bulk_modulus=2.0).descent_steps) > 0
    X = grid.xi.real

    def loss(p):
        e = asj.equilibrium(grid, g, bulk_modulus=p[0], density=1.0 + p[1] * jnp.cos(X), fallback=True)
        return jnp.sum(jnp.sin(X) * e.w.values.real) * grid.cell_area

    grad = assert_grad_matches_central_fd(loss, jnp.array([2.0, 0.05]), h=1e-5, rtol=1e-6)
    assert float(jnp.max(jnp.abs(grad))) > 1e-2  # a gradient that is not trivially zero


@pytest.mark.parametrize("seed", [0, pytest.param(1, marks=pytest.mark.slow), pytest.param(2, marks=pytest.mark.slow)])
def test_disk_equilibrium_solves_random_metrics_at_max_mu_0p6(seed):
    """16×32 free disk: Newton from the isothermal reference diverged on these before the
    fallback (0/6 at max|μ| 0.3 in the fifth session)."""
    grid = asj.DiskGrid(16, 32)
    g = random_disk_metric(grid, seed, 0.6)
    e = asj.equilibrium(grid, g, bulk_modulus=2.0)  # throws on failure
    assert float(e.boundary_residual) < 1e-9
    assert float(jnp.min(det2(e.w.jacobian()))) > 0


RIMS = {
    "clamped": (asj.Clamped(lambda th: 0.8 * jnp.exp(1j * th)), 0.6),
    "traction": (asj.Traction(lambda th: 0.05 * jnp.stack([jnp.cos(2 * th), -jnp.sin(2 * th)], -1)), 0.7),
    "isotropic-follower": (asj.StressTraction(0.1 * jnp.eye(2)), 0.7),
}


@pytest.mark.parametrize("rim", [
    "clamped", pytest.param("traction", marks=pytest.mark.slow), pytest.param("isotropic-follower", marks=pytest.mark.slow)])
def test_disk_descent_for_conservative_rims(rim):
    """Clamped rims, dead loads and isotropic follower loads derive from a potential, so the
    energy-descent fallback applies to them as to the free rim: on these 16×32 metrics Newton
    from the isothermal reference fails, the fallback converges and the result passes the
    independent residual check."""
    bc, max_mu = RIMS[rim]
    grid = asj.DiskGrid(16, 32)
    g = random_disk_metric(grid, 1, max_mu)
    plain = asj.equilibrium(grid, g, bulk_modulus=2.0, options=asj.DiskOptions(boundary=bc), throw=False, fallback=False)
    assert not bool(plain.converged)
    # throw=False: a dead load on a deforming rim exerts a small torque about the current
    # shape, which throw=True reports as an unbalanced load; converged is checked here
    e = asj.equilibrium(grid, g, bulk_modulus=2.0, options=asj.DiskOptions(boundary=bc), throw=False)
    assert bool(e.converged)
    assert int(e.descent_steps) > 0
    assert float(e.boundary_residual) < 1e-9
    assert independent_force_residual(grid, e) < 1e-8
    assert float(jnp.min(det2(e.w.jacobian()))) > 0


def test_disk_descent_only_for_conservative_rims():
    """A blended clamp and an anisotropic follower load have no energy: they keep the
    globalised Newton solve alone (the field says so)."""
    from activesolid_jax.disk._descent import _CONSERVATIVE

    def _descent_kind(rim):
        kind = rim.descent_kind()
        return kind if kind in _CONSERVATIVE else ""

    assert _descent_kind(asj.Free()) == "dead" and _descent_kind(asj.Clamped(lambda th: jnp.exp(1j * th))) == "clamped"
    assert _descent_kind(asj.StressTraction(0.1 * jnp.eye(2))) == "follower"
    assert _descent_kind(asj.StressTraction(jnp.diag(jnp.array([0.1, 0.2])))) == ""
    grid = asj.DiskGrid(8, 16)
    g = random_disk_metric(grid, 0, 0.2)
    mixed = asj.Mixed(lambda th: 0.5 + 0.5 * np.cos(th), lambda th: 0.9 * jnp.exp(1j * th))
    assert _descent_kind(mixed) == ""
    e = asj.equilibrium(grid, g, bulk_modulus=2.0, options=asj.DiskOptions(boundary=mixed), throw=False)
    assert int(e.descent_steps) == 0


def test_converged_but_unresolved_warns_and_require_resolved_raises():
    """`converged` and `resolved` are separate verdicts with one policy on both grids; the
    estimate falls spectrally as the grid is refined."""
    est = []
    for n in (16, 32, 64):
        grid = asj.PeriodicGrid(n)
        g = random_torus_metric(grid, 2, 0.3)
        if n < 64:
            with pytest.warns(asj.ResolutionWarning, match=f"try a {2 * n}×{2 * n} grid"):
                e = asj.equilibrium(grid, g, bulk_modulus=2.0)
            assert bool(e.converged) and not bool(e.resolved)
        else:
            e = asj.equilibrium(grid, g, bulk_modulus=2.0)
            assert bool(e.resolved)
        est.append(float(e.resolution))
    assert est[1] < est[0] / 10 and est[2] < est[1] / 100
    grid = asj.PeriodicGrid(16)
    g = random_torus_metric(grid, 2, 0.3)
    with pytest.raises(asj.ResolutionError, match="spectral-tail estimate"):
        asj.equilibrium(grid, g, bulk_modulus=2.0, require_resolved=True)
    with pytest.warns(asj.ResolutionWarning, match="isothermal_coordinates"):
        z = asj.isothermal_coordinates(grid, g)
    assert bool(z.converged) and not bool(z.resolved)

    disk = asj.DiskGrid(8, 16)
    gd = random_disk_metric(disk, 1, 0.3)
    with pytest.warns(asj.ResolutionWarning, match="try a 16×32 grid"):
        ed = asj.equilibrium(disk, gd, bulk_modulus=2.0, throw=False)
    assert bool(ed.converged) and not bool(ed.resolved)
    with pytest.raises(asj.ResolutionError):
        asj.equilibrium(disk, gd, bulk_modulus=2.0, throw=False, require_resolved=True)


def test_disk_isothermal_map_has_the_torus_policy():
    """A disk map whose Beltrami residual is truncation (above the old 1e-4 acceptance,
    below the 1e-2 gross-failure bound) is converged-but-unresolved: a warning, not a
    ConvergenceError; ``require_resolved`` raises; a refined grid is resolved."""
    disk = asj.DiskGrid(8, 16)
    g = random_disk_metric(disk, 0, 0.6)
    with pytest.warns(asj.ResolutionWarning, match="isothermal_coordinates.*try a 16×32 grid"):
        z = asj.isothermal_coordinates(disk, g)  # throw=True: raises only when the solve fails
    assert bool(z.converged) and not bool(z.resolved)
    assert 1e-4 < float(z.residual) < 1e-2
    with pytest.raises(asj.ResolutionError):
        asj.isothermal_coordinates(disk, g, require_resolved=True)
    fine = asj.DiskGrid(32, 64)
    zf = asj.isothermal_coordinates(fine, random_disk_metric(fine, 0, 0.6))
    assert bool(zf.resolved) and float(zf.residual) < 1e-6


def test_linear_solutions_report_both_verdicts():
    """The linearised solvers carry `converged`, `resolution` and `resolved` as every static
    solution does; the estimate falls spectrally with the grid (torus; the disk in the slow
    test below)."""
    import warnings

    est = {}
    for n in (8, 16, 32):
        grid = asj.PeriodicGrid(n)
        X, Y = grid.xi.real, grid.xi.imag
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", asj.ResolutionWarning)
            lin = asj.linear_equilibrium(grid, 0.05 * jnp.exp(jnp.sin(X) * jnp.cos(Y)), 0.0, 2.0)
        assert bool(lin.converged)
        est[n] = float(lin.resolution)
    assert est[16] < est[8] / 100 and est[32] < max(est[16] / 100, 1e-14) and bool(lin.resolved)
    with pytest.raises(asj.ResolutionError):
        asj.linear_equilibrium(asj.PeriodicGrid(8), 0.05 * jnp.exp(jnp.sin(asj.PeriodicGrid(8).xi.real)), 0.0, 2.0,
                               require_resolved=True)


@pytest.mark.slow
def test_disk_linear_solution_reports_both_verdicts():
    import warnings

    dest = []
    for nr in (8, 16):
        disk = asj.DiskGrid(nr, 2 * nr)
        X, Y = disk.xi.real, disk.xi.imag
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", asj.ResolutionWarning)
            dl = asj.linear_equilibrium(disk, 0.02 * jnp.exp(X) * jnp.cos(3 * Y), 0.01 * Y, 2.0)
        assert bool(dl.converged)
        dest.append(float(dl.resolution))
    assert dest[1] < dest[0] / 100


def test_trajectory_arrays_plug_into_the_statics():
    """``total_stress(grid, g, traj.w[-1], ...)`` and friends accept node positions on both
    grids (``grid.map``): the torus affine part is exact from the periods and, without them,
    recovered by the spectral least-squares fit."""
    import warnings

    for grid in (asj.PeriodicGrid(16), asj.DiskGrid(8, 16)):
        g = (random_torus_metric if isinstance(grid, asj.PeriodicGrid) else random_disk_metric)(grid, 1, 0.2)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", asj.ResolutionWarning)
            e = asj.equilibrium(grid, g, bulk_modulus=2.0)
        ref = asj.total_stress(grid, g, e.w, bulk_modulus=2.0)
        got = asj.total_stress(grid, g, e.w.values, bulk_modulus=2.0)
        assert float(jnp.max(jnp.abs(got - ref))) < 1e-10 * float(jnp.max(jnp.abs(ref)))
        z = asj.isothermal_coordinates(grid, g, throw=False).map
        lam = asj.conformal_factor(grid, g, z.values)
        assert float(jnp.max(jnp.abs(lam - asj.conformal_factor(grid, g, z)))) < 1e-10
        if isinstance(grid, asj.PeriodicGrid):
            exact = grid.map(e.w.values, periods=jnp.stack(e.w.periods))
            assert abs(complex(exact.a - e.w.a)) < 1e-12 and abs(complex(exact.b - e.w.b)) < 1e-12
            fit = grid.map(e.w.values)
            assert abs(complex(fit.a - e.w.a)) < 1e-9 and abs(complex(fit.b - e.w.b)) < 1e-9
    with pytest.raises(ValueError, match="`w`"):
        asj.total_stress(asj.PeriodicGrid(16), random_torus_metric(asj.PeriodicGrid(16), 1, 0.2),
                         jnp.zeros((8, 8), complex), bulk_modulus=2.0)


@pytest.mark.slow  # ~38 s on 2 cores (compiles four solvers on two grids); moved out of the default suite for its 8-minute budget
def test_one_name_per_problem_on_both_grids():
    """`equilibrium`, `linear_equilibrium` and `airy_stress` take either grid; each returns
    its domain's final solution class, an instance of the one abstract class per problem."""
    import warnings

    final = {"torus": (asj.TorusEquilibriumSolution, asj.TorusLinearSolution),
             "disk": (asj.DiskEquilibriumSolution, asj.DiskLinearSolution)}
    for kind, grid in (("torus", asj.PeriodicGrid(8)), ("disk", asj.DiskGrid(8, 16))):
        X, Y = grid.xi.real, grid.xi.imag
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", asj.ResolutionWarning)
            lin = asj.linear_equilibrium(grid, 0.02 * jnp.sin(X) * jnp.cos(Y), 0.01 * jnp.sin(Y), 2.0)
            eq = asj.equilibrium(grid, jnp.broadcast_to(jnp.diag(jnp.array([1.1, 0.9])), grid.shape + (2, 2)),
                                 bulk_modulus=2.0)
        assert type(eq) is final[kind][0] and isinstance(eq, asj.EquilibriumSolution)
        assert type(lin) is final[kind][1] and isinstance(lin, asj.LinearSolution)
        assert bool(eq.converged) and bool(lin.converged)
        th = jnp.sin(X) ** 2 * jnp.cos(Y)
        assert asj.airy_stress(grid, th).shape == grid.shape + (2, 2)
    with pytest.raises(TypeError):  # an abstract solution class cannot be built
        asj.EquilibriumSolution()
