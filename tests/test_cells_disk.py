"""Cells on the disk (activesolid_jax.cells with a DiskGrid): the bounded tiling, its
equilibrium with a free and a clamped rim against the continuum, the implicit gradient, and
bad input."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import activesolid_jax as asj
from activesolid_jax import cells
from activesolid_jax.disk import DiskGrid


def _metric(xi):
    """A conformal factor and a shear that vary across the disk (curvature, a density gradient)."""
    x, y = jnp.real(xi), jnp.imag(xi)
    return asj.metric_from_beltrami(0.15 * jnp.exp(0.5j * y), jnp.exp(0.2 * x + 0.1 * jnp.sin(2 * y)))


@pytest.fixture(scope="module")
def grid():
    return DiskGrid(12, 24)


@pytest.fixture(scope="module")
def tissue(grid):
    return cells.Tissue.from_metric(grid, _metric, n_cells=60)


def _used_edges(til):
    """How many cell polygons use each interface (each side of a corner ring)."""
    key = {frozenset(map(int, e)): k for k, e in enumerate(np.asarray(til.edges))}
    count = np.zeros(til.n_edges, int)
    cells_of = [[] for _ in range(til.n_edges)]
    for i, row in enumerate(np.asarray(til.cell_vertices)):
        corners = [int(row[0])] + [int(v) for v in row[1:] if v != row[0]]
        for a, b in zip(corners, corners[1:] + corners[:1]):
            k = key[frozenset((a, b))]
            count[k] += 1
            cells_of[k].append(i)
    return count, cells_of


def test_the_disk_tiling_is_a_closed_cell_complex(tissue):
    til = tissue.tiling
    C, B, T = til.n_cells, til.n_rim, til.n_triangles
    assert T == 2 * C - B - 2 and til.n_vertices == T + B  # a triangulated disk (Euler)
    count, cells_of = _used_edges(til)
    ec = np.asarray(til.edge_cells)
    n_in = til.interior_edges()
    assert np.all(count[:n_in] == 2) and np.all(count[n_in:] == 1)  # the rim edges face the exterior
    assert np.all(ec[n_in:, 1] == -1) and set(ec[n_in:, 0]) == set(np.asarray(til.ring).tolist())
    for k in range(til.n_edges):  # each interface separates the cells whose polygons use it
        assert set(cells_of[k]) == set(int(c) for c in ec[k] if c >= 0)
    # the layout at the labels has every cell counter-clockwise, and fills the inscribed polygon
    A = cells.cell_areas(til, til.vertex_labels(), jnp.eye(2))
    assert bool(jnp.all(A > 0))
    th = np.sort(np.asarray(til.rim_theta))
    inscribed = 0.5 * np.sum(np.sin(np.diff(np.concatenate([th, th[:1] + 2 * np.pi]))))
    np.testing.assert_allclose(float(jnp.sum(A)), inscribed, rtol=1e-12)
    assert float(np.mean(np.asarray(tissue.density))) == pytest.approx(1.0, rel=0.1)


@pytest.mark.parametrize("rim", ["clamped", pytest.param("free", marks=pytest.mark.slow)])
def test_disk_cells_follow_the_continuum(tissue, rim):
    """60 cells: the centroids lie within 4% of the diameter of the continuum map at their
    labels (measured 0.70% clamped and 0.80% free at 99 cells, falling with N: the slow test and
    benchmarks/bench_cells_disk.py); a clamped rim stays where it was put."""
    eq = cells.equilibrium(tissue, bulk_modulus=2.0, rim=rim)
    assert bool(eq.converged) and float(eq.cells.force) < 1e-9
    lab = np.asarray(tissue.tiling.labels)
    w = np.asarray(eq.continuum.w.interpolate(jnp.asarray(lab[:, 0] + 1j * lab[:, 1])))
    w = np.stack([w.real, w.imag], -1)
    c = np.asarray(eq.centroids)
    if rim == "free":
        c = _rigid_align(c, w)
    else:
        T = tissue.tiling.n_triangles
        rim_w = eq.continuum.w.grid.interpolate_boundary(eq.continuum.w.boundary(), tissue.tiling.rim_theta)
        np.testing.assert_allclose(np.asarray(eq.cells.vertices[T:, 0] + 1j * eq.cells.vertices[T:, 1]),
                                   np.asarray(rim_w), atol=1e-13)
    outline = np.asarray(eq.continuum.w.boundary_curve(256))
    diam = np.max(np.abs(outline[:, None] - outline[None, :]))
    assert np.max(np.linalg.norm(c - w, axis=1)) < 0.04 * diam
    # the tiling plots like a periodic one (every interface and rim edge a segment)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from activesolid_jax.plotting import plot_cells

    fig, ax = plt.subplots()
    lc = plot_cells(ax, eq.tiling, eq.cells.vertices, eq.cells.box, tissue.tensions)
    assert len(lc.get_segments()) == tissue.tiling.n_edges
    plt.close(fig)


def _rigid_align(a, b):
    ac, bc = a - a.mean(0), b - b.mean(0)
    U, _, Vt = np.linalg.svd(ac.T @ bc)
    return ac @ (U @ Vt) + b.mean(0)


def _smooth_part(lab, err, degree=6):
    """The per-cell errors' least-squares fit by polynomials of degree 6 in the labels (the
    part a continuum describes; benchmarks/bench_cells_disk.py)."""
    X = np.stack([lab[:, 0] ** i * lab[:, 1] ** j for i in range(degree + 1) for j in range(degree + 1 - i)], 1)
    return X @ np.linalg.lstsq(X, err, rcond=None)[0]


@pytest.mark.slow  # ~70 s: four tilings and solves
@pytest.mark.parametrize("rim, least_order, least_smooth", [("clamped", 1.5, 2.0), ("free", 1.5, 2.0)])
def test_disk_cells_converge_to_the_continuum(rim, least_order, least_smooth):
    """From ~100 to ~400 cells the RMS centroid error falls with the spacing, and its smooth
    part (what a continuum describes) at second order. Measured orders here: RMS 2.17 (clamped) and 1.96
    (free); smooth part 2.75 and 2.48. From 1600 cells on the RMS falls at first order. The rest is each cell's own offset, from the irregular label areas of the rows
    next to the rim (first order; benchmarks/RESULTS.md, "Cells on the disk at second order")."""
    grid = DiskGrid(16, 32)
    errs, smooth, ns = [], [], []
    for n in (100, 400):
        tis = cells.Tissue.from_metric(grid, _metric, n_cells=n)
        eq = cells.equilibrium(tis, bulk_modulus=2.0, rim=rim)
        lab = np.asarray(tis.tiling.labels)
        w = np.asarray(eq.continuum.w.interpolate(jnp.asarray(lab[:, 0] + 1j * lab[:, 1])))
        w = np.stack([w.real, w.imag], -1)
        c = np.asarray(eq.centroids)
        c = _rigid_align(c, w) if rim == "free" else c
        errs.append(np.sqrt(np.mean(np.sum((c - w) ** 2, axis=1))))
        smooth.append(np.sqrt(np.mean(np.sum(_smooth_part(lab, c - w) ** 2, axis=1))))
        ns.append(tis.n_cells)
    h = 0.5 * np.log(ns[1] / ns[0])
    order, order_smooth = np.log(errs[0] / errs[1]) / h, np.log(smooth[0] / smooth[1]) / h
    assert order > least_order and order_smooth > least_smooth, (errs, smooth, ns)


@pytest.mark.slow  # ~30 s (the implicit adjoint through the Newton root)
def test_disk_equilibrium_gradient_matches_finite_differences(grid):
    """d(Σ centroid·v)/d(tension scale) by the implicit adjoint, against central
    differences, on a free and a clamped rim, and d/dK of a free rim's bending stiffness."""
    tis = cells.Tissue.from_metric(grid, _metric, n_cells=30)
    til = tis.tiling
    eq0 = cells.equilibrium(tis, bulk_modulus=2.0, rim="clamped")
    r0 = eq0.cells.vertices
    v = jnp.asarray(np.random.default_rng(1).standard_normal((til.n_cells, 2)))
    bump = jnp.asarray(np.random.default_rng(2).uniform(0.5, 1.5, til.n_edges))
    for rim in ("clamped", "free"):
        def loss(s):
            eq = cells.disk_cell_equilibrium(til, tis.tensions * (1 + s * bump), n0=tis.n0, initial=r0, rim=rim,
                                             bulk_modulus=2.0, force_tol=1e-8, throw=False)
            c = cells.cell_centroids(til, eq.vertices, eq.box)
            c = c - jnp.mean(c, axis=0)
            return jnp.sum(c * v)

        h = 1e-5
        fd = (loss(h) - loss(-h)) / (2 * h)
        ad = jax.grad(loss)(0.0)
        np.testing.assert_allclose(float(ad), float(fd), rtol=1e-5, atol=1e-8)

    def loss_k(s):  # in the free rim's bending stiffness K (one value per rim vertex)
        K = 0.1 * (1 + s * jnp.linspace(0.5, 1.5, til.n_rim))
        eq = cells.disk_cell_equilibrium(til, tis.tensions, n0=tis.n0, initial=r0, rim="free", bending=K,
                                         bulk_modulus=2.0, force_tol=1e-8, throw=False)
        c = cells.cell_centroids(til, eq.vertices, eq.box)
        return jnp.sum((c - jnp.mean(c, axis=0)) * v)

    h = 1e-5
    np.testing.assert_allclose(float(jax.grad(loss_k)(0.0)), float((loss_k(h) - loss_k(-h)) / (2 * h)),
                               rtol=1e-5, atol=1e-8)


def test_disk_cells_bad_input(grid, tissue):
    with pytest.raises(ValueError, match="`labels` must lie inside the unit disk"):
        cells.disk_tiling(np.array([[0.0, 0.0], [0.5, 0.0], [0.0, 1.2]]), [0, 1, 2])
    with pytest.raises(ValueError, match="`ring` is not counter-clockwise"):
        cells.disk_tiling(np.array([[0.5, 0.0], [0.0, 0.5], [-0.5, 0.0], [0.0, -0.5], [0.0, 0.0]]), [3, 2, 1, 0])
    with pytest.raises(ValueError, match="`ring` must list"):
        cells.disk_tiling(np.array([[0.5, 0.0], [0.0, 0.5], [-0.5, 0.0]]), [0, 1, 1])
    til = tissue.tiling
    r0 = jnp.zeros((til.n_vertices, 2))
    with pytest.raises(Exception, match="`tensions` must be positive"):
        cells.disk_cell_equilibrium(til, -tissue.tensions, n0=tissue.n0, initial=r0, bulk_modulus=2.0)
    with pytest.raises(ValueError, match="`initial` folds"):
        cells.disk_cell_equilibrium(til, tissue.tensions, n0=tissue.n0, initial=r0, bulk_modulus=2.0)
    with pytest.raises(ValueError, match="`rim` must be 'free' or 'clamped'"):
        cells.equilibrium(tissue, bulk_modulus=2.0, rim="hinged")
    with pytest.raises(ValueError, match="`rim_position` must be"):
        cells.equilibrium(tissue, bulk_modulus=2.0, rim="clamped", rim_position=jnp.zeros(5, complex))
    with pytest.raises(ValueError, match="`rim_tension` must be positive"):
        cells.Tissue.from_metric(grid, _metric, n_cells=60, rim_tension=-1.0)
    with pytest.raises(ValueError, match="`rim_tension` applies"):
        cells.Tissue.from_metric(asj.PeriodicGrid(8), jnp.broadcast_to(jnp.eye(2), (8, 8, 2, 2)), n_cells=12,
                                 rim_tension=1.0)
    with pytest.raises(ValueError, match="`rim` must be 'free' or 'clamped'"):
        cells.simulate(tissue, lambda xi, t: _metric(xi), [0.0, 1.0], rim="hinged")


@pytest.mark.slow  # ~70 s: two runs of six steps with T1s
@pytest.mark.parametrize("rim, bound", [("clamped", 0.04), ("free", 0.08)])
def test_disk_cells_run_through_t1s_and_follow_the_continuum(tmp_path, rim, bound):
    """60 cells under a growing shear (|μ| from 0.1 to 0.5): the run reaches the end with T1s
    (measured 14 clamped, 58 free under the batch rule), and the centroids at t = 1 lie within `bound` of the
    diameter of the continuum equilibrium of g(1) (measured 1.8% and 4.8%); the trajectory,
    with its disk tiling, reloads exactly."""
    from activesolid_jax.cells._disk_model import _reference_rim

    grid = DiskGrid(12, 24)

    def g(xi, t):
        x = jnp.real(xi)
        return asj.metric_from_beltrami((0.1 + 0.4 * t) * (1 + 0.2 * x) + 0j, jnp.exp(0.1 * x))

    tis = cells.Tissue.from_metric(grid, lambda xi: g(xi, 0.0), n_cells=60)
    tr = cells.simulate(tis, g, np.linspace(0, 1, 6), bulk_modulus=2.0, rim=rim)
    assert tr.stop == "t_end" and tr.t1_count[-1] > 0 and np.all(tr.force < 1e-9)
    tis1 = tis.with_metric(lambda xi: g(xi, 1.0))
    bc = (asj.disk.Free(line_tension=jnp.asarray(cells.rim_line_tension(tis1))) if rim == "free"
          else asj.disk.Clamped(position=_reference_rim(tis)))
    cont = asj.equilibrium(grid, tis1.metric, density=tis.density, bulk_modulus=2.0, options=asj.DiskOptions(boundary=bc))
    lab = np.asarray(tis.tiling.labels)
    w = np.asarray(cont.w.interpolate(jnp.asarray(lab[:, 0] + 1j * lab[:, 1])))
    w = np.stack([w.real, w.imag], -1)
    c = tr.centroids[-1]
    c = _rigid_align(c, w) if rim == "free" else c
    outline = np.asarray(cont.w.boundary_curve(256))
    diam = np.max(np.abs(outline[:, None] - outline[None, :]))
    assert np.max(np.linalg.norm(c - w, axis=1)) < bound * diam
    cells.save_trajectory(tmp_path / "run.npz", tr)
    back = cells.load_trajectory(tmp_path / "run.npz")
    assert isinstance(back.tiling, cells.DiskTiling) and back.t1_events == tr.t1_events
    np.testing.assert_array_equal(back.vertices, tr.vertices)
    np.testing.assert_array_equal(np.asarray(back.tiling.cell_vertices), np.asarray(tr.tiling.cell_vertices))


def test_the_rim_bending_energy_of_a_regular_polygon_converges_at_second_order():
    """The cells' rim bending energy (rim_bending_energy) of a regular B-gon of radius R is the
    continuum cable's ∮ ½Kκ² ds = πK/R up to O(B⁻²) (the leading term (5/6)(π/B)²), and its
    gradient is the central difference."""
    from activesolid_jax.cells._disk import rim_bending_energy

    K, R = 0.3, 0.7
    errs = []
    for B in (16, 32, 64, 128):
        th = 2 * np.pi * np.arange(B) / B
        rim = jnp.asarray(R * np.stack([np.cos(th), np.sin(th)], -1))
        e = float(rim_bending_energy(rim, jnp.full(B, K))) / (np.pi * K / R) - 1
        np.testing.assert_allclose(e, (5 / 6) * (np.pi / B) ** 2, rtol=0.05)
        errs.append(e)
    assert all(np.log2(a / b) > 1.95 for a, b in zip(errs, errs[1:])), errs
    rng = np.random.default_rng(0)
    rim = rim + 0.002 * rng.standard_normal(rim.shape)
    Kv = jnp.asarray(rng.uniform(0.1, 0.5, 128))
    d = jnp.asarray(rng.standard_normal(rim.shape))
    h = 1e-6
    fd = (rim_bending_energy(rim + h * d, Kv) - rim_bending_energy(rim - h * d, Kv)) / (2 * h)
    ad = jnp.sum(jax.grad(rim_bending_energy)(rim, Kv) * d)
    np.testing.assert_allclose(float(ad), float(fd), rtol=1e-6)


def _rim_area(z):
    return 0.5 * float(np.sum(z.real * np.roll(z.imag, -1) - np.roll(z.real, -1) * z.imag))


def _bending_areas(tissue, K, start):
    eq = cells.equilibrium(tissue, bulk_modulus=2.0, rim=asj.Free(bending=K), start=start)
    assert bool(eq.converged)
    rv = np.asarray(eq.cells.vertices)[eq.tiling.n_triangles:]
    cont = None if eq.continuum is None else _rim_area(np.asarray(eq.continuum.w.boundary_curve(512)))
    return _rim_area(rv[:, 0] + 1j * rv[:, 1]), cont


def test_a_bending_rim_on_the_cells(tissue):
    """``cells.equilibrium(rim=asj.Free(bending=K))`` puts the discrete ∮ ½Kκ² ds on the rim
    vertices: a bending cable lowers a convex rim's effective line tension (Γ - K/(2R²) on a
    circle), so the tissue grows (measured at 60 cells, K = 0.3: +9.6%). ``asj.Free(line_tension=Γ)``
    is the continuum's cable Γ (the rim edges pull with τ_m/2 + Γ); bad rim data name the argument
    before any solve."""
    from activesolid_jax.cells._disk_model import DISK_CELLS

    # the same condition means the same cable on the cells: rim edges of tension τ_m/2 + Γ
    for gam in (0.0, 0.05, lambda th: 0.05 + 0.02 * np.cos(th)):
        tis = DISK_CELLS.resolve_rim("test", tissue, asj.Free(line_tension=gam), None)[1]
        want = gam(np.asarray(tissue.grid.theta)) if callable(gam) else gam
        np.testing.assert_allclose(cells.rim_line_tension(tis), want, atol=2e-3 if callable(gam) else 1e-12)
    # a continuum run's free rim, its cable and bending, is the cells' rim (cells.rim_from_options)
    run_rim = asj.Free(line_tension=0.1, bending=0.01)
    assert cells.rim_from_options(tissue.grid, asj.DiskOptions(boundary=run_rim)) == ({"rim": run_rim}, None)
    bare = _bending_areas(tissue, 1e-12, "reference")[0]  # the program of K = 0.3 (one compile)
    grow = _bending_areas(tissue, 0.3, "reference")[0] / bare - 1
    assert 0.05 < grow < 0.2, grow
    for rim, match in [(asj.Free(bending=-1.0), "`rim.bending` must be finite and ≥ 0"),
                       (asj.Free(line_tension=-0.1), "`rim.line_tension` must be finite and ≥ 0"),
                       (asj.Free(bending=jnp.ones(5)), "`rim.bending` must be a number, one value per rim node"),
                       (asj.Traction(jnp.zeros(24, complex)), "Traction has no cell counterpart")]:
        with pytest.raises(ValueError, match=match):
            cells.equilibrium(tissue, bulk_modulus=2.0, rim=rim)
    with pytest.raises(ValueError, match="a rim condition carries its own"):
        cells.equilibrium(tissue, bulk_modulus=2.0, rim=asj.Clamped(jnp.exp(1j * tissue.grid.theta)),
                          rim_position=jnp.exp(1j * tissue.grid.theta))
    with pytest.raises(TypeError, match="`rim` must be 'free', 'clamped' or a rim condition"):
        cells.equilibrium(tissue, bulk_modulus=2.0, rim=3.0)


@pytest.mark.slow  # ~60 s: the continuum with and without bending (two compiles)
def test_a_bending_rim_on_the_cells_matches_the_continuums(tissue):
    """The same bending cable on the cells' rim and on the continuum's (the matching solve
    ``Free(line_tension=Γ_cells, bending=K)``) enlarges the tissue alike. Measured at 60 cells,
    K = 0.3: the enclosed area grows by 9.58% (cells) and 9.54% (continuum)."""
    (c0, w0), (c1, w1) = _bending_areas(tissue, 0.0, "continuum"), _bending_areas(tissue, 0.3, "continuum")
    grow_cells, grow_cont = c1 / c0 - 1, w1 / w0 - 1
    assert grow_cells > 0.05 and grow_cont > 0.05, (grow_cells, grow_cont)
    np.testing.assert_allclose(grow_cells, grow_cont, rtol=0.02)
