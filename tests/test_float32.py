"""float32 runs in a subprocess: the rest of the suite enables x64 globally."""

import os
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent(
    """
    import sys
    import jax.numpy as jnp
    sys.path.insert(0, {tests!r})
    import activesolid_jax as asj
    from helpers import manufactured_metric, map_with_max_mu
    grid = asj.PeriodicGrid(32)
    zt = map_with_max_mu(grid, 0.6)
    g, _ = manufactured_metric(grid, zt)
    assert g.dtype == jnp.float32, g.dtype
    sol = asj.isothermal_coordinates(grid, g)
    assert sol.values.dtype == jnp.complex64, sol.values.dtype
    err = float(jnp.max(jnp.abs(sol.values - zt.values)))
    print("ERR", err, int(sol.num_steps), bool(sol.converged))
    """
)


def test_beltrami_float32_accuracy():
    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    tests = os.path.dirname(__file__)
    out = subprocess.run([sys.executable, "-c", SCRIPT.format(tests=tests)], capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    tag, err, steps, converged = out.stdout.split()[-4:]
    assert tag == "ERR" and converged == "True"
    assert float(err) < 2e-5  # float32 round-off level for O(1) positions


DOMAIN_SCRIPT = textwrap.dedent(
    """
    import sys, warnings
    import jax.numpy as jnp
    import numpy as np
    import activesolid_jax as asj
    warnings.simplefilter("ignore", asj.ResolutionWarning)
    grid = asj.PeriodicGrid(16) if {domain!r} == "torus" else asj.DiskGrid(8, 16)
    X, Y = grid.xi.real, grid.xi.imag
    s = 0.2 * ((1 - X**2 - Y**2) * X if grid.n_rims > 0 else jnp.sin(X) * jnp.cos(Y))
    e = jnp.exp(s)
    g = jnp.stack([jnp.stack([e, 0.3 * s], -1), jnp.stack([0.3 * s, 1 / e + 0.09 * s**2 * e], -1)], -2)
    assert g.dtype == jnp.float32, g.dtype
    z = asj.isothermal_coordinates(grid, g)
    eq = asj.equilibrium(grid, g, bulk_modulus=2.0)
    assert z.values.dtype == jnp.complex64 and eq.w.values.dtype == jnp.complex64
    np.savez({out!r}, z=np.asarray(z.values), w=np.asarray(eq.w.values), ok=bool(z.converged) and bool(eq.converged))
    """
)


@pytest.mark.parametrize("domain", ["torus", pytest.param("disk", marks=pytest.mark.slow)])
def test_statics_float32_on_both_domains(domain, tmp_path):
    """float32 isothermal map and force balance on both domains converge and agree with the
    float64 solution to float32 accuracy."""
    import warnings

    import jax.numpy as jnp
    import numpy as np

    import activesolid_jax as asj

    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    out = tmp_path / "f32.npz"
    res = subprocess.run([sys.executable, "-c", DOMAIN_SCRIPT.format(domain=domain, out=str(out))],
                         capture_output=True, text=True, env=env)
    assert res.returncode == 0, res.stderr[-2000:]
    f32 = np.load(out)
    assert bool(f32["ok"])
    grid = asj.PeriodicGrid(16) if domain == "torus" else asj.DiskGrid(8, 16)
    X, Y = grid.xi.real, grid.xi.imag
    s = 0.2 * ((1 - X**2 - Y**2) * X if grid.n_rims > 0 else jnp.sin(X) * jnp.cos(Y))
    e = jnp.exp(s)
    g = jnp.stack([jnp.stack([e, 0.3 * s], -1), jnp.stack([0.3 * s, 1 / e + 0.09 * s**2 * e], -1)], -2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", asj.ResolutionWarning)
        z64 = np.asarray(asj.isothermal_coordinates(grid, g).values)
        w64 = np.asarray(asj.equilibrium(grid, g, bulk_modulus=2.0).w.values)
    assert np.max(np.abs(f32["z"] - z64)) < 1e-4 * np.max(np.abs(z64))
    assert np.max(np.abs(f32["w"] - w64)) < 1e-3 * np.max(np.abs(w64))


TOUR_SCRIPT = textwrap.dedent(
    """
    import sys, warnings
    import jax.numpy as jnp
    import numpy as np
    sys.path.insert(0, {tests!r})
    import activesolid_jax as asj
    from helpers import manufactured_metric, map_with_max_mu
    warnings.simplefilter("ignore", asj.ResolutionWarning)
    grid = asj.PeriodicGrid(64)
    g, _ = manufactured_metric(grid, map_with_max_mu(grid, 0.4), lam_amp=0.15)
    assert g.dtype == jnp.float32, g.dtype
    eq = asj.equilibrium(grid, g, asj.Material(bulk_modulus=2.0))
    np.savez({out!r}, w=np.asarray(eq.w.values), p=np.asarray(eq.pressure), res=float(eq.residual),
             tol=float(eq.residual_tol))
    """
)


@pytest.mark.slow  # ~30 s: a float32 and a float64 64² torus force balance
def test_the_64_torus_force_balance_converges_in_float32_at_its_roundoff_floor(tmp_path):
    """The curved metric of the benchmarks (max|μ| 0.4) on 64²: float32 stalled at a relative
    force residual of 1.6e-4 above the fixed 1e-4 (issue 43); the acceptance is now the larger
    of that and the spectral residual's roundoff floor ``10 eps (n/2)²``. The map agrees with
    float64 to float32 accuracy."""
    import jax.numpy as jnp
    import numpy as np

    import activesolid_jax as asj
    from activesolid_jax.torus._equilibrium import force_tolerance
    from helpers import manufactured_metric, map_with_max_mu

    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    out = tmp_path / "f32.npz"
    res = subprocess.run([sys.executable, "-c", TOUR_SCRIPT.format(tests=os.path.dirname(__file__), out=str(out))],
                         capture_output=True, text=True, env=env)
    assert res.returncode == 0, res.stderr[-2000:]  # no ConvergenceError
    f32 = np.load(out)
    grid = asj.PeriodicGrid(64)
    assert float(f32["tol"]) == force_tolerance(grid, jnp.float32) == pytest.approx(10 * 2.0**-23 * 32**2)
    assert float(f32["res"]) <= float(f32["tol"])
    g, _ = manufactured_metric(grid, map_with_max_mu(grid, 0.4), lam_amp=0.15)
    eq = asj.equilibrium(grid, g, asj.Material(bulk_modulus=2.0))
    w64 = np.asarray(eq.w.values)
    assert np.max(np.abs(f32["w"] - w64)) < 1e-4 * np.max(np.abs(w64))
    assert np.max(np.abs(f32["p"] - np.asarray(eq.pressure))) < 1e-4 * np.max(np.abs(np.asarray(eq.pressure)))


def _run_float32(script, tmp_path, **fmt):
    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    out = tmp_path / "f32.npz"
    res = subprocess.run([sys.executable, "-c", script.format(out=str(out), **fmt)], capture_output=True, text=True,
                         env=env)
    assert res.returncode == 0, res.stderr[-2000:]
    import numpy as np

    return np.load(out)


FLOW_SCRIPT = textwrap.dedent(
    """
    import jax.numpy as jnp
    import numpy as np
    import activesolid_jax as asj
    disk = asj.DiskGrid(16, 32)
    xi = disk.xi
    zeta = jnp.stack([xi.real, xi.imag], -1)
    gd = jnp.eye(2) + zeta[..., :, None] * zeta[..., None, :] / (2.25 - abs(xi)[..., None, None] ** 2)
    assert gd.dtype == jnp.float32, gd.dtype
    zd = asj.isothermal_coordinates(disk, gd)
    flow = asj.beltrami_flow(disk, zd.map, 0.1 + 0j * xi)
    np.savez({out!r}, zdot=np.asarray(flow.map.values), res=float(flow.residual))
    """
)


def test_the_disk_beltrami_flow_runs_in_float32(tmp_path):
    """The README tour's quasiconformal flow on the 16×32 disk in float32: its tangent GMRES
    solve stalls at a relative residual of 6e-4 (2e-2 on 32×64), above the fixed 1e-4 it had
    to reach, and the run raised (issue 43). The accepted floor is now ``0.25 eps n_r⁴``
    (``collocation_floor``), and the flow agrees with float64 to float32 accuracy."""
    import jax.numpy as jnp
    import numpy as np

    import activesolid_jax as asj
    from activesolid_jax._core.tolerances import collocation_floor

    assert collocation_floor("disk_integrate_accept", jnp.float32, 16) == pytest.approx(0.25 * 2.0**-23 * 16**4)
    assert collocation_floor("disk_integrate_accept", jnp.float64, 32) == 1e-9  # float64 as before on the test grids
    f32 = _run_float32(FLOW_SCRIPT, tmp_path)
    disk = asj.DiskGrid(16, 32)
    xi = disk.xi
    zeta = jnp.stack([xi.real, xi.imag], -1)
    gd = jnp.eye(2) + zeta[..., :, None] * zeta[..., None, :] / (2.25 - abs(xi)[..., None, None] ** 2)
    zdot = np.asarray(asj.beltrami_flow(disk, asj.isothermal_coordinates(disk, gd).map, 0.1 + 0j * xi).map.values)
    assert np.max(np.abs(f32["zdot"] - zdot)) < 1e-4 * np.max(np.abs(zdot))  # measured 6e-5
    assert float(f32["res"]) < 1e-3


CELLS_SCRIPT = textwrap.dedent(
    """
    import jax.numpy as jnp
    import numpy as np
    import activesolid_jax as asj
    from activesolid_jax import cells
    from activesolid_jax.cells._mechanics import default_force_tol
    grid = asj.PeriodicGrid(32, length=2 * jnp.pi)
    gfun = lambda xi: asj.metric_from_beltrami(0.3 * jnp.exp(1j * jnp.sin(xi.real)),
                                               jnp.exp(0.1 * jnp.cos(xi.real) * jnp.sin(xi.imag)))
    tissue = cells.Tissue.from_metric(grid, gfun, n_cells=400)
    assert tissue.tensions.dtype == jnp.float32
    sol = cells.equilibrium(tissue, bulk_modulus=2.0)  # raises if not converged
    np.savez({out!r}, c=np.asarray(sol.centroids), force=float(sol.cells.force),
             tol=default_force_tol(tissue.n_cells, jnp.float32), n=tissue.n_cells)
    """
)


@pytest.mark.slow  # ~40 s: a 400-cell torus equilibrium in float32 and in float64
def test_the_cells_equilibrium_converges_in_float32(tmp_path):
    """The README tour's 400 cells in float32: the equilibrium stalled at a force of 1.2e-4 of
    the mean tension against the fixed 1e-9 (issue 43). The minimiser's tolerances are now
    multiples of eps in float32, and the default acceptance is ``100 eps √C``; the centroids
    agree with float64 to float32 accuracy."""
    import jax.numpy as jnp
    import numpy as np

    import activesolid_jax as asj
    from activesolid_jax import cells
    from activesolid_jax.cells._mechanics import default_force_tol

    f32 = _run_float32(CELLS_SCRIPT, tmp_path)
    assert float(f32["force"]) <= float(f32["tol"]) == pytest.approx(100 * 2.0**-23 * float(f32["n"]) ** 0.5)
    assert default_force_tol(400, jnp.float64) == 1e-9  # float64 as before
    grid = asj.PeriodicGrid(32, length=2 * jnp.pi)
    gfun = lambda xi: asj.metric_from_beltrami(0.3 * jnp.exp(1j * jnp.sin(xi.real)),  # noqa: E731
                                               jnp.exp(0.1 * jnp.cos(xi.real) * jnp.sin(xi.imag)))
    c64 = np.asarray(cells.equilibrium(cells.Tissue.from_metric(grid, gfun, n_cells=400), bulk_modulus=2.0).centroids)
    assert np.max(np.abs(f32["c"] - c64)) < 3e-5 * np.max(np.abs(c64))  # measured 7e-6


def test_an_ode_stages_float32_roundoff_asymmetry_is_not_a_bad_metric():
    """Inside ``simulate`` every trial state passes ``sanitize_metric``; its symmetry check at
    1e-8 × max|g| rejected the float32 stages of the README tour's torus run (a roundoff
    asymmetry of a few eps), and the step size collapsed (4096 steps, 2401 rejected). The
    threshold is now ``max(1e-8, 1000 eps)``, and the default controller's tolerances follow
    the dtype."""
    import jax.numpy as jnp

    from activesolid_jax._core.validate import sanitize_metric
    from activesolid_jax._dynamics.dynamics import step_controller

    g = jnp.broadcast_to(jnp.array([[2.0, 0.3], [0.3 + 4e-7, 1.0]], jnp.float32), (4, 4, 2, 2))
    assert bool(sanitize_metric(g)[1])  # float32: 2e-7 of max|g| is roundoff
    assert not bool(sanitize_metric(g.astype(jnp.float64))[1])  # float64: still refused
    assert not bool(sanitize_metric(g.at[..., 1, 0].add(1e-3))[1])  # a real asymmetry, refused in both
    c32, c64 = step_controller(None, {}, "simulate", jnp.float32), step_controller(None, {}, "simulate", jnp.float64)
    assert (c32.rtol, c32.atol) == (1e-5, 1e-6) and (c64.rtol, c64.atol) == (1e-8, 1e-10)
