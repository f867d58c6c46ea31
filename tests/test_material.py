"""`asj.Material` at every front door (issue 42): statics, the linear theory, the dynamics'
model, the cells, the inference and the command line build one object, and the keyword form
is a shorthand for it."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import activesolid_jax as asj
from activesolid_jax import cells

GRID = asj.PeriodicGrid(8)


def _metric(grid, a=0.2):
    X, Y = grid.xi.real, grid.xi.imag
    g = jnp.zeros(grid.shape + (2, 2))
    return g.at[..., 0, 0].set(1 + a * jnp.sin(X)).at[..., 1, 1].set(1 + 0.5 * a * jnp.cos(Y))


def test_the_keyword_form_is_the_material_object_on_every_domain():
    g = _metric(GRID)
    dens = 1.0 + 0.05 * jnp.cos(GRID.xi.real)
    a = asj.equilibrium(GRID, g, density=dens, bulk_modulus=1.5, p0=2.0)
    b = asj.equilibrium(GRID, g, asj.Material(bulk_modulus=1.5, p0=2.0, density=dens))
    np.testing.assert_array_equal(a.w.values, b.w.values)
    eos = asj.Material(eos=lambda n: 1.0 + 1.5 * (n - 1.0))
    np.testing.assert_allclose(asj.equilibrium(GRID, g, eos).w.values,
                               asj.equilibrium(GRID, g, bulk_modulus=1.5).w.values, atol=1e-10)
    disk = asj.DiskGrid(6, 12)
    gd = jnp.broadcast_to(jnp.eye(2), disk.shape + (2, 2)) * (1 + 0.1 * disk.xi.real)[..., None, None]
    np.testing.assert_array_equal(asj.equilibrium(disk, gd, bulk_modulus=2.0).w.values,
                                  asj.equilibrium(disk, gd, asj.Material(bulk_modulus=2.0)).w.values)
    X = GRID.xi.real
    lin_b = asj.linear_equilibrium(GRID, 0.01 * jnp.sin(X), 0.0, 2.0, p0=1.5)
    lin_m = asj.linear_equilibrium(GRID, 0.01 * jnp.sin(X), 0.0, asj.Material(bulk_modulus=2.0, p0=1.5))
    np.testing.assert_array_equal(lin_b.displacement, lin_m.displacement)


@pytest.mark.filterwarnings("ignore::activesolid_jax.ResolutionWarning")  # an 8×8 grid, on purpose
def test_material_gradients_match_central_differences():
    """``jax.grad`` with respect to the Material itself (a pytree): B, p0 and a density field,
    through the implicit adjoint of the force balance."""
    g = _metric(GRID)
    wgt = jnp.cos(GRID.xi.real) * jnp.sin(GRID.xi.imag) + 0.3

    def loss(mat):
        sol = asj.equilibrium(GRID, g, mat)
        return jnp.sum(wgt * jnp.real(sol.w.periodic)) + jnp.mean(sol.pressure)

    mat = asj.Material(bulk_modulus=jnp.asarray(2.0), p0=jnp.asarray(1.2),
                       density=1.0 + 0.1 * jnp.sin(GRID.xi.imag))
    grad = eqx.filter_grad(loss)(mat)
    h = 1e-5
    for name in ("bulk_modulus", "p0"):
        def shifted(d, name=name):
            return eqx.tree_at(lambda m: getattr(m, name), mat, getattr(mat, name) + d)

        fd = (loss(shifted(h)) - loss(shifted(-h))) / (2 * h)
        np.testing.assert_allclose(getattr(grad, name), fd, rtol=1e-6)
    dd = jax.random.normal(jax.random.PRNGKey(3), GRID.shape)
    fd = (loss(eqx.tree_at(lambda m: m.density, mat, mat.density + h * dd))
          - loss(eqx.tree_at(lambda m: m.density, mat, mat.density - h * dd))) / (2 * h)
    np.testing.assert_allclose(jnp.sum(grad.density * dd), fd, rtol=1e-6)


@pytest.mark.parametrize("kwargs, match", [
    (dict(bulk_modulus=2.0, eos=lambda n: n), "either `eos` or `bulk_modulus`"),
    (dict(bulk_modulus=float("nan")), "`bulk_modulus` must be finite"),
    (dict(bulk_modulus=2.0, p0=0.0), "`p0` must be positive"),
    (dict(bulk_modulus=2.0, density=-1.0), "`density` must be positive"),
    (dict(bulk_modulus="stiff"), "`bulk_modulus` must be a number"),
    (dict(eos=3.0), "`eos` must be callable"),
])
def test_a_bad_material_is_refused_at_construction_naming_the_field(kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        asj.Material(**kwargs)


def test_front_doors_refuse_two_forms_a_foreign_object_and_a_missing_law():
    g = _metric(GRID)
    with pytest.raises(ValueError, match=r"equilibrium: give `material` or the keywords `p0`, not both"):
        asj.equilibrium(GRID, g, asj.Material(bulk_modulus=2.0), p0=1.0)
    with pytest.raises(TypeError, match=r"equilibrium: `material` must be an activesolid_jax.Material, got float"):
        asj.equilibrium(GRID, g, 2.0)
    with pytest.raises(ValueError, match=r"`bulk_modulus` \(or an `eos` callable\) is required"):
        asj.equilibrium(GRID, g, asj.Material())
    with pytest.raises(ValueError, match="linear_equilibrium: the linear theory needs `material.bulk_modulus`"):
        asj.linear_equilibrium(GRID, 0.0, 0.0, asj.Material(eos=lambda n: n))
    with pytest.raises(TypeError, match="unexpected keyword argument 'bulk'"):
        asj.equilibrium(GRID, g, bulk=2.0)


def test_the_dynamics_model_takes_the_material():
    m = asj.ActiveSolid(material=asj.Material(bulk_modulus=3.0, p0=2.0))
    assert (m.bulk_modulus, m.p0) == (3.0, 2.0)
    assert m.constitutive == asj.Material(bulk_modulus=3.0, p0=2.0)
    assert (asj.ActiveSolid().bulk_modulus, asj.ActiveSolid().p0) == (2.0, 1.0)  # the defaults
    assert asj.ActiveSolid(bulk_modulus=1.5).constitutive.bulk_modulus == 1.5
    with pytest.raises(ValueError, match="give `material` or the keywords `bulk_modulus`/`p0`, not both"):
        asj.ActiveSolid(material=asj.Material(bulk_modulus=3.0), bulk_modulus=2.0)
    with pytest.raises(ValueError, match="the dynamics use the linear equation of state"):
        asj.ActiveSolid(material=asj.Material(eos=lambda n: n))
    with pytest.raises(ValueError, match="`material.density` does not apply to the dynamics"):
        asj.ActiveSolid(material=asj.Material(bulk_modulus=2.0, density=2.0))
    with pytest.raises(TypeError, match="`material` must be an activesolid_jax.Material"):
        asj.ActiveSolid(material=2.0)
    # a model is a pytree: the material's B is one leaf, shared with the field
    leaves = jax.tree_util.tree_leaves(asj.ActiveSolid(material=asj.Material(bulk_modulus=jnp.asarray(3.0))))
    assert sum(1 for x in leaves if isinstance(x, jax.Array) and x.shape == () and float(x) == 3.0) == 1
    basis = asj.FourierRate(GRID, 1)
    inf = asj.FlowInference(GRID, basis, [0.0, 1.0], material=asj.Material(bulk_modulus=3.0))
    assert inf.model(basis.zeros()).bulk_modulus == 3.0


def test_the_cells_take_the_material_with_the_tissue_p0():
    grid = asj.PeriodicGrid(8)
    tissue = cells.Tissue.from_metric(grid, _metric(grid, 0.1), n_cells=16)
    a = cells.equilibrium(tissue, bulk_modulus=2.0, start="reference")
    b = cells.equilibrium(tissue, asj.Material(bulk_modulus=2.0), start="reference")
    np.testing.assert_array_equal(a.cells.vertices, b.cells.vertices)
    with pytest.raises(ValueError, match=r"cells.equilibrium: `material.p0` = 2 differs from the tissue's p0 = 1"):
        cells.equilibrium(tissue, asj.Material(bulk_modulus=2.0, p0=2.0))
    with pytest.raises(ValueError, match="cells.simulate: `material.density` does not apply to cells"):
        cells.simulate(tissue, lambda xi, t: _metric(grid, 0.1), [0.0, 1.0],
                       asj.Material(bulk_modulus=2.0, density=2.0))
    with pytest.raises(TypeError, match="unexpected keyword argument 'bulk'"):
        cells.periodic_equilibrium(tissue.tiling, tissue.tensions, n0=tissue.n0, bulk=2.0)


def test_the_command_line_builds_one_material_from_the_model_section():
    from activesolid_jax.cli._common import _make_model, _material
    from activesolid_jax._results.config import validate

    cfg = validate({"grid": {"kind": "torus", "n": 8}, "drive": {"kind": "uniform"},
                    "model": {"bulk_modulus": 3.0, "p0": 1.5}}, "run")
    assert _material(cfg) == asj.Material(bulk_modulus=3.0, p0=1.5)
    model = _make_model(cfg, asj.PeriodicGrid(8))
    assert (model.bulk_modulus, model.p0) == (3.0, 1.5)
