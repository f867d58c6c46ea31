"""Every bad-input kind on both grids, eagerly and under ``jit``: a clear error that names the
argument and what is wrong, never a silent NaN."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import activesolid_jax as asj

GRIDS = {"torus": asj.PeriodicGrid(8), "disk": asj.DiskGrid(6, 12)}


def _eye(grid):
    return jnp.broadcast_to(jnp.eye(2), grid.shape + (2, 2))


def _bad_metric(grid, kind):
    g = _eye(grid)
    i, j = 2, 3
    if kind == "nan":
        return g.at[i, j, 0, 0].set(jnp.nan), "NaN"
    if kind == "inf":
        return g.at[i, j, 1, 1].set(jnp.inf), "(NaN|Inf|finite)"
    if kind == "not_spd":
        return g.at[i, j].set(jnp.array([[1.0, 2.0], [2.0, 1.0]])), "positive definite"
    if kind == "asymmetric":
        return g.at[i, j, 0, 1].set(0.3), "symmetric"
    if kind == "mu_one":  # degenerate: rank one, |μ_g| = 1
        return g.at[i, j].set(jnp.array([[1.0, 1.0], [1.0, 1.0]])), "positive definite"
    raise AssertionError(kind)


KINDS = ["nan", "inf", "not_spd", "asymmetric", "mu_one"]

# one compiled function per grid, shared by the bad-input kinds (compile once per shape)
JIT_MAP = {k: jax.jit(lambda g_, grid=grid: asj.isothermal_coordinates(grid, g_).values) for k, grid in GRIDS.items()}
JIT_EQ = {k: jax.jit(lambda g_, B, d, grid=grid: asj.equilibrium(grid, g_, bulk_modulus=B, density=d).w.values)
          for k, grid in GRIDS.items()}
RUNTIME = (ValueError, asj.ConvergenceError, Exception)  # jit: XLA/Equinox runtime errors carry the message


@pytest.mark.parametrize("grid_name", list(GRIDS))
@pytest.mark.parametrize("kind", KINDS)
def test_bad_metric_eager(grid_name, kind):
    grid = GRIDS[grid_name]
    g, match = _bad_metric(grid, kind)
    with pytest.raises(ValueError, match=match):
        asj.isothermal_coordinates(grid, g)
    with pytest.raises(ValueError, match=match):
        asj.equilibrium(grid, g, bulk_modulus=2.0)


@pytest.mark.parametrize("grid_name", list(GRIDS))
@pytest.mark.parametrize("kind", ["nan", "inf", "not_spd"])
def test_bad_metric_under_jit(grid_name, kind):
    grid = GRIDS[grid_name]
    g, match = _bad_metric(grid, kind)
    f, h = JIT_MAP[grid_name], JIT_EQ[grid_name]
    ones = jnp.ones(grid.shape)
    with pytest.raises(RUNTIME, match=match):
        jax.block_until_ready(f(g))
    with pytest.raises(RUNTIME, match=match):
        jax.block_until_ready(h(g, 2.0, ones))
    assert bool(jnp.all(jnp.isfinite(f(_eye(grid)))))  # the same jitted function on good input


@pytest.mark.parametrize("grid_name", list(GRIDS))
@pytest.mark.parametrize("scale", [1e12, 1e-12])
def test_extreme_metric_scale_is_solved_or_refused_clearly(grid_name, scale):
    """A flat metric scaled by 1e±12 is valid input (tension 1e±6 p0): the map is the flat one
    and the equilibrium either converges to a finite, force-balanced state or raises a
    ConvergenceError; never a NaN."""
    grid = GRIDS[grid_name]
    g = scale * _eye(grid)
    z = asj.isothermal_coordinates(grid, g)
    assert bool(z.converged) and bool(jnp.all(jnp.isfinite(z.values)))
    mu = z.map.beltrami_coefficient()
    assert float(jnp.max(jnp.abs(mu))) < 1e-10
    try:
        e = asj.equilibrium(grid, g, bulk_modulus=2.0)
    except asj.ConvergenceError as err:
        assert "did not converge" in str(err)
    else:
        assert bool(e.converged) and bool(jnp.all(jnp.isfinite(e.w.values)))
        assert float(e.residual) < 1e-6


@pytest.mark.parametrize("grid_name", list(GRIDS))
def test_unstable_bulk_modulus_eager_and_jit(grid_name):
    grid = GRIDS[grid_name]
    g = _eye(grid)
    with pytest.raises(ValueError, match="B must be > 1/2"):
        asj.equilibrium(grid, g, bulk_modulus=0.3)
    with pytest.raises(ValueError, match="B"):
        asj.equilibrium(grid, g, bulk_modulus=-1.0)
    with pytest.raises(Exception, match="B must be > 1/2"):
        jax.block_until_ready(JIT_EQ[grid_name](g, 0.3, jnp.ones(grid.shape)))


@pytest.mark.parametrize("grid_name", list(GRIDS))
def test_bad_density_eager(grid_name):
    grid = GRIDS[grid_name]
    g = _eye(grid)
    bad = jnp.ones(grid.shape).at[1, 1].set(jnp.nan)
    with pytest.raises(ValueError, match="`density`"):
        asj.equilibrium(grid, g, bulk_modulus=2.0, density=bad)
    with pytest.raises(ValueError, match="`density` must be positive"):
        asj.equilibrium(grid, g, bulk_modulus=2.0, density=-1.0)


# the jitted disk force balance is a long compile: its check runs in the slow phase
@pytest.mark.parametrize("grid_name", [pytest.param(n, marks=pytest.mark.slow) if n == "disk" else n for n in GRIDS])
def test_bad_density_under_jit(grid_name):
    grid = GRIDS[grid_name]
    bad = jnp.ones(grid.shape).at[1, 1].set(jnp.nan)
    with pytest.raises(Exception, match="density"):
        jax.block_until_ready(JIT_EQ[grid_name](_eye(grid), 2.0, bad))


@pytest.mark.slow
def test_degenerate_disk_boundary_data():
    grid = GRIDS["disk"]
    g = _eye(grid)
    wb = np.exp(1j * np.asarray(grid.theta))
    wb[3] = np.nan
    with pytest.raises(ValueError, match="Clamped|position|NaN|finite"):
        asj.equilibrium(grid, g, bulk_modulus=2.0, options=asj.DiskOptions(boundary=asj.Clamped(jnp.asarray(wb))))
    collapsed = jnp.zeros(grid.n_theta, complex)  # every rim node at one point
    with pytest.raises((ValueError, asj.ConvergenceError)):
        asj.equilibrium(grid, g, bulk_modulus=2.0, options=asj.DiskOptions(boundary=asj.Clamped(collapsed)))


@pytest.mark.parametrize("grid_name", list(GRIDS))
def test_bad_metric_under_vmap_and_in_simulate(grid_name):
    """Every bad-metric kind: under ``vmap`` (one bad member of a batch) the runtime error
    names it; ``simulate`` names `g0` / `a0`; asymmetric and rank-one metrics under ``jit``."""
    grid = GRIDS[grid_name]
    batched = jax.vmap(lambda g_: asj.isothermal_coordinates(grid, g_).values)
    for kind in KINDS:
        g, match = _bad_metric(grid, kind)
        with pytest.raises(RUNTIME, match=match):
            jax.block_until_ready(batched(jnp.stack([_eye(grid), g])))
        with pytest.raises(ValueError, match="`g0`.*" + match if kind != "inf" else "`g0`"):
            asj.simulate(grid, g, model=asj.ActiveSolid(), ts=[0.0, 0.1], progress=False)
        with pytest.raises(ValueError, match="`a0`"):
            asj.simulate(grid, _eye(grid), g, model=asj.ActiveSolid(), ts=[0.0, 0.1], progress=False)
        if kind in ("asymmetric", "mu_one"):
            with pytest.raises(RUNTIME, match=match):
                jax.block_until_ready(JIT_MAP[grid_name](g))


@pytest.mark.parametrize("grid_name", list(GRIDS))
def test_bad_model_parameters_in_simulate(grid_name):
    grid = GRIDS[grid_name]
    g = _eye(grid)
    cases = [
        (dict(m=jnp.array([[jnp.nan, 0.0], [0.0, 0.0]])), "`model.m` contains NaN"),
        (dict(m=jnp.ones((3, 3))), "`model.m` must have shape"),
        (dict(m=jnp.array([[0.1, 0.2], [0.0, -0.1]])), "`model.m` must be symmetric"),
        (dict(gamma_t1=jnp.nan), "`model.gamma_t1`"),
        (dict(gamma_t1=-1.0), "`model.gamma_t1`"),
        (dict(beta=jnp.inf), "`model.beta`"),
        (dict(t1_yield=1.5, gamma_t1=1.0), "`model.t1_yield`"),
        (dict(p0=0.0), "`model.p0`"),
        (dict(bulk_modulus=0.2, mechanics=True), "`model.bulk_modulus` = 0.2 is unstable"),
    ]
    for kw, match in cases:
        with pytest.raises(ValueError, match=match):
            asj.simulate(grid, g, model=asj.ActiveSolid(**kw), ts=[0.0, 0.1], progress=False)


def test_options_objects_refuse_bad_fields_by_name():
    """Each domain's options object checks its own fields when it is built."""
    with pytest.raises(TypeError, match="`boundary`"):
        asj.DiskOptions(boundary="glued")
    with pytest.raises(TypeError, match="`solver`.*torus Beltrami"):
        asj.DiskOptions(solver=asj.Neumann())
    with pytest.raises(ValueError, match="`normalization`"):
        asj.DiskOptions(normalization="unit")
    with pytest.raises(ValueError, match="`residual_tol`"):
        asj.DiskOptions(residual_tol=-1.0)
    with pytest.raises(ValueError, match="`max_grid`"):
        asj.DiskOptions(max_grid=(64,))
    with pytest.raises(TypeError, match="`refine`"):
        asj.DiskOptions(refine="yes")
    with pytest.raises(TypeError, match="`solver`.*Neumann, GMRES"):
        asj.TorusOptions(solver=asj.KrylovCollocation())
    with pytest.raises(ValueError, match="`gmres_restart`"):
        asj.TorusOptions(gmres_restart=0)
    torus = GRIDS["torus"]
    with pytest.raises(TypeError, match="linear theory on the torus has free periods"):
        asj.linear_equilibrium(torus, 0.0 * torus.xi.real, 0.0 * torus.xi.real, 2.0,
                               options=asj.TorusOptions(macro_deformation=jnp.eye(2)))
    disk = GRIDS["disk"]
    with pytest.raises(TypeError, match="only the dynamics"):
        asj.equilibrium(disk, _eye(disk), bulk_modulus=2.0, options=asj.DiskOptions(boundary=lambda t: asj.Free()))




def test_a_bad_metric_names_the_function_it_was_given_to():
    """Each front door names itself in an argument's error, eagerly and under ``jit``
    ("equilibrium: `g` is not positive definite ..."), and the inner solvers it calls do not
    take the name over."""
    grid = asj.PeriodicGrid(8)
    g = jnp.broadcast_to(jnp.eye(2), grid.shape + (2, 2)).at[0, 0, 0, 0].set(-1.0)
    model = asj.ActiveSolid(m=0.1 * jnp.eye(2), mechanics=False)
    for name, call in (("equilibrium", lambda: asj.equilibrium(grid, g, bulk_modulus=2.0)),
                       ("isothermal_coordinates", lambda: asj.isothermal_coordinates(grid, g)),
                       ("gaussian_curvature", lambda: asj.gaussian_curvature(grid, g)),
                       ("simulate", lambda: asj.simulate(grid, g, model=model, ts=[0.0, 1.0], progress=False))):
        with pytest.raises(ValueError, match=rf"^{name}: `g0?` is not positive definite"):
            call()
    with pytest.raises(ValueError, match=r"^gaussian_curvature: `g` must have shape \(8, 8, 2, 2\)"):
        asj.gaussian_curvature(grid, g[:4])
    with pytest.raises(RUNTIME, match=r"isothermal_coordinates: `g` is not positive definite"):
        jax.block_until_ready(jax.jit(lambda g_: asj.isothermal_coordinates(grid, g_).values)(g))
