"""The domain interface: both grids behind the same abstractions (``activesolid_jax._core.domain``).

Architecture checks (no grid type tests outside the domain subpackages, no import cycles),
dispatch errors, and the shared behaviour parametrised over both domains, the way diffrax
parametrises over its solvers: options of the other domain, arrays for maps, I/O, gradients.
"""

import ast
import pathlib
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import activesolid_jax as asj
from activesolid_jax._core.domain import AbstractDomain, domain_of

PACKAGE = pathlib.Path(asj.__file__).parent
DOMAIN_PACKAGES = ("torus", "disk", "tube")
GRID_NAMES = {"PeriodicGrid", "DiskGrid", "TubeGrid", "PeriodicMap", "DiskMap", "TubeMap"}
GRIDS = {"torus": asj.PeriodicGrid(8), "disk": asj.DiskGrid(6, 12)}
ALL_GRIDS = {**GRIDS, "tube": asj.tube.TubeGrid(6, 12)}  # for the static checks of generic code


def _modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
        yield ".".join(parts), path


def _names(node):
    if isinstance(node, ast.Name):
        return {node.id}
    if isinstance(node, ast.Attribute):
        return {node.attr}
    if isinstance(node, ast.Tuple):
        return set().union(*(_names(e) for e in node.elts))
    if isinstance(node, ast.BinOp):  # X | Y
        return _names(node.left) | _names(node.right)
    return set()



def test_every_exception_and_warning_class_is_defined_in_the_errors_module():
    """All errors in one module (``activesolid_jax._errors``): no class deriving from an
    exception or a warning is defined anywhere else in the package (checked on the source, so a
    module that no test imports counts too)."""
    stray = []
    for name, path in _modules():
        if name == "activesolid_jax._errors":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ClassDef) and any(
                    b.endswith(("Error", "Exception", "Warning")) for base in node.bases for b in _names(base)):
                stray.append(f"{name}.{node.name}")
    assert not stray, f"define these in activesolid_jax._errors: {stray}"
    for cls in (asj.FitError, asj.CommandError, asj.DataError, asj.ConfigError, asj.ConvergenceError):
        assert cls.__module__ == "activesolid_jax._errors"

def test_no_grid_type_tests_outside_the_domain_packages():
    """No ``isinstance(…, DiskGrid|PeriodicGrid|…)``, ``_is_disk`` or ``getattr(grid, "n_r")``
    duck typing outside ``activesolid_jax.torus`` and ``activesolid_jax.disk``."""
    offenders = []
    for name, path in _modules():
        if any(name.startswith(f"activesolid_jax.{d}") for d in DOMAIN_PACKAGES):
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.Call):
                continue
            fn = _names(node.func)
            if fn & {"isinstance", "issubclass"} and len(node.args) == 2 and _names(node.args[1]) & GRID_NAMES:
                offenders.append(f"{name}:{node.lineno} isinstance")
            if fn & {"getattr", "hasattr"} and len(node.args) >= 2 and isinstance(node.args[1], ast.Constant) \
                    and node.args[1].value in ("n_r", "n_theta", "length", "periods"):
                offenders.append(f"{name}:{node.lineno} {node.args[1].value!r} duck typing")
            if fn & {"_is_disk", "_is_torus"}:
                offenders.append(f"{name}:{node.lineno} {fn}")
    assert not offenders, offenders


FRONT_DOOR_NAMES = {"equilibrium", "linear_equilibrium", "isothermal_coordinates", "beltrami_flow", "ActiveSolid"}


def test_generic_code_names_no_domain():
    """Outside the domain packages: no ``has_boundary``, no comparison with a domain's name
    (``kind == "disk"``), and no front door called with a keyword of one domain's options (they
    travel in the options object). Domain facts are asked of the grid (``n_rims``,
    ``contains``, ``mesh_lines``) or of the registered domain."""
    assert not any(hasattr(g, "has_boundary") for g in ALL_GRIDS.values())  # removed in 0.3.0: ask `n_rims`
    names = {d.name for d in (domain_of(g) for g in ALL_GRIDS.values())}
    option_names = set()
    for g in ALL_GRIDS.values():
        option_names |= set(domain_of(g).options_type.__dataclass_fields__)
    offenders = []
    for name, path in _modules():
        if any(name.startswith(f"activesolid_jax.{d}") for d in DOMAIN_PACKAGES):
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Attribute) and node.attr == "has_boundary":
                offenders.append(f"{name}:{node.lineno} has_boundary")
            if isinstance(node, ast.Compare) and any(isinstance(c, ast.Constant) and c.value in names
                                                     for c in [node.left, *node.comparators]):
                offenders.append(f"{name}:{node.lineno} compares with a domain's name")
            if isinstance(node, ast.Call) and _names(node.func) & FRONT_DOOR_NAMES:
                bad = [k.arg for k in node.keywords if k.arg in option_names and k.arg != "solver"]
                if bad:
                    offenders.append(f"{name}:{node.lineno} {bad}")
    assert not offenders, offenders


def test_the_cell_models_front_doors_name_no_domain():
    """The generic cell code (``cells/`` but its per-domain models ``_periodic_model``,
    ``_disk_model`` and the disk tiling ``_disk``) is written against ``AbstractCellModel``:
    it imports no domain package and names no domain's tiling, grid or rim class."""
    domain_names = {"DiskTiling", "DiskGrid", "PeriodicGrid", "TubeGrid", "DiskOptions", "Clamped", "Free",
                    "disk_cell_equilibrium", "periodic_equilibrium", "disk_tiling", "periodic_tiling"}
    per_domain = {"_periodic_model", "_disk_model", "_disk"}
    offenders = []
    for path in sorted((PACKAGE / "cells").glob("*.py")):
        if path.stem in per_domain or path.stem in ("__init__", "_mechanics", "_tiling"):
            continue  # the models, the exports, and the periodic tiling's own mechanics
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and (
                    node.module.split(".")[-1] in ("disk", "torus", "tube") or node.module.lstrip(".") in per_domain):
                offenders.append(f"{path.stem}:{node.lineno} imports {node.module}")
            if isinstance(node, ast.Name) and node.id in domain_names:
                offenders.append(f"{path.stem}:{node.lineno} {node.id}")
            if isinstance(node, ast.alias) and node.name in domain_names:
                offenders.append(f"{path.stem}:{node.lineno} {node.name}")
    assert not offenders, offenders


def test_no_import_cycles():
    """The module graph, function-level imports included, has no cycle."""
    mods = dict(_modules())
    graph = {m: set() for m in mods}
    for m, path in mods.items():
        pkg = m if path.name == "__init__.py" else m.rsplit(".", 1)[0]
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                cands = [target] + [f"{target}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                cands = [a.name for a in node.names]
            else:
                continue
            # the package root only re-exports; importing it from a submodule would be a cycle
            graph[m] |= {c for c in cands if c in mods and c != m}
    state, cycle = {}, []

    def visit(v, stack):
        state[v] = 1
        for w in graph[v]:
            if state.get(w) == 1:
                cycle.append(stack[stack.index(w):] + [w])
            elif w not in state:
                visit(w, stack + [w])
        state[v] = 2

    for v in graph:
        if v not in state:
            visit(v, [v])
    assert not cycle, cycle[:3]


def test_dispatch_is_by_registered_domain():
    assert domain_of(GRIDS["torus"]).name == "torus" and domain_of(GRIDS["disk"]).name == "disk"
    assert all(isinstance(domain_of(g), AbstractDomain) for g in GRIDS.values())
    assert isinstance(GRIDS["torus"], asj.AbstractGrid) and isinstance(GRIDS["disk"], asj.AbstractGrid)
    with pytest.raises(TypeError, match="`grid` must be a grid"):
        asj.isothermal_coordinates("not a grid", jnp.eye(2))
    with pytest.raises(TypeError, match="`grid` must be a grid"):
        asj.equilibrium(object(), jnp.eye(2), bulk_modulus=2.0)
    with pytest.raises(ValueError, match="unknown `grid_kind`"):
        asj.grid_from_metadata({"grid_kind": "annulus"})
    for grid in GRIDS.values():
        assert asj.grid_from_metadata(grid.metadata()) == grid


def test_removed_names_are_gone():
    """0.2.0 removed the disk-only aliases deprecated in 0.1 (CHANGELOG.md)."""
    for name in ("linear_disk_equilibrium", "airy_stress_disk", "not_a_name"):
        with pytest.raises(AttributeError, match=f"no attribute '{name}'"):
            getattr(asj, name)


# ---- shared behaviour, parametrised over both domains ----
def _eye(grid):
    return jnp.broadcast_to(jnp.eye(2), grid.shape + (2, 2))


def _smooth_metric(grid, eps):
    X, Y = grid.xi.real, grid.xi.imag
    if grid.n_rims > 0:
        s = eps * (1 - X**2 - Y**2) * X
    else:
        s = eps * jnp.sin(2 * jnp.pi * X / grid.length) * jnp.cos(2 * jnp.pi * Y / grid.length)
    e = jnp.exp(s)
    return jnp.stack([jnp.stack([e, 0.3 * s], -1), jnp.stack([0.3 * s, 1 / e + 0.09 * s**2 * e], -1)], -2)


OTHER = {"torus": "disk", "disk": "torus"}
OPTIONS = {"torus": asj.TorusOptions, "disk": asj.DiskOptions}
FRONT_DOORS = ("isothermal_coordinates", "beltrami_flow", "equilibrium", "linear_equilibrium", "simulate")


def _call(name, grid, **kw):
    g = _eye(grid)
    if name == "isothermal_coordinates":
        return asj.isothermal_coordinates(grid, g, **kw)
    if name == "equilibrium":
        return asj.equilibrium(grid, g, bulk_modulus=2.0, **kw)
    if name == "linear_equilibrium":
        return asj.linear_equilibrium(grid, jnp.zeros(grid.shape), jnp.zeros(grid.shape), 2.0, **kw)
    if name == "beltrami_flow":
        return asj.beltrami_flow(grid, grid.xi + 0j, jnp.zeros(grid.shape, complex), **kw)
    if name == "simulate":
        return asj.simulate(grid, g, model=asj.ActiveSolid(**kw), ts=[0.0, 0.1])
    raise AssertionError(name)


@pytest.mark.parametrize("domain", list(GRIDS))
def test_options_of_the_other_domain_are_type_errors(domain):
    """Every front door takes one `options` object; the other domain's is refused naming both
    classes, and an old per-domain keyword is pointed to the options class that has it."""
    grid = GRIDS[domain]
    other = OPTIONS[OTHER[domain]]()
    for name in FRONT_DOORS:
        who = "model.options" if name == "simulate" else "options"
        with pytest.raises(TypeError, match=f"`{who}`: a {type(other).__name__} does not apply to a "
                                            f"{type(grid).__name__}; pass {OPTIONS[domain].__name__}"):
            _call(name, grid, options=other)
    old = {"boundary": "DiskOptions", "normalization": "DiskOptions", "refine": "DiskOptions",
           "macro_deformation": "TorusOptions", "gmres_restart": "TorusOptions",
           "solver": "DiskOptions and TorusOptions"}
    for key, owner in old.items():
        for name in ("isothermal_coordinates", "equilibrium", "beltrami_flow", "linear_equilibrium"):
            with pytest.raises(TypeError, match=f"`{key}` is an option of {owner}"):
                _call(name, grid, **{key: None})
    # a keyword no domain has is refused by name, too
    for name in ("isothermal_coordinates", "equilibrium", "beltrami_flow"):
        with pytest.raises(TypeError, match="not_an_option"):
            _call(name, grid, not_an_option=1)


@pytest.mark.parametrize("domain", list(GRIDS))
def test_map_interface_and_arrays_for_maps(domain):
    """Every map has the same interface; node arrays (e.g. ``traj.w[k]``) work where maps do."""
    grid = GRIDS[domain]
    g = _smooth_metric(grid, 0.2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", asj.ResolutionWarning)
        sol = asj.isothermal_coordinates(grid, g)
    z = sol.map
    assert isinstance(z, asj.AbstractMap) and z.values.shape == grid.shape
    assert z.jacobian().shape == grid.shape + (2, 2)
    assert hasattr(z, "affine") == (domain == "torus")  # a disk map has no affine part
    outline = z.outline()
    assert outline.shape == ((grid.n_theta,) if grid.n_rims > 0 else (2,))
    assert float(grid.aspect_ratio(outline)) > 0
    rebuilt = grid.map(z.values)
    np.testing.assert_allclose(np.asarray(rebuilt.jacobian()), np.asarray(z.jacobian()), atol=1e-9)
    lam_map = asj.conformal_factor(grid, g, z)
    lam_arr = asj.conformal_factor(grid, g, z.values)
    np.testing.assert_allclose(np.asarray(lam_arr), np.asarray(lam_map), atol=1e-9)
    p = asj.pressure(grid, z.values, asj.LinearEOS(2.0))
    assert p.shape == grid.shape and bool(jnp.all(jnp.isfinite(p)))


@pytest.mark.parametrize("domain", list(GRIDS))
def test_trajectory_io_round_trip(domain, tmp_path):
    """npz and netCDF round trips keep the grid and every field, on both domains."""
    grid = GRIDS[domain]
    g0 = _eye(grid)
    m = asj.rate_from_complex(0.2 + 0j * grid.xi.real, 0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", asj.ResolutionWarning)
        traj = asj.simulate(grid, g0, model=asj.ActiveSolid(m=m), ts=jnp.linspace(0.0, 0.2, 3))
    asj.save_trajectory(tmp_path / "t.npz", traj)
    back = asj.load_trajectory(tmp_path / "t.npz")
    assert back.grid == grid
    np.testing.assert_array_equal(np.asarray(back.w), np.asarray(traj.w))
    np.testing.assert_array_equal(np.asarray(back.boundary), np.asarray(traj.boundary))
    pytest.importorskip("xarray")
    asj.save_trajectory_netcdf(tmp_path / "t.nc", traj)
    nc = asj.load_trajectory_netcdf(tmp_path / "t.nc")
    assert nc.grid == grid
    np.testing.assert_allclose(np.asarray(nc.w), np.asarray(traj.w), rtol=0, atol=1e-14)
    # the arrays of a loaded trajectory plug into the statics
    tot = asj.total_stress(grid, traj.g[-1], nc.w[-1], bulk_modulus=2.0)
    assert tot.shape == grid.shape + (2, 2)


@pytest.mark.parametrize("domain", ["torus", pytest.param("disk", marks=pytest.mark.slow)])
def test_isothermal_gradient_matches_central_differences(domain):
    """The implicit gradient of the isothermal map matches central differences (float64)."""
    grid = GRIDS[domain]

    def loss(eps):
        z = asj.isothermal_coordinates(grid, _smooth_metric(grid, eps), throw=False)
        return jnp.sum(jnp.abs(z.values - jnp.mean(z.values)) ** 2)

    eps, h = 0.2, 1e-5
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", asj.ResolutionWarning)
        grad = float(jax.grad(loss)(eps))
        fd = (float(loss(eps + h)) - float(loss(eps - h))) / (2 * h)
    assert abs(grad - fd) <= 1e-6 * max(1.0, abs(fd)), (grad, fd)


@pytest.mark.parametrize("domain", ["torus", pytest.param("disk", marks=pytest.mark.slow)])
def test_metric_checked_once_per_ode_evaluation(domain, monkeypatch):
    """The right-hand side sanitises ``(g, a)`` once on entry; the solves inside it do not
    repeat the value checks (they ran 3–9 times per evaluation before)."""
    import activesolid_jax._dynamics.dynamics as _dynamics
    import activesolid_jax._core.validate as _validate

    grid = GRIDS[domain]
    count = {"n": 0}
    orig = _validate.check_finite

    def counting(x, name):
        count["n"] += 1
        return orig(x, name)

    monkeypatch.setattr(_validate, "check_finite", counting)
    g0 = _eye(grid)
    model = asj.ActiveSolid(m=asj.rate_from_complex(0.2 + 0j * grid.xi.real, 0.0), gamma_t1=1.0, mechanics=True,
                            bulk_modulus=2.0, beta=0.1)
    y0 = _dynamics._initial_state(grid, model, g0, g0)
    rhs = _dynamics._vector_field(grid, model)
    args = _dynamics._ode_args(grid, model, y0)
    count["n"] = 0
    jax.make_jaxpr(lambda y: rhs(0.0, y, args))(y0)
    assert count["n"] == 0
    # outside the right-hand side the public functions still check their inputs
    with pytest.raises(ValueError, match="NaN"):
        asj.isothermal_coordinates(grid, g0.at[0, 0, 0, 0].set(jnp.nan))
