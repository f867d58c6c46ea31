"""Adiabatic dynamics: QC flow, uniform drive, T1 saturation, Maxwell relaxation, Ricci flow, I/O."""

import warnings
import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import activesolid_jax as asj
from helpers import assert_grad_matches_central_fd, random_torus_metric

GRID = asj.PeriodicGrid(8)


def uniform(grid, M):
    return jnp.broadcast_to(jnp.asarray(M, float), grid.shape + (2, 2))


def test_trajectory_satisfies_eulerian_qc_flow():
    grid = asj.PeriodicGrid(32)
    X, Y = grid.xi.real, grid.xi.imag
    g0 = asj.metric_from_beltrami(0.2 * jnp.exp(1j * jnp.sin(X)), jnp.exp(0.1 * jnp.cos(Y)))
    m_zz = 0.6 * (1 + 0.3 * jnp.cos(X)) + 0.2j * jnp.sin(Y)
    model = asj.ActiveSolid(m=asj.rate_from_complex(m_zz, 0.1))
    h = 1e-4
    tr = asj.simulate(grid, g0, model=model, ts=[0.0, 0.3 - h, 0.3, 0.3 + h], progress=False, rtol=1e-12, atol=1e-13)
    rate, _ = asj.eulerian_qc_rate(tr)
    assert float(jnp.max(jnp.abs(rate[1] - m_zz / 4))) < 1e-6


def test_uniform_drive_gives_exponential_extension():
    r = 0.4
    model = asj.ActiveSolid(m=jnp.diag(jnp.array([r, -r])), mechanics=True)
    ts = np.linspace(0.0, 1.0, 5)
    tr = asj.simulate(GRID, uniform(GRID, jnp.eye(2)), model=model, saveat=diffrax.SaveAt(ts=ts), progress=False,
                      solver=diffrax.Dopri8())
    periods = np.asarray(tr.boundary)  # physical periods (w)
    aspect = np.abs(periods[:, 0]) / np.abs(periods[:, 1])
    np.testing.assert_allclose(np.log(aspect), r * ts, atol=1e-7)
    assert float(jnp.max(jnp.abs(tr.total_stress))) < 1e-9  # adiabatic flow stays stress-free


@pytest.mark.parametrize("gamma", [0.0, 2.0])
def test_t1s_bound_tension_anisotropy(gamma):
    r = 0.8  # m_zz = 2r = 1.6: saturation m_zz/(4γ) = 0.2, beyond the linear regime
    model = asj.ActiveSolid(m=jnp.diag(jnp.array([r, -r])), gamma_t1=gamma)
    ts = np.array([0.0, 2.0, 10.0])
    tr = asj.simulate(GRID, uniform(GRID, jnp.eye(2)), model=model, ts=ts, progress=False)
    mu = np.asarray(tr.mu_zeta_z[:, 0, 0])
    if gamma == 0:
        np.testing.assert_allclose(mu, np.tanh(r * ts / 2), atol=1e-7)  # grows towards 1 without T1s
    else:
        # exact steady state of the uniform model (Ṁ = (m - T(γμ))M/2 has a fixed point where
        # T(γμ) = m): μ* = m_zz/(4γ), reached exponentially
        assert abs(mu[-1] - 2 * r / (4 * gamma)) < 1e-6
        assert float(jnp.max(jnp.abs(tr.mu_z_w))) < 1e-9  # free: no elastic shear, only active T1s


def test_maxwell_relaxation_with_pinned_cells():
    gamma, s = 1.5, 0.02
    g0 = uniform(GRID, jnp.diag(jnp.array([1 + s, 1 - s])))
    model = asj.ActiveSolid(gamma_t1=gamma, options=asj.TorusOptions(macro_deformation=jnp.eye(2)), bulk_modulus=2.0)
    ts = np.linspace(0.0, 2.0, 5)
    tr = asj.simulate(GRID, g0, model=model, ts=ts, progress=False)
    st = np.asarray(tr.total_stress[:, 0, 0])
    dev = np.hypot((st[:, 0, 0] - st[:, 1, 1]) / 2, st[:, 0, 1])
    slope = np.polyfit(ts, np.log(dev), 1)[0]
    assert abs(slope + gamma) < 0.03 * gamma, slope  # eq. maxwell_relax: decay at rate γ_T1


def test_ricci_flow_flattens_tension_metric():
    grid = asj.PeriodicGrid(16)
    X, Y = grid.xi.real, grid.xi.imag
    g0 = jnp.exp(0.4 * jnp.cos(X) * jnp.sin(Y))[..., None, None] * jnp.eye(2)
    model = asj.ActiveSolid(beta=1.0)
    ts = np.linspace(0.0, 1.0, 6)
    tr = asj.simulate(grid, g0, model=model, ts=ts, progress=False)
    K2 = np.sqrt(np.mean(np.asarray(tr.curvature) ** 2, axis=(1, 2)))
    assert np.all(np.diff(K2) < 0) and K2[-1] < 0.5 * K2[0], K2


def test_save_load_checkpoint_resume_and_failure(tmp_path, capsys):
    model = asj.ActiveSolid(m=jnp.diag(jnp.array([0.3, -0.3])), gamma_t1=0.5)
    g0 = uniform(GRID, jnp.diag(jnp.array([1.1, 0.9])))
    ts = np.linspace(0.0, 1.0, 5)
    full = asj.simulate(GRID, g0, model=model, ts=ts, progress=False)
    path = tmp_path / "traj.npz"
    asj.save_trajectory(path, full)
    back = asj.load_trajectory(path)
    for a, b in zip(jax.tree_util.tree_leaves(full.fields), jax.tree_util.tree_leaves(back.fields)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    ck = tmp_path / "ck.npz"
    part = asj.simulate(GRID, g0, model=model, ts=ts, progress=False, checkpoint=ck, max_segments=2)
    assert part.ts.shape == (3,)
    resumed = asj.simulate(GRID, g0, model=model, ts=ts, progress=False, checkpoint=ck, resume=True)
    assert float(jnp.max(jnp.abs(resumed.g - full.g))) <= 1e-12
    assert float(jnp.max(jnp.abs(resumed.a - full.a))) <= 1e-12
    # a drive that degenerates the tension triangles (|μ| → 1) fails with the time named
    bad = asj.ActiveSolid(m=jnp.diag(jnp.array([8.0, -8.0])))
    with pytest.raises(asj.SimulationError, match=r"failed in \[") as err:
        asj.simulate(GRID, uniform(GRID, jnp.eye(2)), model=bad, ts=[0.0, 0.5, 5.0], progress=False, max_steps=200)
    assert err.value.trajectory.ts.shape == (2,)
    with pytest.raises(ValueError, match="`ts`"):
        asj.simulate(GRID, g0, model=model, ts=[0.0, 0.0])
    with pytest.raises(TypeError, match="`model`"):
        asj.simulate(GRID, g0, model="fast", ts=[0.0, 1.0])
    # progress meters (diffrax-style init/step/close): a meter of one's own sees every segment
    # and is closed once, also when the run fails; the bar says t = 0.5 / 1 (it once read "t = , 0.5 / 1")

    class Recorder(asj.AbstractProgressMeter):
        log: list

        def init(self, t0, t1):
            self.log.append(("init", t0, t1))
            return 0

        def step(self, state, t, steps, seconds):
            self.log.append(("step", t, state))
            return state + 1

        def close(self, state):
            self.log.append(("close", state))

    rec = Recorder([])
    asj.simulate(GRID, g0, model=model, ts=ts, progress=rec)
    assert rec.log == [("init", 0.0, 1.0)] + [("step", t, k) for k, t in enumerate(ts[1:])] + [("close", 4)]
    rec = Recorder([])
    with pytest.raises(asj.SimulationError):
        asj.simulate(GRID, uniform(GRID, jnp.eye(2)), model=bad, ts=[0.0, 0.5, 5.0], progress=rec, max_steps=200)
    assert rec.log[0][0] == "init" and rec.log[-1][0] == "close" and [e[0] for e in rec.log].count("close") == 1
    capsys.readouterr()
    asj.simulate(GRID, g0, model=model, ts=ts, progress="bar")
    err = capsys.readouterr().err
    assert "simulate t = 1 / 1" in err and "t = ," not in err and "steps" in err
    asj.simulate(GRID, g0, model=model, ts=ts, progress=True)
    lines = capsys.readouterr().err.strip().splitlines()
    assert "compiling" in lines[0] and lines[-1].startswith("  t = 1 / 1")
    with pytest.raises(ValueError, match="`progress` must be an AbstractProgressMeter"):
        asj.simulate(GRID, g0, model=model, ts=ts, progress="loud")


def test_trajectory_reports_its_worst_resolution():
    """Every saved state carries its spectral-tail estimate; the run warns once with the
    worst (and its time) when it exceeds the tolerance, and the estimate falls as the grid
    is refined."""
    worst = []
    for n in (8, 16):
        grid = asj.PeriodicGrid(n)
        g0 = random_torus_metric(grid, 2, 0.3)
        model = asj.ActiveSolid(m=jnp.diag(jnp.array([0.3, -0.3])))
        if n == 8:
            with pytest.warns(asj.ResolutionWarning, match=r"simulate \(worst saved state, t=.*try a 16×16 grid"):
                tr = asj.simulate(grid, g0, model=model, ts=[0.0, 0.25, 0.5], progress=False)
            assert not bool(tr.resolved)
            with pytest.raises(asj.ResolutionError):
                asj.simulate(grid, g0, model=model, ts=[0.0, 0.25, 0.5], progress=False, require_resolved=True)
        else:
            tr = asj.simulate(grid, g0, model=model, ts=[0.0, 0.25, 0.5], progress=False, resolution_tol=1e-3)
            assert bool(tr.resolved)
        assert tr.resolution.shape == (3,)
        assert float(tr.worst_resolution) == float(jnp.max(tr.resolution))
        assert tr.worst_resolution_time in (0.0, 0.25, 0.5)
        # the per-state estimate is the worst of the static solves at the saved state (here
        # the maps z of g and ζ of a; no mechanics)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", asj.ResolutionWarning)
            each = [float(asj.isothermal_coordinates(grid, m[-1]).resolution) for m in (tr.g, tr.a)]
        assert abs(float(tr.resolution[-1]) - max(each)) <= 1e-9 * max(each)
        worst.append(float(tr.worst_resolution))
    assert worst[1] < worst[0] / 100


def test_disk_dynamics_follow_the_natural_bc_qc_flow():
    grid = asj.DiskGrid(12, 24)
    X, Y = grid.xi.real, grid.xi.imag
    m_zz = 0.5 * (1 + 0.3 * X) + 0.1j * Y
    m_zzbar = 0.2 + 0.1 * X
    model = asj.ActiveSolid(m=asj.rate_from_complex(m_zz, m_zzbar))
    g0 = jnp.broadcast_to(jnp.eye(2), grid.shape + (2, 2))
    h = 1e-4
    tr = asj.simulate(grid, g0, model=model, ts=[0.0, 0.2 - h, 0.2, 0.2 + h], progress=False, rtol=1e-12, atol=1e-13)
    rate, _ = asj.eulerian_qc_rate(tr)
    # m is a function of ξ, so compare at the same material points
    assert float(jnp.max(jnp.abs(rate[1] - m_zz / 4))) < 1e-6
    # the natural BC stays satisfied: λ_g = 1 on the boundary at every saved time
    for k in range(tr.ts.shape[0]):
        lam = asj.conformal_factor(grid, tr.g[k], asj.DiskMap(grid, tr.z[k]))
        assert float(jnp.max(jnp.abs(lam[0] - 1))) < 1e-8
    assert float(jnp.abs(tr.boundary[-1]).max()) > 1.0  # the boundary is an output that moves


@pytest.mark.slow  # long: runs in CI's slow phase (README: the default suite stays short)
def test_mechanical_feedback_and_smooth_yield():
    # feedback: m responds to the current tension anisotropy (a saturating self-reinforcement)
    def m_feedback(t, f):
        return asj.rate_from_complex(2.0 * (1 - 2 * f.mu_zeta_z), 0.0)

    model = asj.ActiveSolid(m=m_feedback, gamma_t1=0.0)
    tr = asj.simulate(GRID, uniform(GRID, jnp.eye(2)), model=model, ts=[0.0, 4.0, 12.0], progress=False)
    mu = np.asarray(tr.mu_zeta_z[:, 0, 0]).real
    assert abs(mu[-1] - 0.5) < 1e-3 and mu[1] < mu[2]  # the fixed point of the feedback, μ = 1/2
    # a smooth yield threshold: no T1s below it, relaxation above it
    for mu_y, expect_relax in ((0.5, False), (0.05, True)):
        model = asj.ActiveSolid(m=jnp.diag(jnp.array([0.4, -0.4])), gamma_t1=2.0, t1_yield=mu_y, t1_width=0.01)
        tr = asj.simulate(GRID, uniform(GRID, jnp.eye(2)), model=model, ts=[0.0, 1.0], progress=False)
        mu1 = float(jnp.abs(tr.mu_zeta_z[-1, 0, 0]))
        assert (mu1 < 0.15) == expect_relax, (mu_y, mu1)  # tanh(0.2) ≈ 0.197 without T1s


@pytest.mark.slow
def test_gradients_through_integrate_match_finite_differences():
    """Reverse mode through diffrax (RecursiveCheckpointAdjoint) and the implicit static solves,
    with T1s and force balance on, w.r.t. the drive amplitude and γ_T1."""
    X, Y = GRID.xi.real, GRID.xi.imag
    g0 = asj.metric_from_beltrami(0.1 * jnp.exp(1j * jnp.sin(X)), jnp.exp(0.05 * jnp.cos(Y)))

    def loss(p):
        amp, gamma = p
        m = asj.rate_from_complex(amp * (1 + 0.3 * jnp.cos(X)) + 0j * X, 0.0)
        model = asj.ActiveSolid(m=m, gamma_t1=gamma, mechanics=True, bulk_modulus=2.0)
        g, a = asj.integrate(GRID, g0, g0, model=model, ts=jnp.linspace(0, 0.5, 3), rtol=1e-10, atol=1e-12)
        f = asj.derive_fields(GRID, model, 0.5, g[-1], a[-1])
        return jnp.mean(jnp.abs(f.w) ** 2) + jnp.mean(jnp.abs(f.mu_zeta_w) ** 2)

    assert_grad_matches_central_fd(loss, jnp.array([0.6, 0.8]))


def test_one_grid_metadata_format_and_old_files(tmp_path):
    """npz and netCDF carry the same grid metadata (``grid.metadata()``); a trajectory file
    of the older format (a ``grid`` string triple, no ``resolution`` field) still loads."""
    from activesolid_jax._core.domain import grid_from_metadata

    for grid in (asj.PeriodicGrid(8, 3.0), asj.DiskGrid(6, 12)):
        assert grid_from_metadata(grid.metadata()) == grid
    with pytest.raises(ValueError, match="grid_kind"):
        grid_from_metadata({"grid_kind": "sphere"})
    tr = asj.simulate(GRID, uniform(GRID, jnp.eye(2)), model=asj.ActiveSolid(m=jnp.diag(jnp.array([0.1, -0.1]))),
                      ts=[0.0, 0.1])
    path = tmp_path / "new.npz"
    asj.save_trajectory(path, tr)
    with np.load(path) as f:
        arrays = {k: f[k] for k in f.files if k not in ("grid_metadata", "field_resolution", "resolution_tol")}
    old = tmp_path / "old.npz"
    np.savez(old, grid=np.asarray(["torus", str(GRID.n), str(GRID.length)]), **arrays)
    back = asj.load_trajectory(old)
    assert back.grid == GRID and np.array_equal(np.asarray(back.w), np.asarray(tr.w))
    assert bool(jnp.all(jnp.isnan(back.resolution)))  # unknown for the old file
