"""The free rim: residuals that mean what they say, the diagnosis of a creased rim, the
marginal cable (a rim line tension Γ) and `refine=True` (docs/theory.md "The free rim")."""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import activesolid_jax as asj
from activesolid_jax._rims.diagnosis import _self_overlap
from helpers import assert_grad_matches_central_fd, disk_metric_with_max_mu, disk_tracking_rate_against_fd, plane_wave_disk_metric


def _uniform(grid, c):
    return jnp.broadcast_to(c**2 * jnp.eye(2), grid.shape + (2, 2))


def _laplace_radius(c, n, B, gamma, p0=1.0):
    """The closed form of a uniform disk (g = c² I, density n, linear EOS of modulus B) with
    a rim cable Γ: w = R ξ, σ = p0 c / R, and the Laplace law σ^tot_rr = σ - P(n/R²) = -Γ/R
    gives p0 (1 - B) R² - (p0 c + Γ) R + p0 B n = 0."""
    a, b, cc = p0 * (1 - B), -(p0 * c + gamma), p0 * B * n
    if a == 0:
        return -cc / b
    return (-b - np.sqrt(b * b - 4 * a * cc)) / (2 * a)


def test_rim_cable_obeys_the_laplace_law_of_a_uniform_disk():
    grid = asj.DiskGrid(8, 16)
    c, n, B = 1.3, 1.1, 2.0
    for gamma in (0.5, 2.0):  # one compiled solve (Γ is data)
        e = asj.equilibrium(grid, _uniform(grid, c), density=n, bulk_modulus=B,
                            options=asj.DiskOptions(boundary=asj.Free(line_tension=gamma)))
        R = _laplace_radius(c, n, B, gamma)
        assert bool(e.converged) and bool(e.resolved)
        assert float(jnp.max(jnp.abs(e.w.values - R * grid.xi))) < 1e-10
        assert float(jnp.max(jnp.abs(e.pressure - (c + gamma) / R))) < 1e-9  # the pressure jump p = σ + Γ/R
        N = jnp.stack([jnp.cos(grid.theta), jnp.sin(grid.theta)], -1)
        s_nn = jnp.einsum("ka,kab,kb->k", N, e.total_stress[0], N)
        assert float(jnp.max(jnp.abs(s_nn + gamma / R))) < 1e-9


def test_linear_theory_of_the_cable_is_the_derivative_of_the_closed_form():
    grid = asj.DiskGrid(8, 16)
    B, gamma = 2.0, 1e-3
    lin = asj.linear_equilibrium(grid, jnp.zeros(grid.shape), jnp.zeros(grid.shape), B,
                                 options=asj.DiskOptions(boundary=asj.Free(line_tension=gamma)))
    h = 1e-6
    dR = (_laplace_radius(1.0, 1.0, B, h) - _laplace_radius(1.0, 1.0, B, -h)) / (2 * h)  # -1/3 for B = 2
    u = lin.displacement[..., 0] + 1j * lin.displacement[..., 1]
    assert abs(dR + 1 / 3) < 1e-8
    assert float(jnp.max(jnp.abs(u - gamma * dR * grid.xi))) < 1e-12


def test_gradient_in_the_line_tension_matches_central_differences():
    grid = asj.DiskGrid(8, 16)
    g = disk_metric_with_max_mu(grid, 0.3)

    def loss(p):
        gam = p[0] + p[1] * jnp.cos(grid.theta)
        e = asj.equilibrium(grid, g, bulk_modulus=2.0, options=asj.DiskOptions(boundary=asj.Free(line_tension=gam)), throw=False)
        return jnp.mean(e.pressure) + jnp.sum(jnp.abs(e.w.values[0]) ** 2) / grid.n_theta

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", asj.ResolutionWarning)
        assert_grad_matches_central_fd(loss, jnp.array([0.3, 0.1]), h=1e-5, rtol=1e-6)


def test_a_creased_rim_is_diagnosed_and_its_residual_is_the_solved_one():
    """A plane-wave pattern (max|μ| 0.7, about two oscillations across the disk) that creases
    the free rim: converged, `residual` (the solved equations) within its tolerance, the
    unsolved part reported as `truncation`, no error blaming the boundary, and a warning that
    names the crease instead of recommending a finer grid."""
    grid = asj.DiskGrid(16, 32)
    g = plane_wave_disk_metric(grid, 0, 0.7, 0.3)
    with pytest.warns(asj.ResolutionWarning) as record:
        e = asj.equilibrium(grid, g, bulk_modulus=2.0)
    assert bool(e.converged) and not bool(e.resolved)
    assert float(e.residual) <= e.residual_tol
    assert float(e.truncation) > 1e-3  # what the grid leaves: large on a creased rim
    d = e.diagnosis
    assert isinstance(d, asj.RimDiagnosis) and d.creased and d.refinement_cannot_converge
    assert d.at_rim and d.hoop_min < -0.3 and not d.ellipticity_lost
    msg = str(record[-1].message)
    assert "the free rim creases at θ*" in msg and "refining the grid will not converge" in msg
    assert "try a" not in msg


def test_residual_is_within_its_tolerance_on_both_domains():
    for grid, g in [(asj.DiskGrid(8, 16), plane_wave_disk_metric(asj.DiskGrid(8, 16), 1, 0.3, 0.2)),
                    (asj.PeriodicGrid(16), jnp.broadcast_to(jnp.eye(2), (16, 16, 2, 2)))]:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", asj.ResolutionWarning)
            e = asj.equilibrium(grid, g, bulk_modulus=2.0)
        assert bool(e.converged) and float(e.residual) <= e.residual_tol


def test_a_resolved_uniform_disk_has_a_healthy_diagnosis():
    """The diagnosis on the isotropic reference state (where the Stroh roots are repeated):
    no hoop stress, no overlap, a positive surface-stability margin, an elliptic interior."""
    grid = asj.DiskGrid(8, 16)
    g = _uniform(grid, 1.0)
    e = asj.equilibrium(grid, g, bulk_modulus=2.0)
    assert e.diagnosis is None  # resolved: nothing to diagnose
    d = asj.diagnose_disk(grid, g, asj.Material(bulk_modulus=2.0), e)
    assert np.max(np.abs(np.asarray(d.hoop))) < 1e-10 and not bool(d.self_overlap)
    assert 0.1 < d.lopatinskii_min <= 1.0 and float(d.acoustic_min) > 0
    assert abs(d.curvature_max - 1.0) < 1e-10 and not d.creased


def test_self_overlap_of_a_polygon():
    t = np.linspace(0, 2 * np.pi, 200, endpoint=False) + 0.01  # no vertex on the crossing
    assert not _self_overlap(np.exp(1j * t))
    assert _self_overlap(np.sin(t) + 0.5j * np.sin(2 * t))  # a figure eight


def test_unbalanced_tractions_are_refused_before_the_solve_and_free_rims_never_raise():
    grid = asj.DiskGrid(8, 16)
    g = _uniform(grid, 1.0)
    with pytest.raises(ValueError, match="`boundary`: the applied traction is not balanced"):
        asj.equilibrium(grid, g, bulk_modulus=2.0, options=asj.DiskOptions(boundary=asj.Traction(lambda th: 0.1 + 0 * th)))
    with pytest.raises(ValueError, match="torque"):
        asj.equilibrium(grid, g, bulk_modulus=2.0, options=asj.DiskOptions(boundary=asj.Traction(lambda th: 0.1j * jnp.exp(1j * th))))
    e = asj.equilibrium(grid, g, bulk_modulus=2.0, options=asj.DiskOptions(boundary=asj.Traction(lambda th: 0.1 * jnp.exp(1j * th))))
    assert bool(e.converged) and bool(e.resolved)
    with pytest.raises(ValueError, match="line_tension"):
        asj.equilibrium(grid, g, bulk_modulus=2.0, options=asj.DiskOptions(boundary=asj.Free(line_tension=-0.1)))


def test_refine_doubles_the_grid_until_resolved_and_stops_on_a_crease():
    def metric(seed, mm):
        return lambda xi: plane_wave_disk_metric(asj.DiskGrid(*xi.shape), seed, mm, 0.2, oscillations=(1.0, 1.5))

    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        e = asj.equilibrium(asj.DiskGrid(8, 16), metric(0, 0.2), bulk_modulus=2.0, options=asj.DiskOptions(refine=True, max_grid=(32, 64)),
                            resolution_tol=1e-4)
    assert e.refinement_stop == "resolved" and bool(e.resolved) and not record
    shapes = [s[:2] for s in e.refinement]
    assert shapes[0] == (8, 16) and e.w.grid.shape == shapes[-1] and len(shapes) >= 2
    res = [s[2] for s in e.refinement]
    assert all(b < a / 10 for a, b in zip(res, res[1:]))  # spectral: orders of magnitude per doubling
    with pytest.warns(asj.ResolutionWarning, match="creases"):
        c = asj.equilibrium(asj.DiskGrid(16, 32), plane_wave_disk_metric(asj.DiskGrid(16, 32), 1, 0.85, 0.1),
                            bulk_modulus=2.0, options=asj.DiskOptions(refine=True))
    # a converged solve whose rim crosses itself stops at once (a verdict from the margin or
    # the curvature alone is confirmed on the next doubling: the slow test below)
    assert c.refinement_stop == "cannot converge" and c.diagnosis.creased and bool(c.diagnosis.self_overlap)
    assert len(c.refinement) == 1 and bool(c.converged)
    with pytest.raises(TypeError, match="a DiskOptions does not apply to a PeriodicGrid"):
        asj.equilibrium(asj.PeriodicGrid(8), _uniform(asj.PeriodicGrid(8), 1.0), bulk_modulus=2.0, options=asj.DiskOptions(refine=True))


@pytest.mark.slow
def test_a_rim_cable_regularises_the_crease():
    """The creased case above with a cable Γ = 0.1: refinement converges spectrally to a
    resolved solution (measured 5e-3, 5e-4, 2e-5, 2e-8 on 16×32 to 128×256)."""
    g = lambda xi: plane_wave_disk_metric(asj.DiskGrid(*xi.shape), 0, 0.7, 0.3)  # noqa: E731
    e = asj.equilibrium(asj.DiskGrid(16, 32), g, bulk_modulus=2.0, options=asj.DiskOptions(refine=True, boundary=asj.Free(line_tension=0.1)))
    assert e.refinement_stop == "resolved" and bool(e.resolved)
    res = [s[2] for s in e.refinement]
    assert all(b < a / 5 for a, b in zip(res, res[1:]))


@pytest.mark.slow
def test_line_tension_under_jit_and_vmap():
    grid = asj.DiskGrid(8, 16)
    g = _uniform(grid, 1.0)

    @jax.jit
    def radius(gam):
        e = asj.equilibrium(grid, g, bulk_modulus=2.0, options=asj.DiskOptions(boundary=asj.Free(line_tension=gam)), throw=False)
        return jnp.mean(jnp.abs(e.w.values[0]))

    gams = jnp.array([0.0, 0.5])
    got = jax.vmap(radius)(gams)
    want = [_laplace_radius(1.0, 1.0, 2.0, float(x)) for x in gams]
    assert np.allclose(np.asarray(got), want, atol=1e-10)


@pytest.mark.slow  # ~30 s (compiles the tracked tangent solve with a time-dependent boundary)
def test_tracking_rate_follows_a_time_dependent_line_tension():
    """A cable Γ(θ, t) in the dynamics (``boundary`` a callable of t): the tracked rate ẏ
    with ġ = ṅ = 0 is the central difference in t of fresh solves with Γ(θ, t ± h)."""
    grid = asj.DiskGrid(8, 16)
    g = disk_metric_with_max_mu(grid, 0.3)

    def bc(t):
        return asj.Free(line_tension=lambda th: (0.2 + 0.05 * jnp.cos(th)) * (1 + 0.5 * t))

    dy, fd, ok = disk_tracking_rate_against_fd(grid, g, bc)
    assert bool(ok)
    assert float(jnp.max(jnp.abs(fd))) > 1e-2  # the cable moves the rim
    assert float(jnp.max(jnp.abs(dy - fd))) <= 1e-6 * float(jnp.max(jnp.abs(fd)))


@pytest.mark.slow  # a tracked simulate (compiles the ODE right-hand side)
def test_a_uniform_disk_follows_the_laplace_law_of_a_ramped_cable(tmp_path):
    """No drive, a rim cable ramped Γ(t) = 0.2 + 0.6 t: the tracked map stays R(Γ(t)) ξ,
    the closed form of the Laplace law."""
    grid = asj.DiskGrid(8, 16)
    eye = _uniform(grid, 1.0)
    model = asj.ActiveSolid(m=jnp.zeros((2, 2)), mechanics=True, bulk_modulus=2.0,
                            options=asj.DiskOptions(boundary=lambda t: asj.Free(line_tension=0.2 + 0.6 * t)))
    ts = np.array([0.0, 0.5, 1.0])
    ck = tmp_path / "ck.npz"
    traj = asj.simulate(grid, eye, eye, model=model, ts=ts, progress=False, rtol=1e-9, atol=1e-11, checkpoint=ck)
    with np.load(ck) as f:
        tracked = f["saved_w"]
    for k, t in enumerate(ts):
        R = _laplace_radius(1.0, 1.0, 2.0, 0.2 + 0.6 * t)
        assert float(jnp.max(jnp.abs(traj.w[k] - R * grid.xi))) < 1e-10
        w_tracked = tracked[k][..., 0] + 1j * tracked[k][..., 1]
        assert float(np.max(np.abs(w_tracked - R * np.asarray(grid.xi)))) < 1e-7


@pytest.mark.slow  # ~20 s (Newton and the descent run to failure, twice)
def test_a_failed_solve_whose_rim_crosses_itself_is_diagnosed_and_the_error_says_so():
    """A strong pattern (max|μ| 0.85) with no equilibrium on 16×32: Newton and the descent
    fail, the last iterate's rim crosses itself and the map folds; the solution carries that
    diagnosis (converged=False) and the eager error names the cause instead of "raise
    `max_steps`"."""
    grid = asj.DiskGrid(16, 32)
    g = plane_wave_disk_metric(grid, 4, 0.85, 0.1)  # seed 3 no longer crosses (session 29)
    e = asj.equilibrium(grid, g, bulk_modulus=2.0, throw=False)
    d = e.diagnosis
    assert not bool(e.converged) and d is not None and not d.converged
    assert bool(d.self_overlap) and d.creased and d.folded and d.hoop_min < 0
    assert not d.ellipticity_lost  # the moduli of a state out of balance are not judged
    assert "crosses itself" in d.message() and "no equilibrium" in d.message()
    with pytest.raises(asj.ConvergenceError, match="crosses itself"):
        asj.equilibrium(grid, g, bulk_modulus=2.0)


@pytest.mark.slow  # a 32×64 failed solve
def test_refine_stops_on_a_rim_that_crosses_itself():
    """The strong benchmark case 4 (seed 6004): no grid converges (measured 32×64, 64×128,
    128×256 all fail, 410 s, before this stop); refine=True now stops on 32×64 with the cause."""
    g = lambda xi: plane_wave_disk_metric(asj.DiskGrid(*xi.shape), 6004, 0.7682707029049343,  # noqa: E731
                                          0.09043148742048396)
    e = asj.equilibrium(asj.DiskGrid(32, 64), g, bulk_modulus=2.0, throw=False, options=asj.DiskOptions(refine=True))
    assert e.refinement_stop == "cannot converge" and len(e.refinement) == 1 and not e.refinement[0][3]
    assert e.diagnosis.creased and not e.diagnosis.converged


@pytest.mark.slow  # refines to 128×256
def test_a_crease_verdict_without_self_overlap_is_confirmed_before_refinement_stops():
    """The mild benchmark case 43 (seed 5043): on 32×64 the margin (0.136) and the curvature
    (9 × radius) gave a crease verdict, but its estimate falls 2e-4, 8e-6 on doubling. With
    the verdict confirmed on the next grid before stopping, refinement resolves it."""
    g = lambda xi: plane_wave_disk_metric(asj.DiskGrid(*xi.shape), 5043, 0.30506033275773714,  # noqa: E731
                                          0.3206219546031805)
    e = asj.equilibrium(asj.DiskGrid(32, 64), g, bulk_modulus=2.0, throw=False, options=asj.DiskOptions(refine=True))
    assert e.refinement_stop == "resolved" and bool(e.resolved) and len(e.refinement) >= 2


def _diagnosis(**kw):
    n = 8
    base = dict(error_radius=jnp.asarray(1.0), error_theta=jnp.asarray(0.0), hoop=jnp.full(n, -0.5).at[3].set(-0.7),
                curvature=jnp.full(n, 1.0), lopatinskii=jnp.full(n, 0.15), self_overlap=jnp.asarray(False),
                acoustic_min=jnp.asarray(0.1), acoustic_radius=jnp.asarray(0.5), acoustic_theta=jnp.asarray(0.0),
                line_tension=jnp.asarray(0.0))
    base.update(kw)
    return asj.RimDiagnosis(**base)


def test_rim_diagnosis_verdicts_and_wording():
    """The verdict logic on hand-made diagnoses (no solve): overlap decides; margin and
    curvature only on a converged bare rim; a failed iterate's moduli are not judged; the
    message names a loaded rim as such."""
    assert not _diagnosis().creased
    assert _diagnosis(self_overlap=jnp.asarray(True)).creased
    assert _diagnosis(lopatinskii=jnp.full(8, 0.01)).creased
    assert not _diagnosis(lopatinskii=jnp.full(8, 0.01), line_tension=jnp.asarray(0.1)).creased  # a cable
    assert not _diagnosis(self_overlap=jnp.asarray(True), hoop=jnp.full(8, 0.2)).creased  # no compression
    failed = _diagnosis(converged=False, lopatinskii=jnp.full(8, 0.0), acoustic_min=jnp.asarray(-1.0))
    assert not failed.creased and not failed.ellipticity_lost and not failed.refinement_cannot_converge
    crossed = _diagnosis(converged=False, self_overlap=jnp.asarray(True), fold_min=jnp.asarray(-0.3))
    assert crossed.creased and crossed.folded and "no equilibrium" in crossed.message()
    assert abs(crossed.crease_theta - 2 * np.pi * 3 / 8) < 1e-12
    loaded = _diagnosis(self_overlap=jnp.asarray(True), loaded=True)
    assert loaded.message().startswith("the loaded rim creases") and "Traction(" in loaded.message()
    assert _diagnosis(self_overlap=jnp.asarray(True)).message().startswith("the free rim creases")


def test_the_lopatinskii_margin_against_the_eigenvectors_of_the_stroh_matrix():
    """The margin of a traction-free rim (no cable) from the matrix sign function equals the one
    from the generalised eigenvectors of the Stroh matrix (a strained anisotropic state), and
    it does not depend on the cable's arguments when the cable is zero. (A loop variable once
    shadowed the cable weight, so every margin was that of a unit cable.)"""
    from activesolid_jax._rims.diagnosis import _moduli, _stroh_margin

    rng = np.random.default_rng(3)
    for trial in range(4):
        g = jnp.asarray(np.array([[1.6, 0.5], [0.5, 0.9]]) + 0.2 * trial * np.eye(2))
        F = jnp.asarray(np.eye(2) + 0.25 * rng.standard_normal((2, 2)))
        A = np.asarray(_moduli(F[None], g[None], jnp.ones(1), asj.LinearEOS(2.0), jnp.asarray(1.0)))[0]
        t = rng.uniform(0, 2 * np.pi)
        N, T = np.array([np.cos(t), np.sin(t)]), np.array([-np.sin(t), np.cos(t)])
        An = A / np.max(np.abs(A))
        AN, ANT = np.einsum("iajb,a,b->ij", An, N, N), np.einsum("iajb,a,b->ij", An, N, T)
        ATN, ATT = np.einsum("iajb,a,b->ij", An, T, N), np.einsum("iajb,a,b->ij", An, T, T)
        Ki = np.linalg.inv(AN)
        M = np.block([[-1j * Ki @ ANT, Ki], [ATT - ATN @ Ki @ ANT, -1j * ATN @ Ki]])
        lam = np.linalg.eigvals(M)
        grow = lam[lam.real > 0]
        assert grow.size == 2
        # the solutions that decay into the tissue (x_N < 0): the generalised eigenspace of the
        # roots with Re > 0; this model's roots come in a repeated pair, so the null space of
        # (M - λ)², λ the pair's mean
        K = np.linalg.matrix_power(M - np.mean(grow) * np.eye(4), 2)
        assert np.abs(grow[0] - grow[1]) < 1e-4 * np.abs(grow[0])
        Q = np.linalg.svd(K)[2][-2:].conj().T
        expected = np.linalg.svd(Q[2:], compute_uv=False)[-1]
        got = _stroh_margin(A, N, T)
        assert got == pytest.approx(expected, rel=1e-8, abs=1e-12)
        assert _stroh_margin(A, N, T, 0.0, np.array([0.6, 0.8])) == got
