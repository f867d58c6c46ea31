"""The discrete active tension network (activesolid_jax.cells) against the paper's
rectangular foam and against the continuum on uniform metrics."""

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import activesolid_jax as asj
from activesolid_jax import cells


def _foam_pressure(t1, t2, n0, B, p0=1.0):
    """The unloaded foam's pressure: ``p = P(n)`` with ``n = p²/(n0 τ1 τ2)`` (ℓ1 ℓ2 = τ1 τ2/p²),
    the positive root of ``p0 B p²/(n0 τ1 τ2) - p + p0 (1 - B) = 0``."""
    a, b, c = p0 * B / (n0 * t1 * t2), -1.0, p0 * (1 - B)
    return (-b + np.sqrt(b * b - 4 * a * c)) / (2 * a)


def _foam(nx=3, ny=2, t1=1.3, t2=0.7, n0=0.8, B=2.0):
    til = cells.rectangular_foam(nx, ny)
    tau = jnp.concatenate([jnp.full(nx * ny, t1), jnp.full(nx * ny, t2)])
    # start from a distorted rectangular layout
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="xy")
    r0 = jnp.asarray(np.stack([i.ravel() * 0.9, j.ravel() * 1.2], -1), float)
    r0 = r0 + 0.03 * jnp.asarray(np.random.default_rng(0).standard_normal(r0.shape))
    box0 = jnp.diag(jnp.array([0.9 * nx, 1.2 * ny]))
    return til, tau, r0, box0, n0, B


def test_rectangular_foam_unloaded_state_is_the_appendix_closed_form():
    t1, t2 = 1.3, 0.7
    til, tau, r0, box0, n0, B = _foam(t1=t1, t2=t2)
    eq = cells.periodic_equilibrium(til, tau, n0=n0, bulk_modulus=B, initial=(r0, box0))
    p = _foam_pressure(t1, t2, n0, B)
    d = cells.interface_vectors(til, eq.vertices, eq.box)
    ell = jnp.linalg.norm(d, axis=-1)
    # ℓ1 (horizontal, tension τ1) = τ2/p, ℓ2 = τ1/p  (paper appendix: ℓ⁰_{1,2} = τ_{2,1}/p)
    np.testing.assert_allclose(ell[:6], t2 / p, rtol=1e-12)
    np.testing.assert_allclose(ell[6:], t1 / p, rtol=1e-12)
    np.testing.assert_allclose(jnp.abs(d[:6, 1]), 0, atol=1e-12)
    A = cells.cell_areas(til, eq.vertices, eq.box)
    np.testing.assert_allclose(asj.LinearEOS(B)(1 / (n0 * A)), p, rtol=1e-12)
    sig = cells.batchelor_stress(til, eq.vertices, eq.box, tau, asj.LinearEOS(B), n0)
    np.testing.assert_allclose(sig, 0, atol=1e-12)


@pytest.mark.slow  # ~15 s (forward derivatives through the implicit Newton root)
def test_rectangular_foam_moduli_are_half_the_pressure_and_the_eos_bulk_modulus():
    """``μ_eff = p/2`` and ``B_eff = -p/2 + n P'(n)`` (paper appendix), from the stress
    response of the relaxed foam to imposed diagonal strains (implicit derivatives)."""
    t1, t2 = 1.3, 0.7
    til, tau, r0, box0, n0, B = _foam(t1=t1, t2=t2)
    eos = asj.LinearEOS(B)
    eq = cells.periodic_equilibrium(til, tau, n0=n0, bulk_modulus=B, initial=(r0, box0))
    p = _foam_pressure(t1, t2, n0, B)
    n = p**2 / (n0 * t1 * t2)
    K = B * n  # n P'(n) for P = 1 + B (n - 1), p0 = 1

    def stress(eps):
        F = jnp.diag(1.0 + eps)
        box = F @ eq.box
        sol = cells.periodic_equilibrium(til, tau, n0=n0, bulk_modulus=B, box=box,
                                         initial=(eq.vertices @ F.T, box))
        return cells.batchelor_stress(til, sol.vertices, box, tau, eos, n0)

    C = jax.jacfwd(stress)(jnp.zeros(2))  # dσ_ab / dε_c
    np.testing.assert_allclose(C[0, 0, 0], K, rtol=1e-10)  # C_xxxx = B_eff + μ
    np.testing.assert_allclose(C[1, 1, 0], K - p, rtol=1e-10)  # C_yyxx = B_eff - μ
    mu, B_eff = (C[0, 0, 0] - C[1, 1, 0]) / 2, (C[0, 0, 0] + C[1, 1, 0]) / 2
    np.testing.assert_allclose([mu, B_eff], [p / 2, K - p / 2], rtol=1e-10)


def _uniform(G):
    G = jnp.asarray(G)
    return lambda xi: jnp.broadcast_to(G, jnp.shape(xi) + (2, 2))


@pytest.mark.slow  # ~30 s (compiles a torus equilibrium as well)
def test_uniform_anisotropic_metric_on_a_hexagonal_tiling_matches_the_continuum():
    """Cells of a triangular label lattice under a uniform anisotropic ``g``: the centroids are an
    affine image ``M ξ`` of the labels with ``MᵀM = DwᵀDw`` of the continuum equilibrium (the
    shear of the isothermal map and the pressure-balance scale), and the cell pressures equal the
    continuum pressure."""
    B = 2.0
    G = np.array([[1.4, 0.3], [0.3, 0.8]])
    labels, per = cells.triangular_lattice_labels(6, 6)
    til = cells.periodic_tiling(labels, per)
    tau = cells.tensions_from_metric(til, _uniform(G))
    n0 = til.n_cells / (per[0] * per[1])  # continuum density n_ξ = 1 (units n0)
    eq = cells.periodic_equilibrium(til, tau, n0=n0, bulk_modulus=B)
    cen = cells.cell_centroids(til, eq.vertices, eq.box)
    M, _, res = cells.affine_fit(til.labels, cen)
    assert float(res) < 1e-10
    grid = asj.PeriodicGrid(8, length=1.0)
    sol = asj.equilibrium(grid, _uniform(G)(grid.xi), density=1.0, bulk_modulus=B)
    Dw = jnp.mean(sol.w.jacobian(), axis=(0, 1))
    np.testing.assert_allclose(M.T @ M, Dw.T @ Dw, rtol=1e-10)
    p_cells = asj.LinearEOS(B)(1 / (n0 * cells.cell_areas(til, eq.vertices, eq.box)))
    np.testing.assert_allclose(p_cells, jnp.mean(sol.pressure), rtol=1e-10)
    np.testing.assert_allclose(cells.batchelor_stress(til, eq.vertices, eq.box, tau, asj.LinearEOS(B), n0), 0,
                               atol=1e-11)


def test_bad_input_is_refused_by_name():
    labels, per = cells.triangular_lattice_labels(3, 4)
    til = cells.periodic_tiling(labels, per)
    tau = jnp.ones(til.n_edges)
    with pytest.raises(Exception, match="`tensions` must be positive"):
        cells.periodic_equilibrium(til, tau.at[3].set(-1.0), n0=1.0, bulk_modulus=2.0)
    with pytest.raises(Exception, match="`tensions` contains NaN"):
        cells.periodic_equilibrium(til, tau.at[0].set(jnp.nan), n0=1.0, bulk_modulus=2.0)
    with pytest.raises(ValueError, match="`tensions` must have shape"):
        cells.periodic_equilibrium(til, tau[:-1], n0=1.0, bulk_modulus=2.0)
    with pytest.raises(ValueError, match="`n0` must be a positive"):
        cells.periodic_equilibrium(til, tau, n0=0.0, bulk_modulus=2.0)
    with pytest.raises(ValueError, match="at least 3 cells"):
        cells.periodic_tiling(labels[:2], per)
    with pytest.raises(ValueError, match=r"label 0 is"):
        cells.periodic_tiling(labels - 1.0, per)
    with pytest.raises(ValueError, match="NaN or inf"):
        cells.periodic_tiling(np.where(np.arange(len(labels))[:, None] == 1, np.nan, labels), per)
    eq = cells.periodic_equilibrium(til, tau, n0=1.0, bulk_modulus=2.0)
    mirrored = eq.vertices * jnp.array([-1.0, 1.0])  # every cell clockwise
    with pytest.raises(ValueError, match="folds: cell"):
        cells.periodic_equilibrium(til, tau, n0=1.0, bulk_modulus=2.0, initial=(mirrored, eq.box))
    # a cell whose outline crosses itself but keeps a positive area: one corner pulled across
    # the far side of its cell (a bow-tie around a larger loop), every signed area still > 0
    from activesolid_jax.cells._mechanics import cell_areas, crossed_cells

    c = 0
    corners = [int(v) for v in np.asarray(til.cell_vertices[c])]
    corners = list(dict.fromkeys(corners))  # the padded corners repeat the first
    v, w = corners[0], corners[len(corners) // 2]
    centre = np.mean(np.asarray(eq.vertices)[corners], axis=0)
    for f in np.linspace(1.05, 1.6, 12):
        bowtie = np.asarray(eq.vertices).copy()
        bowtie[v] = centre + f * (np.asarray(eq.vertices)[w] - centre)  # across the cell, just past its far corner
        if np.all(np.asarray(cell_areas(til, jnp.asarray(bowtie), eq.box)) > 0) and crossed_cells(til, bowtie, eq.box).size:
            break
    else:
        pytest.fail("no positive-area bow-tie found for the test")
    t = time.perf_counter()
    with pytest.raises(ValueError, match=r"folds: the outline of cell \d+ crosses itself") as err:
        cells.periodic_equilibrium(til, tau, n0=1.0, bulk_modulus=2.0, initial=(jnp.asarray(bowtie), eq.box))
    assert "\n" not in str(err.value) and time.perf_counter() - t < 1.0
    assert crossed_cells(til, eq.vertices, eq.box).size == 0  # the equilibrium's cells are simple


def test_a_tissue_with_tensions_at_or_below_zero_is_refused_in_one_line_before_any_solve():
    """cells.equilibrium and cells.simulate check the tissue's tensions on the host: a one-line
    ValueError naming `tissue.tensions` within a second (it was an Equinox runtime error of
    17-34 lines after a 10-27 s continuum solve); a negative rim tension likewise."""
    import equinox as eqx

    grid = asj.PeriodicGrid(8)
    eye = lambda xi: jnp.broadcast_to(jnp.eye(2), xi.shape + (2, 2))  # noqa: E731
    tis = cells.Tissue.from_metric(grid, eye, n_cells=12)
    for value in (-0.5, 0.0, np.nan):
        bad = eqx.tree_at(lambda t: t.tensions, tis, tis.tensions.at[2].set(value))
        for call in (lambda: cells.equilibrium(bad, bulk_modulus=2.0),
                     lambda: cells.simulate(bad, lambda xi, t: eye(xi), [0.0, 0.1], bulk_modulus=2.0)):
            t = time.perf_counter()
            with pytest.raises(ValueError, match=r"`tissue.tensions` must be positive and finite") as err:
                call()
            assert time.perf_counter() - t < 1.0 and "\n" not in str(err.value) and "interface 2" in str(err.value)
    with pytest.raises(ValueError, match="`rim_tension` must be positive"):
        cells.Tissue.from_metric(asj.DiskGrid(6, 12), eye, n_cells=12, rim_tension=-1.0)


def _jittered_problem(nx, ny, jitter, seed, rng_seed, spread):
    """A jittered periodic tiling with tensions ``1 ± spread`` and random loss weights:
    ``(tiling, period, rng, tensions, weights, n0)``."""
    labels, per = cells.triangular_lattice_labels(nx, ny, jitter=jitter, seed=seed)
    til = cells.periodic_tiling(labels, per)
    rng = np.random.default_rng(rng_seed)
    tau0 = jnp.asarray(1.0 + spread * rng.uniform(-1, 1, til.n_edges))
    wts = jnp.asarray(rng.standard_normal((til.n_cells, 2)))
    return til, per, rng, tau0, wts, til.n_cells / (per[0] * per[1])


@pytest.mark.slow  # ~20 s
def test_a_far_start_converges_without_the_descent_fallback():
    """The globalised Newton (an Armijo search on the energy): from the equilibrium of an
    isotropic metric, the tensions of an anisotropic one (|μ| up to 0.2) are balanced with the
    20 L-BFGS steps alone and no fallback (``max_steps = 20``). Plain Newton from the same
    start stopped at a force of 0.49 (session-14 code, RESULTS.md session 15)."""
    grid = asj.PeriodicGrid(16, length=2 * np.pi)
    tis = cells.Tissue.from_metric(grid, lambda xi: jnp.broadcast_to(jnp.eye(2), xi.shape + (2, 2)), n_cells=100)
    kw = dict(n0=tis.n0, bulk_modulus=2.0, descent_steps=20, max_steps=20, edge_core=1e-3, throw=False)
    start = cells.periodic_equilibrium(tis.tiling, tis.tensions, **kw)
    assert bool(start.converged)

    def g_far(xi):
        x, y = jnp.real(xi), jnp.imag(xi)
        return asj.metric_from_beltrami(0.2 * jnp.exp(1j * y) * (0.8 + 0.2 * jnp.cos(x)), jnp.exp(0.1 * jnp.sin(x)))

    far = tis.with_metric(g_far)
    eq = cells.periodic_equilibrium(far.tiling, far.tensions, initial=(start.vertices, start.box), **kw)
    assert bool(eq.converged) and float(eq.force) <= 1e-9, (float(eq.force), eq.steps)
    assert int(eq.steps[0]) == 20  # no L-BFGS fallback


def test_smoother_pair_blocks_are_the_hessian_of_the_two_ends_of_a_short_interface():
    """The preconditioner's smoother blocks: the 2×2 vertex blocks and, for the two ends of an
    interface shorter than a quarter of the mean (here one shrunk to 2% of its length, next to
    a T1, with the interface core), the 4×4 block of the pair: both against the dense Hessian
    of the energy (``jax.hessian``)."""
    from activesolid_jax._core.stress import LinearEOS
    from activesolid_jax.cells._mechanics import _corners, _initial_vertices, cell_pressure_energy
    from activesolid_jax.cells._precondition import vertex_diagonal_blocks

    til, per, rng, tau, _, n0 = _jittered_problem(3, 4, 0.15, 3, 0, 0.2)
    r, box = np.array(_initial_vertices(til, jnp.float64)), jnp.diag(jnp.asarray(per))  # the Lagrangian layout
    a, b = (int(x) for x in np.asarray(til.edges[0]))
    d0 = np.asarray(cells.interface_vectors(til, jnp.asarray(r), box))[0]
    r[b] = r[b] - 0.98 * d0  # interface 0 shrunk to 2% of its length
    r = jnp.asarray(r)
    eos, core = LinearEOS(2.0), 1e-3
    H = jax.jit(jax.hessian(lambda x: cells.energy(til, x.reshape(-1, 2), box, tau, eos, n0, core)))(r.reshape(-1))
    d = cells.interface_vectors(til, r, box)
    np.testing.assert_allclose(np.linalg.norm(np.asarray(d[0])), 0.02 * np.linalg.norm(d0), rtol=1e-12)
    partner, B = jax.jit(lambda r_: vertex_diagonal_blocks(til, cells.interface_vectors(til, r_, box), _corners(til, r_, box),
                                                          tau, lambda A: cell_pressure_energy(A, eos, n0), n0, core))(r)
    partner, B, H = np.asarray(partner), np.asarray(B), np.asarray(H)
    assert partner[a] == b and partner[b] == a and np.sum(partner != np.arange(til.n_vertices)) == 2
    idx = [2 * a, 2 * a + 1, 2 * b, 2 * b + 1]
    np.testing.assert_allclose(B[a], H[np.ix_(idx, idx)], rtol=1e-10, atol=1e-10 * np.abs(H).max())
    v = next(v for v in range(til.n_vertices) if partner[v] == v)
    np.testing.assert_allclose(B[v][:2, :2], H[2 * v:2 * v + 2, 2 * v:2 * v + 2], rtol=1e-10)
    np.testing.assert_array_equal(B[v][2:, 2:], np.eye(2))


@pytest.mark.slow  # ~20 s (the implicit adjoint and four more solves)
def test_gradient_in_the_tensions_and_the_bulk_modulus_matches_central_differences():
    """Implicit gradients of a loss of the equilibrium centroids (through the Newton root) against
    central differences, on a jittered 12-cell tiling with a free box."""
    til, per, rng, tau0, wts, n0 = _jittered_problem(3, 4, 0.15, 3, 0, 0.2)
    start = cells.periodic_equilibrium(til, tau0, n0=n0, bulk_modulus=2.0)

    def loss(tau, B):
        eq = cells.periodic_equilibrium(til, tau, n0=n0, bulk_modulus=B, initial=(start.vertices, start.box))
        c = cells.cell_centroids(til, eq.vertices, eq.box)
        return jnp.sum(wts * (c - c.mean(axis=0))) + jnp.sum(eq.box)

    g_tau, g_B = jax.grad(loss, argnums=(0, 1))(tau0, 2.0)
    d = jnp.asarray(rng.standard_normal(til.n_edges))
    h = 1e-5
    fd_tau = (loss(tau0 + h * d, 2.0) - loss(tau0 - h * d, 2.0)) / (2 * h)
    fd_B = (loss(tau0, 2.0 + h) - loss(tau0, 2.0 - h)) / (2 * h)
    np.testing.assert_allclose(jnp.dot(g_tau, d), fd_tau, rtol=1e-6)
    np.testing.assert_allclose(g_B, fd_B, rtol=1e-6)


def test_coarse_graining_a_uniform_hexagonal_tiling_is_exact():
    """``g`` from tensions of a uniform metric, ``a = I/h²`` (unit edges of spacing h) and
    ``n_ξ = 2/(√3 h²)``, at every cell and on the grid."""
    G = np.array([[1.4, 0.3], [0.3, 0.8]])
    h = 2 * np.pi / 6
    labels, per = cells.triangular_lattice_labels(6, 6, spacing=h)
    til = cells.periodic_tiling(labels, per)
    tau = cells.tensions_from_metric(til, _uniform(G))
    np.testing.assert_allclose(cells.cell_tension_metrics(til, tau), np.broadcast_to(G, (til.n_cells, 2, 2)),
                               rtol=1e-12)
    np.testing.assert_allclose(cells.cell_adjacency_metrics(til), np.broadcast_to(np.eye(2) / h**2, (til.n_cells, 2, 2)),
                               rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(cells.cell_label_density(til), 2 / (np.sqrt(3) * h**2), rtol=1e-12)


@pytest.mark.slow  # ~20 s (an isothermal solve and the lattice pull-back)
def test_coarse_grained_metric_and_density_converge_at_second_order():
    """Cells on a lattice regular in the isothermal frame of a smooth non-uniform ``g``: the
    coarse-grained ``g`` and ``n_ξ`` on the grid approach ``g`` and the lattice density at
    second order in the cell spacing."""
    L = 2 * np.pi

    def metric(xi):
        x, y = jnp.real(xi), jnp.imag(xi)
        return asj.metric_from_beltrami(0.3 * (0.8 + 0.2 * jnp.cos(x)) * jnp.exp(1j * y),
                                        jnp.exp(0.15 * jnp.sin(x) + 0.1 * jnp.cos(x + y)))

    grid = asj.PeriodicGrid(32, length=L)
    iso = asj.isothermal_coordinates(grid, metric(grid.xi)).map
    errs = []
    for nx in (16, 32):
        lab, per = cells.isothermal_lattice_labels(iso, nx, 2 * int(round(nx / np.sqrt(3))))
        til = cells.periodic_tiling(lab, per, embedding=iso)
        cf = cells.coarse_grain(til, cells.tensions_from_metric(til, metric), grid, n0=til.n_cells / L**2)
        errs.append((float(jnp.max(jnp.abs(cf.g - metric(grid.xi)))),
                     float(jnp.max(jnp.abs(cf.density - cells.lattice_density(iso))))))
    (g1, n1), (g2, n2) = errs
    assert g2 < 0.05 and n2 < 0.01, errs
    assert g1 / g2 > 3 and n1 / n2 > 3, errs  # 4 at second order


def _drifting_metric(xi, t=0.0):
    """A non-uniform metric (density gradient, |μ| rotating across the tissue) whose
    anisotropy grows with t."""
    x, y = jnp.real(xi), jnp.imag(xi)
    mu = (0.2 + 0.1 * t) * jnp.exp(1j * y) * jnp.ones_like(x)
    return asj.metric_from_beltrami(mu, jnp.exp(0.1 * jnp.sin(x)))


def test_tissue_from_metric_and_its_equilibrium_against_the_continuum():
    """The front door: ~100 cells from a non-uniform metric; their equilibrium, started from
    the continuum's, agrees with the continuum ``w`` at the labels to the discretisation error
    (second order in the cell spacing: 2.9e-3 of the period at 80 cells in the benchmark);
    ``plot_cells`` draws every interface at its length, coloured by its tension."""
    grid = asj.PeriodicGrid(16, length=2 * np.pi)
    tis = cells.Tissue.from_metric(grid, _drifting_metric, n_cells=100)
    assert 90 <= tis.n_cells <= 110
    assert float(jnp.mean(tis.density)) == pytest.approx(1.0, rel=1e-12)
    sol = cells.equilibrium(tis, bulk_modulus=2.0)
    assert bool(sol.converged) and float(sol.cells.force) <= 1e-9
    c = sol.centroids[:, 0] + 1j * sol.centroids[:, 1]
    w = sol.continuum.w.interpolate(tis.tiling.labels[:, 0] + 1j * tis.tiling.labels[:, 1])
    cc, wc = c - c.mean(), w - w.mean()
    rot = jnp.exp(1j * jnp.angle(jnp.sum(jnp.conj(cc) * wc)))
    err = float(jnp.max(jnp.abs(rot * cc - wc)) / jnp.abs(sol.continuum.w.periods[0]))
    assert 1e-5 < err < 3e-3, err  # the cells are not the continuum: a discretisation error, and a small one

    from activesolid_jax.plotting import _subplots, plot_cells

    fig, ax = _subplots()
    lc = plot_cells(ax, tis.tiling, sol.cells.vertices, sol.cells.box, tis.tensions)
    segs = np.asarray(lc.get_segments())
    ell = jnp.linalg.norm(cells.interface_vectors(tis.tiling, sol.cells.vertices, sol.cells.box), axis=-1)
    np.testing.assert_allclose(np.linalg.norm(segs[:, 1] - segs[:, 0], axis=-1), ell, rtol=1e-12)
    np.testing.assert_allclose(lc.get_array(), tis.tensions)


def test_cell_tracks_round_trip_through_read_tracks(tmp_path):
    """``write_tracks`` writes one track per cell that ``read_tracks`` gives back exactly, with
    the positions and times scaled."""
    rng = np.random.default_rng(0)
    T, C = 4, 7
    cen = rng.uniform(-3, 3, (T, C, 2))
    tr = cells.CellTrajectory(np.array([0.0, 0.5, 1.25, 2.0]), np.zeros((T, 2 * C, 2)), np.zeros((T, 2, 2)), cen,
                              np.zeros(T), np.zeros(T), np.ones(T), rng.uniform(0, 1, (C, 2)), "t_end")
    path = tmp_path / "cells.csv"
    cells.write_tracks(path, tr, length_scale=10.0, time_scale=2.0)
    tk = asj.read_tracks(path)
    ids, frames, pos, mask = tk.as_grid()
    np.testing.assert_array_equal(ids, np.arange(C))
    np.testing.assert_array_equal(frames, 2.0 * tr.times)
    assert mask.all()
    np.testing.assert_array_equal(pos, 10.0 * (cen[..., 0] + 1j * cen[..., 1]).T)
    with pytest.raises(ValueError, match="`length_scale` must be positive"):
        cells.write_tracks(path, tr, length_scale=0.0)


def test_cell_trajectory_saves_and_reloads_exactly_with_its_t1s(tmp_path):
    """``save_trajectory`` / ``load_trajectory``: every array, the T1 events and the last
    topology (here a flipped one) come back exactly; a file of another kind is refused."""
    til = cells.periodic_tiling(*cells.triangular_lattice_labels(4, 4))
    flipped, done = cells.flip_interfaces(til, [0], int(til.cell_vertices.shape[1]) + 2)
    rng = np.random.default_rng(1)
    T, C, V = 3, til.n_cells, til.n_vertices
    tr = cells.CellTrajectory(np.array([0.0, 0.5, 1.0]), rng.normal(size=(T, V, 2)), rng.normal(size=(T, 2, 2)),
                              rng.normal(size=(T, C, 2)), rng.normal(size=T), rng.uniform(size=T), rng.uniform(size=T),
                              np.asarray(til.labels), "t_end", (), np.array([0, 1, 1]),
                              tuple((0.5, pq, kl) for _, pq, kl in done), flipped)
    cells.save_trajectory(tmp_path / "c.npz", tr)
    back = cells.load_trajectory(tmp_path / "c.npz")
    for k in ("times", "vertices", "boxes", "centroids", "energy", "force", "shortest", "labels", "t1_count"):
        np.testing.assert_array_equal(getattr(back, k), getattr(tr, k))
    assert back.stop == "t_end" and back.t1_events == tr.t1_events and len(tr.t1_events) == 1
    for k in ("edges", "edge_cells", "cell_vertices", "cell_shift", "vertex_cells", "vertex_cell_shift"):
        np.testing.assert_array_equal(np.asarray(getattr(back.tiling, k)), np.asarray(getattr(flipped, k)))
    assert back.tiling.period == flipped.period and back.tiling.n_vertices == flipped.n_vertices
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(ValueError, match="not a saved cell trajectory"):
        cells.load_trajectory(tmp_path / "other.npz")
    # the tiling kind is written by the cell model; a file of 0.2 (no kind: periodic) still loads
    with np.load(tmp_path / "c.npz") as z:
        assert str(z["tiling_kind"]) == "periodic"
        old = {k: z[k] for k in z.files if k != "tiling_kind"}
    np.savez(tmp_path / "old.npz", **old)
    back = cells.load_trajectory(tmp_path / "old.npz")
    np.testing.assert_array_equal(np.asarray(back.tiling.edges), np.asarray(flipped.edges))
    np.savez(tmp_path / "odd.npz", **{**old, "tiling_kind": np.asarray("hexagonal")})
    with pytest.raises(ValueError, match="unknown tiling kind 'hexagonal'"):
        cells.load_trajectory(tmp_path / "odd.npz")
    # `activesolid plot` re-plots a cell run (it failed: "grid is not a file in the archive"), and
    # the figure's T1 axis counts in integers from 0, also when no T1 happened
    from activesolid_jax.cli import main
    from activesolid_jax.plotting import plot_cell_trajectory

    assert main(["plot", str(tmp_path / "c.npz"), "--out", str(tmp_path / "fig")]) == 0
    assert (tmp_path / "fig" / "c.png").stat().st_size > 0
    for counts in (tr.t1_count, np.zeros(3, int)):
        fig = plot_cell_trajectory(dataclasses.replace(tr, t1_count=counts), tmp_path / "t1.png")
        t1_axis = fig.axes[-1]
        ticks = [t for t in t1_axis.get_yticks() if t1_axis.get_ylim()[0] <= t <= t1_axis.get_ylim()[1]]
        assert t1_axis.get_ylim()[0] == 0 and ticks and all(float(t).is_integer() for t in ticks), ticks
        polys = fig.axes[0].collections[0]  # the cells as polygons, one per cell
        assert len(polys.get_paths()) == tr.tiling.n_cells


@pytest.mark.slow  # ~20 s alone (a continuum and a cell compile)
def test_simulate_interrupted_returns_the_states_saved_so_far():
    """Ctrl-C during ``cells.simulate`` (here raised by the drive at the third time) ends the run
    with ``stop = "interrupted"``, a warning, and the states saved before it."""
    grid = asj.PeriodicGrid(8, length=2 * np.pi)
    tis = cells.Tissue.from_metric(grid, _drifting_metric, n_cells=12)

    def drive(xi, t):
        if t > 0.15:
            raise KeyboardInterrupt
        return _drifting_metric(xi, t)

    with pytest.warns(UserWarning, match="interrupted; returning the 2 states"):
        tr = cells.simulate(tis, drive, [0.0, 0.1, 0.2, 0.3], bulk_modulus=2.0)
    assert tr.stop == "interrupted" and tr.times.tolist() == [0.0, 0.1]
    assert tr.centroids.shape == (2, tis.n_cells, 2) and np.all(tr.force <= 1e-9)


def test_metric_path_interpolates_saved_metrics_in_time():
    """``metric_path``: the saved metric at a saved time (spectral interpolation in ξ, exact on
    a trigonometric field), linear in between, and an error outside the saved times or for
    a mismatched shape."""
    grid = asj.PeriodicGrid(8, length=2 * np.pi)
    x = np.real(np.asarray(grid.xi))
    gs = np.stack([np.broadcast_to(np.eye(2), grid.shape + (2, 2)) * (1 + 0.2 * k * np.cos(x))[..., None, None]
                   for k in range(3)])
    path = cells.metric_path(grid, [0.0, 1.0, 3.0], gs)
    xi = jnp.asarray([0.3 + 1.1j, 2.0 + 0.4j])
    exact = lambda s: (1 + 0.2 * s * np.cos(np.real(np.asarray(xi))))  # noqa: E731
    np.testing.assert_allclose(np.asarray(path(xi, 1.0))[:, 0, 0], exact(1), rtol=1e-13)
    np.testing.assert_allclose(np.asarray(path(xi, 2.0))[:, 1, 1], exact(1.5), rtol=1e-13)
    np.testing.assert_allclose(np.asarray(path(xi, 2.0))[:, 0, 1], 0, atol=1e-15)
    with pytest.raises(ValueError, match="outside the saved times"):
        path(xi, 3.5)
    with pytest.raises(ValueError, match="must have shape"):
        cells.metric_path(grid, [0.0, 1.0], gs)


@pytest.mark.slow  # ~30 s
def test_simulate_with_a_fixed_topology_stops_when_a_t1_is_due():
    """With ``t1=False`` a quasi-static run stops with "T1 due" (and a warning) when an
    interface falls below the threshold; the states before it are force balanced, and the
    first is the front door's equilibrium."""
    grid = asj.PeriodicGrid(16, length=2 * np.pi)
    tis = cells.Tissue.from_metric(grid, _drifting_metric, n_cells=100)
    sol = cells.equilibrium(tis, bulk_modulus=2.0)
    with pytest.warns(UserWarning, match="T1 is due at t = 1"):
        tr = cells.simulate(tis, _drifting_metric, [0.0, 0.5, 1.0], bulk_modulus=2.0, t1_threshold=0.45, t1=False)
    assert tr.stop == "T1 due" and len(tr.t1_edges) >= 1
    np.testing.assert_array_equal(tr.times, [0.0, 0.5])
    assert tr.shortest[1] < tr.shortest[0]  # the interfaces shorten as the anisotropy grows
    np.testing.assert_allclose(tr.centroids[0], np.asarray(sol.centroids), atol=1e-9)
    assert np.all(tr.force <= 1e-9)


def test_tissue_front_door_refuses_bad_input_by_name():
    grid = asj.PeriodicGrid(8, length=2 * np.pi)
    with pytest.raises(ValueError, match="`n_cells` must be at least 12"):
        cells.Tissue.from_metric(grid, _drifting_metric, n_cells=2)
    with pytest.raises(TypeError, match="`n_cells` must be an integer"):
        cells.Tissue.from_metric(grid, _drifting_metric, n_cells=50.5)
    with pytest.raises(TypeError, match="`grid` must be a grid of the package"):
        cells.Tissue.from_metric(object(), _drifting_metric, n_cells=50)
    # a domain without a cell model is refused by name, before any solve
    with pytest.raises(ValueError, match=r"no tiling of a TubeGrid; it tiles DiskGrid \(disk\), PeriodicGrid \(periodic\)"):
        cells.Tissue.from_metric(asj.tube.TubeGrid(8, 16), _drifting_metric, n_cells=50)
    assert cells.cell_model(grid).name == "periodic" and cells.cell_model(asj.DiskGrid(6, 12)).name == "disk"
    assert cells.rim_from_options(grid, None) == ({}, None)
    bad = jnp.broadcast_to(jnp.array([[1.0, 2.0], [2.0, 1.0]]), (8, 8, 2, 2))  # not positive definite
    with pytest.raises(ValueError, match="g"):
        cells.Tissue.from_metric(grid, bad, n_cells=50)
    empty = cells.CellTrajectory(*(np.zeros((0,)) for _ in range(7)), np.zeros((0, 2)), "not converged")
    with pytest.raises(ValueError, match="no saved states"):
        cells.write_tracks("unused.csv", empty)


@pytest.mark.slow  # ~60 s (two preconditioner settings, each a solve and a gradient)
def test_the_preconditioned_newton_and_adjoint_solves_agree_with_plain_cg():
    """The two-level preconditioner (a trigonometric coarse space in the labels and the vertex
    Hessian's 2×2 blocks, module ``cells._precondition``) changes how fast CG converges, not
    the answer: the equilibrium and the implicit gradient with ``preconditioner_degree=3`` equal
    those of plain CG (degree 0) on a jittered 192-cell tiling with a free box and a
    non-uniform tension field."""
    til, per, rng, tau0, wts, n0 = _jittered_problem(12, 16, 0.2, 5, 1, 0.15)

    def solve(tau, degree):
        return cells.periodic_equilibrium(til, tau, n0=n0, bulk_modulus=2.0, preconditioner_degree=degree)

    def loss(tau, degree):
        eq = solve(tau, degree)
        c = cells.cell_centroids(til, eq.vertices, eq.box)
        return jnp.sum(wts * (c - c.mean(axis=0))) + jnp.sum(eq.box)

    plain, pre = solve(tau0, 0), solve(tau0, 3)
    assert bool(plain.converged) and bool(pre.converged)
    np.testing.assert_allclose(pre.box, plain.box, atol=1e-10)
    c0, c1 = (cells.cell_centroids(til, e.vertices, e.box) for e in (plain, pre))
    np.testing.assert_allclose(c1 - c1.mean(0), c0 - c0.mean(0), atol=1e-9)
    g0, g1 = (jax.grad(loss)(tau0, d) for d in (0, 3))
    np.testing.assert_allclose(g1, g0, rtol=1e-6, atol=1e-8 * float(jnp.max(jnp.abs(g0))))


def _edge_keys(til):
    return {(int(a), int(b), int(s0), int(s1)) for (a, b), (s0, s1) in
            zip(np.asarray(til.edge_cells), np.asarray(til.edge_cell_shift))}


def test_t1_flips_keep_a_closed_tiling_and_flip_back_exactly():
    """Every single interface flip (T1) of a jittered periodic tiling gives a closed tiling of the
    torus (each interface between two vertices, 3C interfaces, 2C vertices); the two cells that
    stop touching lose a corner and the two that start gain one; flipping the new interface
    restores the original triangulation."""
    flip_interfaces = cells.flip_interfaces
    labels, per = cells.triangular_lattice_labels(6, 8, jitter=0.2, seed=1)
    til = cells.periodic_tiling(labels, per)
    keys = _edge_keys(til)

    def corners(t):
        cv = np.asarray(t.cell_vertices)
        return np.array([len(dict.fromkeys(zip(cv[i], map(tuple, np.asarray(t.cell_shift)[i])))) for i in range(t.n_cells)])

    n0 = corners(til)
    for e in range(0, til.n_edges, 3):  # a third of them, every orientation
        new, flipped = flip_interfaces(til, [e])
        assert len(flipped) == 1 and new.n_edges == til.n_edges and new.n_vertices == til.n_vertices
        _, (p, q), (k, l) = flipped[0]
        dn = corners(new) - n0
        expect = np.zeros_like(dn)
        expect[[p, q]] -= 1
        expect[[k, l]] += 1
        np.testing.assert_array_equal(dn, expect)
        lo, hi = min(k, l), max(k, l)
        back = [i for i, key in enumerate(np.asarray(new.edge_cells)) if tuple(key) == (lo, hi)]
        restored = None
        for b in back:
            cand, fl = flip_interfaces(new, [b])
            if fl and _edge_keys(cand) == keys:
                restored = cand
        assert restored is not None, e
    # two interfaces of one vertex are not flipped in one call
    v = int(til.edges[0, 0])
    both = [i for i, (a, b) in enumerate(np.asarray(til.edges)) if v in (a, b)][:2]
    _, fl = flip_interfaces(til, both)
    assert len(fl) == 1


def test_each_flips_energy_change_is_the_tilings_with_its_two_vertices_relaxed():
    """The per-flip T1 rule (cells._t1): the per-cell parts of the energy sum to the energy; the
    local Newton over a flip's two vertices returns perturbed equilibrium vertices to where they
    were; and for flips with disjoint cells, each local energy change is exactly the whole
    tiling's energy change with those two vertices moved, and they add up."""
    from activesolid_jax._core.stress import resolve_eos
    from activesolid_jax.cells import _t1

    labels, per = cells.triangular_lattice_labels(6, 8, jitter=0.2, seed=1)
    til = cells.periodic_tiling(labels, per)
    tau = 1.0 + 0.3 * jnp.asarray(np.random.default_rng(2).random(til.n_edges))
    n0, core = til.n_cells / (per[0] * per[1]), 1e-3
    eos = resolve_eos(None, 2.0, 1.0)
    eq = cells.periodic_equilibrium(til, tau, n0=n0, bulk_modulus=2.0, edge_core=core)
    r, box = np.asarray(eq.vertices), eq.box
    parts = _t1.cell_energies(til, eq.vertices, box, tau, eos, n0, core)
    assert abs(float(jnp.sum(parts) - cells.energy(til, eq.vertices, box, tau, eos, n0, core))) < 1e-12 * float(eq.energy)
    ell = np.linalg.norm(np.asarray(cells.interface_vectors(til, eq.vertices, box)), axis=-1)
    used, batch, cl = set(), [], []
    for e in np.argsort(ell):
        cs = _t1.flip_cells(til, int(e))
        if used.isdisjoint(cs):
            used.update(cs)
            batch.append(int(e))
            cl.append(cs)
    batch, cl = batch[:4], np.array(cl[:4])
    pairs = np.asarray(til.edges)[batch]
    kick = r.copy()
    kick[pairs] += 0.02 * np.random.default_rng(3).standard_normal((len(batch), 2, 2))
    y, e_old, force = _t1.relax_pairs(til, (kick, box), (tau, eos, n0, core), (pairs, cl))
    np.testing.assert_allclose(y, r[pairs], atol=1e-10)
    assert np.all(force < 1e-10)
    # flip them, each pair placed across the old interface's midpoint along the p-q centroid line
    new, flipped = cells.flip_interfaces(til, batch)
    assert [f[0] for f in flipped] == batch
    d = np.asarray(cells.interface_vectors(til, eq.vertices, box))
    cen = np.asarray(cells.cell_centroids(til, eq.vertices, box))
    vc, vs = np.asarray(new.vertex_cells), np.asarray(new.vertex_cell_shift)
    r2 = r.copy()
    for (e, (p, q), _), (v0, v1) in zip(flipped, pairs):
        u = (cen[p] + np.asarray(box) @ vs[v0][list(vc[v0]).index(p)]) - (cen[q] + np.asarray(box) @ vs[v1][list(vc[v1]).index(q)])
        mid = r[v0] + 0.5 * d[e]
        r2[v0], r2[v1] = mid + 0.02 * u / np.linalg.norm(u), mid - 0.02 * u / np.linalg.norm(u)
    tau2 = 1.0 + 0.3 * jnp.asarray(np.random.default_rng(4).random(new.n_edges))  # the new interfaces' tensions
    E_old = float(cells.energy(til, eq.vertices, box, tau, eos, n0, core))
    # the new tiling's interfaces that also exist in the old one keep their tension
    key = {k: i for i, k in enumerate(zip(map(tuple, np.asarray(til.edge_cells)), map(tuple, np.asarray(til.edge_cell_shift))))}
    same = [(i, key[k]) for i, k in enumerate(zip(map(tuple, np.asarray(new.edge_cells)),
                                                  map(tuple, np.asarray(new.edge_cell_shift)))) if k in key]
    tau2 = tau2.at[jnp.array([a for a, _ in same])].set(tau[jnp.array([b for _, b in same])])
    assert len(same) == til.n_edges - len(batch)
    y2, e_new, _ = _t1.relax_pairs(new, (r2, box), (tau2, eos, n0, core), (pairs, cl))
    total = 0.0
    for i in range(len(batch)):
        one, _ = cells.flip_interfaces(til, [batch[i]])
        ri = r.copy()
        ri[pairs[i]] = y2[i]
        key1 = {k: j for j, k in enumerate(zip(map(tuple, np.asarray(new.edge_cells)), map(tuple, np.asarray(new.edge_cell_shift))))}
        t1 = jnp.asarray([tau2[key1[k]] if k in key1 else tau[key[k]] for k in
                          zip(map(tuple, np.asarray(one.edge_cells)), map(tuple, np.asarray(one.edge_cell_shift)))])
        dE = float(cells.energy(one, jnp.asarray(ri), box, t1, eos, n0, core)) - E_old
        assert abs(dE - (e_new[i] - e_old[i])) < 1e-11 * E_old, (i, dE, e_new[i] - e_old[i])
        total += dE
    rall = r.copy()
    rall[pairs] = y2
    dE_all = float(cells.energy(new, jnp.asarray(rall), box, tau2, eos, n0, core)) - E_old
    assert abs(dE_all - total) < 1e-11 * E_old


@pytest.mark.slow  # ~40-70 s (a 21-step quasi-static run with T1s)
def test_quasi_static_run_passes_through_t1s_with_force_balance_throughout():
    """A growing anisotropy (|μ| 0.2 → 0.7, rotating across the tissue) on ~100 cells: the
    interfaces it shortens go through T1s (the cells reorganise; 170 T1s measured with this
    setting under the batch rule of session 14, fewer under the per-flip rule), every saved state is force balanced with a closed tiling, and the cell centroids
    move continuously: no jump across saved times of a cell spacing or more (a cell put in the
    wrong periodic image by a flip would jump by a period, ~10 spacings; the largest step
    measured is 0.33, or 0.55 spacings, where the tissue shears fastest); and the tissue's
    shape follows the continuum equilibrium of the same metric through the T1s."""
    grid = asj.PeriodicGrid(32, length=2 * np.pi)  # the continuum at t = 1: estimate 8.5e-5 (3.5e-3 on 16²)

    def g(xi, t=0.0):
        x, y = jnp.real(xi), jnp.imag(xi)
        return asj.metric_from_beltrami((0.2 + 0.5 * t) * jnp.exp(1j * y) * jnp.ones_like(x), jnp.exp(0.1 * jnp.sin(x)))

    tis = cells.Tissue.from_metric(grid, g, n_cells=100)
    tr = cells.simulate(tis, g, np.linspace(0, 1, 21), bulk_modulus=2.0, t1_threshold=0.2)
    assert tr.stop == "t_end" and tr.times.size == 21
    assert tr.t1_count[0] == 0 and tr.t1_count[-1] >= 20 and np.all(np.diff(tr.t1_count) >= 0)
    assert len(tr.t1_events) == tr.t1_count[-1]
    assert np.all(tr.force <= 1e-9)
    assert tr.tiling.n_edges == 3 * tis.n_cells and tr.tiling.n_vertices == 2 * tis.n_cells
    for t, (p, q), (k, l) in tr.t1_events:
        assert len({p, q, k, l}) == 4 and 0.0 < t <= 1.0
    spacing = 2 * np.pi / np.sqrt(tis.n_cells)
    assert np.max(np.linalg.norm(np.diff(tr.centroids, axis=0), axis=-1)) < spacing
    # through the T1s the tissue's shape follows the continuum of the same g(t): the aspect
    # ratio of the periods goes from 1.008 to 0.67 and agrees within 1% (measured 2.0e-3 at t = 1)
    sol = asj.equilibrium(grid, g(grid.xi, 1.0), density=tis.density, bulk_modulus=2.0)
    P1, P2 = (complex(p) for p in sol.w.periods)
    B = tr.boxes[-1]
    aspect_cells = np.linalg.norm(B[:, 1]) / np.linalg.norm(B[:, 0])
    assert abs(aspect_cells / (abs(P2) / abs(P1)) - 1) < 1e-2
    assert abs(P2) / abs(P1) < 0.7


_FUZZ_TILING = {}


def _fuzz_tiling():
    if not _FUZZ_TILING:
        labels, per = cells.triangular_lattice_labels(6, 8, jitter=0.15, seed=7)
        _FUZZ_TILING["t"] = (cells.periodic_tiling(labels, per), per)
    return _FUZZ_TILING["t"]


from hypothesis import HealthCheck, given, settings, strategies as st  # noqa: E402


@settings(max_examples=6, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.floats(1.0, 3.0), st.floats(0.0, 2 * np.pi), st.floats(0.0, 2 * np.pi)),
                min_size=2, max_size=3),
       st.floats(0.0, 0.4), st.floats(1.0, 4.0))
def test_fuzz_cell_equilibrium_of_random_smooth_tension_fields(waves, amplitude, bulk):
    """Random smooth tension fields with real structure (2–3 plane waves of 1–3 oscillations
    across the tissue in log τ, amplitude ≤ 0.4: tensions varying 2.2-fold) and a random bulk modulus, on a jittered
    48-cell tiling with a free box: the equilibrium converges, its forces balance, its cells
    keep positive areas, and Batchelor's total stress vanishes (the free box's condition)."""
    til, per = _fuzz_tiling()
    mid = np.asarray(til.label_midpoints())
    logt = sum(np.cos(k * (np.cos(d) * mid[:, 0] / per[0] + np.sin(d) * mid[:, 1] / per[1]) * 2 * np.pi + ph)
               for k, d, ph in waves)
    logt = amplitude * logt / max(np.max(np.abs(logt)), 1e-12)
    tau = jnp.asarray(np.exp(logt))
    n0 = til.n_cells / (per[0] * per[1])
    eq = cells.periodic_equilibrium(til, tau, n0=n0, bulk_modulus=bulk, throw=False)
    assert bool(eq.converged), (waves, amplitude, bulk, float(eq.force))
    assert float(eq.force) <= 1e-9
    assert bool(jnp.all(cells.cell_areas(til, eq.vertices, eq.box) > 0))
    sig = cells.batchelor_stress(til, eq.vertices, eq.box, tau, asj.LinearEOS(bulk), n0)
    np.testing.assert_allclose(sig, 0, atol=1e-9 * float(jnp.mean(tau)) * til.n_cells / float(jnp.linalg.det(eq.box)))
