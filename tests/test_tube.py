"""The tube domain against closed forms and manufactured solutions, with convergence tables:
the grid's operators; the canonical isothermal map (uniform anisotropic metric, an axial 1-D
ODE, a conformal annulus metric, a non-separable manufactured map); the force balance with
free, loaded, clamped and mixed rims (homogeneous closed forms, an independent 1-D force
balance, the energy-descent fallback, both backends); the linear theory and the flow form;
FD-checked gradients; dynamics with T1s, a design and a track-inference twin on a
cylindrical pull-back; the plots. The long ones are `slow`."""

import jax
import jax.numpy as jnp
import time

import numpy as np
import pytest

import activesolid_jax as asj
from activesolid_jax import tube
from activesolid_jax.tube import TubeGrid

C, H = 3.0, 2.0
K = 2 * np.pi / C


def _modulus(grid, sol):
    return float(grid.aspect_ratio(sol.map.outline()))


def test_grid_operators_converge_spectrally():
    errs = []
    for n in (8, 12, 16):
        G = TubeGrid(n, 2 * n, C, H)
        x, y = G.xi.real, G.xi.imag
        f = jnp.sin(K * x) * jnp.exp(0.5 * y) + jnp.cos(2 * K * x + y)
        fx = K * jnp.cos(K * x) * jnp.exp(0.5 * y) - 2 * K * jnp.sin(2 * K * x + y)
        fy = 0.5 * jnp.sin(K * x) * jnp.exp(0.5 * y) - jnp.sin(2 * K * x + y)
        lap = (0.25 - K**2) * jnp.sin(K * x) * jnp.exp(0.5 * y) - (4 * K**2 + 1) * jnp.cos(2 * K * x + y)
        pts = jnp.array([0.3 + 0.7j, 2.9 + 1.99j, 1.1 + 0.0j])
        fe = jnp.sin(K * pts.real) * jnp.exp(0.5 * pts.imag) + jnp.cos(2 * K * pts.real + pts.imag)
        errs.append(max(float(jnp.max(jnp.abs(G.partial(f, 0) - fx))), float(jnp.max(jnp.abs(G.partial(f, 1) - fy))),
                        float(jnp.max(jnp.abs(G.laplacian(f) - lap))) / 10,
                        abs(float(G.integrate(jnp.exp(0.5 * y))) - C * (np.exp(1.0) - 1) / 0.5),
                        float(jnp.max(jnp.abs(G.interpolate(f, pts) - fe)))))
    assert errs[0] > 1e4 * errs[-1] and errs[-1] < 1e-11, errs
    G = TubeGrid(8, 16, C, H)
    m = G.map(G.xi + 0.1 * jnp.sin(K * G.xi.real) * G.xi.imag)
    assert abs(complex(m.period) - C) < 1e-13  # the period fitted from the nodes
    assert G.contains(jnp.array([0.5 + 1.0j, 7.0 + 2.5j])).tolist() == [True, False]
    assert len(G.rim_lines(m)) == 2 and m.cylinder().shape == G.shape + (3,)


def test_uniform_anisotropic_metric_is_an_affine_map_with_the_sheared_modulus():
    """Constant g: z = R ξ with R the upper-triangular factor of g (RᵀR = g), which keeps the
    rims straight; the modulus √det g H / (g11 C) changes with the shear."""
    G = TubeGrid(8, 16, C, H)
    g0 = np.array([[1.3, 0.4], [0.4, 0.8]])
    sol = asj.isothermal_coordinates(G, jnp.broadcast_to(jnp.asarray(g0), G.shape + (2, 2)))
    f11 = np.sqrt(g0[0, 0])
    f12, f22 = g0[0, 1] / f11, np.sqrt(np.linalg.det(g0) / g0[0, 0])
    xi = G.xi
    assert float(jnp.max(jnp.abs(sol.values - (f11 * xi.real + f12 * xi.imag + 1j * f22 * xi.imag)))) < 1e-12
    assert abs(_modulus(G, sol) - np.sqrt(np.linalg.det(g0)) * H / (g0[0, 0] * C)) < 1e-13
    assert bool(sol.converged) and float(sol.resolution) < 1e-10


def test_axial_metric_modulus_is_the_integral_of_the_1d_ode():
    """g = diag(a(ξ2)², b(ξ2)²): Im z solves (a/b · V')' = 0, so the modulus is ∫ b/a dξ2 / C."""
    xg, wg = np.polynomial.legendre.leggauss(200)
    s = H * (xg + 1) / 2
    exact = np.sum(wg * (1.2 + 0.2 * np.cos(2.3 * s)) / (1 + 0.3 * np.sin(1.7 * s))) * H / 2 / C
    errs = []
    for n in (8, 12, 16, 24):
        G = TubeGrid(n, 16, C, H)
        y = G.xi.imag
        g = jnp.zeros(G.shape + (2, 2)).at[..., 0, 0].set((1 + 0.3 * jnp.sin(1.7 * y)) ** 2)
        g = g.at[..., 1, 1].set((1.2 + 0.2 * jnp.cos(2.3 * y)) ** 2)
        errs.append(abs(_modulus(G, asj.isothermal_coordinates(G, g)) - exact))
    assert errs[-1] < 1e-13 and errs[0] > 1e5 * errs[2], errs


def test_conformal_annulus_metric_is_mapped_to_a_tube_by_the_logarithm():
    """The metric of a planar annulus ζ = e^{k(ξ2 - iξ1)} (any conformal factor λ(ξ)² I, here
    with a non-axisymmetric bump too) is conformally flat: the isothermal tube is ξ itself,
    log ζ up to scale, with modulus H / C."""
    G = TubeGrid(16, 32, C, H)
    x, y = G.xi.real, G.xi.imag
    lam = K * jnp.exp(K * y) * jnp.exp(0.1 * jnp.cos(K * x) * jnp.sin(np.pi * y / H))
    sol = asj.isothermal_coordinates(G, lam[..., None, None] ** 2 * jnp.eye(2))
    rims = lam[jnp.array([0, -1])]
    scale = float(jnp.mean(jnp.sum(rims, axis=1) * C / G.n_theta)) / C
    assert float(jnp.max(jnp.abs(sol.values - scale * G.xi))) < 1e-12 * scale
    assert abs(_modulus(G, sol) - H / C) < 1e-14


def _manufactured(G, eps=0.15):
    """A non-separable map Z onto the straight tube (Im Z = 0 and H on the rims) and the
    metric λ² DZᵀDZ, with DZ analytic (not the grid's derivatives)."""
    x, y = G.xi.real, G.xi.imag

    def zf(v):
        x_, y_ = v
        p = eps * (jnp.sin(K * x_ + 0.7 * y_) + 0.5 * jnp.cos(2 * K * x_) * y_)
        q = eps * jnp.sin(np.pi * y_ / H) * (jnp.cos(K * x_) + 0.4 * jnp.sin(2 * K * x_ - y_))
        return jnp.array([x_ + p, y_ + q])

    pts = jnp.stack([x.ravel(), y.ravel()], -1)
    Z = jax.vmap(zf)(pts).reshape(G.shape + (2,))
    J = jax.vmap(jax.jacfwd(zf))(pts).reshape(G.shape + (2, 2))
    lam = jnp.exp(0.2 * jnp.cos(K * x) * jnp.sin(y))
    return Z[..., 0] + 1j * Z[..., 1], lam[..., None, None] ** 2 * asj.pullback(J)


@pytest.mark.slow
def test_manufactured_non_separable_map_converges_spectrally():
    errs = []
    for n in (8, 12, 16, 32):
        G = TubeGrid(n, 2 * n, C, H)
        Z, g = _manufactured(G)
        sol = asj.isothermal_coordinates(G, g, throw=False)
        assert bool(sol.converged)
        L = float(jnp.mean(jnp.sum(jnp.sqrt(g[jnp.array([0, -1]), :, 0, 0]), axis=1) * C / G.n_theta))
        periodic = Z - G.xi.real
        ref = (L / C) * (Z - jnp.mean(periodic[0]))
        errs.append(float(jnp.max(jnp.abs(sol.values - ref))))
        assert abs(_modulus(G, sol) - H / C) < 1e-6
    assert errs[0] > 1e6 * errs[2] and errs[-1] < 1e-10, errs


@pytest.mark.slow
def test_isothermal_gradient_matches_central_differences():
    G = TubeGrid(8, 16, C, H)
    _, g0 = _manufactured(G, 0.1)
    y = G.xi.imag
    dg = jnp.zeros_like(g0).at[..., 0, 1].set(jnp.sin(np.pi * y / H)).at[..., 1, 0].set(jnp.sin(np.pi * y / H))

    def loss(e):
        sol = asj.isothermal_coordinates(G, g0 + e * dg, throw=False)
        return G.aspect_ratio(sol.map.outline()) + jnp.sum(jnp.abs(sol.values) ** 2) * 1e-3

    grad = float(jax.grad(loss)(0.0))
    h = 1e-5
    fd = (float(loss(h)) - float(loss(-h))) / (2 * h)
    assert abs(grad - fd) <= 1e-6 * max(1.0, abs(fd)), (grad, fd)


def test_bad_input_is_refused_by_name():
    G = TubeGrid(8, 16, C, H)
    with pytest.raises(ValueError, match="`n_theta` must be an even integer"):
        TubeGrid(8, 15)
    with pytest.raises(ValueError, match="`length` must be positive"):
        TubeGrid(8, 16, length=-1.0)
    with pytest.raises(ValueError, match="NaN"):
        asj.isothermal_coordinates(G, jnp.full(G.shape + (2, 2), jnp.nan))
    with pytest.raises(ValueError, match="`g`"):
        asj.isothermal_coordinates(G, jnp.broadcast_to(jnp.eye(2), (4, 4, 2, 2)))
    with pytest.raises(TypeError, match="a DiskOptions does not apply to a TubeGrid"):
        asj.isothermal_coordinates(G, jnp.broadcast_to(jnp.eye(2), G.shape + (2, 2)), options=asj.DiskOptions())


@pytest.mark.slow
def test_dynamics_without_force_balance_follow_the_closed_form_and_save(tmp_path):
    """The generic dynamics run on the tube through the interface alone: a uniform drive
    ``m = diag(-r, r)`` (contraction around, extension along) gives ``g = diag(e^{-rt}, e^{rt})``
    and the modulus ``(H / C) e^{rt}``; the trajectory saves and reloads with its grid."""
    import warnings

    G = TubeGrid(8, 16, C, H)
    r, ts = 0.4, [0.0, 0.5, 1.0]
    model = asj.ActiveSolid(m=jnp.diag(jnp.array([-r, r])))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", asj.ResolutionWarning)
        tr = asj.simulate(G, jnp.broadcast_to(jnp.eye(2), G.shape + (2, 2)), model=model, ts=ts, progress=False)
    for k, t in enumerate(ts):
        assert abs(float(G.aspect_ratio(tr.boundary[k])) / (H / C * np.exp(r * t)) - 1) < 1e-8
    asj.save_trajectory(tmp_path / "tube.npz", tr)
    back = asj.load_trajectory(tmp_path / "tube.npz")
    assert back.grid == G and np.array_equal(np.asarray(back.w), np.asarray(tr.w))


@pytest.mark.slow
# ---- the nonlinear force balance with free rims ----
def test_uniform_metric_balances_as_the_scaled_isothermal_tube():
    G = TubeGrid(8, 16, C, H)
    g = jnp.broadcast_to(jnp.array([[1.3, 0.4], [0.4, 0.8]]), G.shape + (2, 2))
    e = asj.equilibrium(G, g, bulk_modulus=2.0)
    z = asj.isothermal_coordinates(G, g).map
    s = float(e.w.period.real / z.period.real)
    assert float(jnp.max(jnp.abs(e.w.jacobian() - s * z.jacobian()))) < 1e-12
    assert float(jnp.max(jnp.abs(e.total_stress))) < 1e-12 and bool(e.converged)
    assert isinstance(e, asj.EquilibriumSolution) and float(e.boundary_residual) < 1e-12


def _axial_metric(y):
    a = 1 + 0.25 * jnp.sin(1.7 * y)
    b = 1.1 + 0.2 * jnp.cos(2.3 * y)
    c = 0.15 * jnp.sin(1.3 * y + 0.4)
    return jnp.array([[a**2, c], [c, b**2]])


def _axial_reference(ys):
    """The 1-D force balance of an axial metric g(ξ2), independently: the rims are free, so
    ``∂W/∂F e2 = 0`` at every ξ2 (a pointwise Newton for ``F e2`` given the period), and the
    period makes ``∫ ∂W/∂F11 dξ2 = 0`` (64-point Gauss–Legendre, secant)."""
    from activesolid_jax._core.stress import LinearEOS, MaterialField

    eos = LinearEOS(jnp.asarray(2.0), jnp.asarray(1.0))

    def W(F, g):
        return MaterialField(g, jnp.asarray(1.0), eos, jnp.asarray(1.0)).energy_density(F)

    @jax.jit
    def column(pc, gs):
        def one(g):
            def r(v):
                return jax.grad(W)(jnp.array([[pc, v[0]], [0.0, v[1]]]), g)[:, 1]

            return jax.lax.fori_loop(0, 40, lambda _, v: v - jnp.linalg.solve(jax.jacfwd(r)(v), r(v)),
                                     jnp.array([0.0, 1.0]))

        return jax.vmap(one)(gs)

    xg, wg = np.polynomial.legendre.leggauss(64)
    gg = jax.vmap(_axial_metric)(jnp.asarray(H * (xg + 1) / 2))

    @jax.jit
    def period_row(pc):
        v = column(pc, gg)
        F = jnp.stack([jnp.stack([jnp.full(64, pc), v[:, 0]], -1), jnp.stack([jnp.zeros(64), v[:, 1]], -1)], -2)
        return jnp.sum(wg * jax.vmap(lambda F_, g_: jax.grad(W)(F_, g_)[0, 0])(F, gg))

    a, b = 0.8, 1.2
    fa, fb = period_row(a), period_row(b)
    for _ in range(60):
        a, fa, b = b, fb, b - fb * (b - a) / (fb - fa)
        fb = period_row(b)
        if abs(float(fb)) < 1e-15:
            break
    return float(b), np.asarray(column(float(b), jax.vmap(_axial_metric)(jnp.asarray(ys))))


@pytest.mark.slow
def test_axial_metric_equilibrium_converges_to_the_1d_force_balance():
    import warnings

    errs = []
    for n in (8, 12, 16, 24):
        G = TubeGrid(n, 8, C, H)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", asj.ResolutionWarning)
            e = asj.equilibrium(G, jax.vmap(jax.vmap(_axial_metric))(G.xi.imag), bulk_modulus=2.0)
        pc, col = _axial_reference(np.asarray(G.s))
        errs.append(max(abs(float(e.w.period.real) / C - pc), float(np.max(np.abs(np.asarray(e.w.jacobian()[:, 0, :, 1]) - col)))))
    assert errs[0] > 1e6 * errs[2] and errs[-1] < 1e-12, errs


@pytest.mark.slow
def test_equilibrium_gradient_matches_central_differences():
    import warnings

    G = TubeGrid(8, 16, C, H)
    _, g0 = _manufactured(G, 0.02)  # Newton from the isothermal start fails from ε ≈ 0.06 (branch notes)

    def loss(B):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", asj.ResolutionWarning)
            e = asj.equilibrium(G, g0, bulk_modulus=B, throw=False)
        return jnp.real(e.w.period) + jnp.sum(e.w.periodic.imag * jnp.sin(K * G.xi.real))

    assert bool(asj.equilibrium(G, g0, bulk_modulus=2.0, throw=False).converged)
    grad = float(jax.grad(loss)(2.0))
    h = 1e-5
    fd = (float(loss(2.0 + h)) - float(loss(2.0 - h))) / (2 * h)
    assert abs(grad - fd) <= 1e-6 * max(1.0, abs(fd)), (grad, fd)


# ---- the rim conditions: homogeneous closed forms ----
G0 = np.array([[1.3, 0.4], [0.4, 0.8]])


def _homogeneous(rows, x0, a=None):
    """A homogeneous F = [[a, γ], [0, b]] of the uniform metric G0 (B = 2) with scalar
    conditions ``rows(P) = 0`` on its first Piola stress, by an independent Newton; `a` given
    when a ring holds it (then two conditions on (γ, b))."""
    from activesolid_jax._core.stress import LinearEOS, MaterialField

    mat = MaterialField(jnp.asarray(G0), jnp.asarray(1.0), LinearEOS(jnp.asarray(2.0), jnp.asarray(1.0)), jnp.asarray(1.0))

    def F_of(v):
        return jnp.array([[v[0] if a is None else a, v[-2]], [0.0, v[-1]]])

    def r(v):
        return rows(mat.piola(F_of(v)))

    v = jnp.asarray(x0, float)
    for _ in range(50):
        v = v - jnp.linalg.solve(jax.jacfwd(r)(v), r(v))
    assert float(jnp.max(jnp.abs(r(v)))) < 1e-14
    return np.asarray(F_of(v))




def _uniform_solve(rims, solver="dense"):
    G = TubeGrid(8, 16, C, H)
    g = jnp.broadcast_to(jnp.asarray(G0), G.shape + (2, 2))
    e = asj.equilibrium(G, g, bulk_modulus=2.0, options=tube.TubeOptions(rims, solver=solver))
    return e, np.asarray(e.w.jacobian())


@pytest.mark.slow
@pytest.mark.parametrize("solver", ["dense", "krylov"])
def test_rim_loads_and_clamps_give_the_homogeneous_closed_forms(solver):
    """Uniform g: each rim condition has a homogeneous solution F = [[a, γ], [0, b]]; the
    solver must find it to roundoff (both backends)."""
    T, tau = 0.3, 0.2
    cases = [
        # axial pull: P e2 = T e2, no hoop force (P11 = 0)
        ((tube.Traction(-1j * T), tube.Traction(1j * T)),
         _homogeneous(lambda P: jnp.array([P[0, 0], P[0, 1], P[1, 1] - T]), [1.1, 0.3, 0.9])),
        # twist about the axis: P e2 = τ e1
        ((tube.Traction(-tau), tube.Traction(tau)),
         _homogeneous(lambda P: jnp.array([P[0, 0], P[0, 1] - tau, P[1, 1]]), [1.1, 0.3, 0.9])),
        # rim 0 on a ring of circumference 1.1 C, rim 1 free: a = 1.1, P e2 = 0
        ((tube.Clamped(1.1 * C), tube.Free()), _homogeneous(lambda P: P[:, 1], [0.3, 0.9], a=1.1)),
        # the same ring as a blended clamp (weights varying around): its clamped and its
        # traction rows both hold in that homogeneous state
        ((tube.Mixed(0.5 + 0.5 * np.sin(2 * np.pi * np.arange(16) / 16) ** 2, 1.1 * C), tube.Free()),
         _homogeneous(lambda P: P[:, 1], [0.3, 0.9], a=1.1)),
        # both rims on rings, rim 1 displaced by 0.2 + 1.5i: the affine map between them
        ((tube.Clamped(0.9 * C), tube.Clamped(0.9 * C, 0.2 + 1.5j)), np.array([[0.9, 0.2 / H], [0.0, 1.5 / H]])),
    ]
    for rims, Fx in cases:
        e, F = _uniform_solve(rims, solver)
        assert np.max(np.abs(F - Fx)) < 1e-11, (rims, np.max(np.abs(F - Fx)))
        assert bool(e.converged) and float(e.boundary_residual) < 1e-11
        assert abs(float(e.w.period.real) - C * Fx[0, 0]) < 1e-11


def test_rim_conditions_refuse_bad_input_by_name():
    G = TubeGrid(8, 16, C, H)
    g = jnp.broadcast_to(jnp.eye(2), G.shape + (2, 2))
    with pytest.raises(ValueError, match="zero net force"):
        asj.equilibrium(G, g, bulk_modulus=2.0, options=tube.TubeOptions((tube.Traction(1j), tube.Free())))
    with pytest.raises(ValueError, match="different `period`"):
        asj.equilibrium(G, g, bulk_modulus=2.0, options=tube.TubeOptions((tube.Clamped(3.0), tube.Clamped(3.5))))
    with pytest.raises(ValueError, match="`position` must be positive"):
        asj.equilibrium(G, g, bulk_modulus=2.0, options=tube.TubeOptions(tube.Clamped(-1.0)))
    with pytest.raises(ValueError, match="`traction` must have shape"):
        asj.equilibrium(G, g, bulk_modulus=2.0, options=tube.TubeOptions(tube.Traction(np.zeros(5))))
    with pytest.raises(ValueError, match="`clamped` weights must lie in"):
        asj.equilibrium(G, g, bulk_modulus=2.0, options=tube.TubeOptions(tube.Mixed(np.full(16, 2.0), 3.0)))
    # one family: the top-level conditions are the tube's; one the tube has no meaning for is refused by name
    assert tube.TubeOptions(asj.Free()).rims == (tube.Free(), tube.Free()) and asj.Clamped is tube.Clamped
    with pytest.raises(TypeError, match="StressTraction is not available on a TubeGrid"):
        asj.equilibrium(G, g, bulk_modulus=2.0, options=tube.TubeOptions(asj.StressTraction(jnp.eye(2))))
    # "one condition stands for both rims" with a clamp: both rims on Im w = 0, refused at once
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match="both rims are held at the same axial position"):
        asj.equilibrium(G, g, bulk_modulus=2.0, options=tube.TubeOptions(tube.Clamped(C)))
    assert time.perf_counter() - t0 < 1.0
    with pytest.raises(ValueError, match="`bending` must be non-negative"):
        asj.equilibrium(G, g, bulk_modulus=2.0, options=tube.TubeOptions(tube.Free(bending=-0.1)))
    with pytest.raises(ValueError, match="`line_tension` must be non-negative"):
        asj.equilibrium(G, g, bulk_modulus=2.0, options=tube.TubeOptions(tube.Free(line_tension=-0.1)))
    with pytest.raises(ValueError, match="`solver` must be one of"):
        tube.TubeOptions(solver="lu")
    # refinement: its options, rim data that cannot follow the grid, traced inputs (all before any solve)
    with pytest.raises(TypeError, match="`refine` must be a bool"):
        tube.TubeOptions(refine="yes")
    with pytest.raises(ValueError, match="`max_grid` must be a pair of positive integers"):
        tube.TubeOptions(refine=True, max_grid=(16,))
    with pytest.raises(ValueError, match="rim 0's `traction` as a number or a callable"):
        asj.equilibrium(G, g, bulk_modulus=2.0, options=tube.TubeOptions((tube.Traction(np.zeros(16)), tube.Free()),
                                                                         refine=True))
    with pytest.raises(ValueError, match="smaller than the grid"):
        asj.equilibrium(G, g, bulk_modulus=2.0, options=tube.TubeOptions(refine=True, max_grid=(4, 16)))
    with pytest.raises(TypeError, match="needs concrete inputs"):
        jax.jit(lambda g_: asj.equilibrium(G, g_, bulk_modulus=2.0, options=tube.TubeOptions(refine=True)).w.values)(g)


@pytest.mark.slow
def test_refinement_doubles_the_grid_until_resolved_and_matches_the_direct_solve():
    """``TubeOptions(refine=True)`` from 8×16 on the manufactured metric (a callable of the
    labels): each grid's estimate falls, it stops "resolved" on a finer grid, and that solution
    is the direct solve on the same grid (the same collocation root, from the interpolated
    coarse start); the refinement is recorded."""
    import warnings

    def g(xi):
        return _manufactured(TubeGrid(*xi.shape, C, H), 0.1)[1]

    opts = tube.TubeOptions(refine=True, max_grid=(32, 64))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", asj.ResolutionWarning)
        e = asj.equilibrium(TubeGrid(8, 16, C, H), g, bulk_modulus=2.0, options=opts, resolution_tol=1e-8)
    assert e.refinement_stop == "resolved" and bool(e.converged) and bool(e.resolved), e.refinement
    grids = [(ns, nt) for ns, nt, _, _ in e.refinement]
    assert grids[0] == (8, 16) and len(grids) >= 2 and e.w.grid.shape == grids[-1]
    res = [r for _, _, r, _ in e.refinement]
    assert all(b < 0.1 * a for a, b in zip(res, res[1:])) and res[-1] <= 1e-8, res
    F = e.w.grid
    direct = asj.equilibrium(F, g(F.xi), bulk_modulus=2.0, resolution_tol=1e-8)
    assert float(jnp.max(jnp.abs(direct.w.values - e.w.values))) < 1e-10
    assert float(jnp.max(jnp.abs(direct.stress - e.stress))) < 1e-9


@pytest.mark.slow
def test_the_energy_descent_rescues_newton_and_the_backends_agree():
    """The manufactured metric at ε = 0.15: Newton from the isothermal start fails, the energy
    descent gives it a start it converges from; Krylov and dense give the same solution."""
    import warnings

    G = TubeGrid(8, 16, C, H)
    _, g = _manufactured(G, 0.15)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", asj.ResolutionWarning)
        ed = asj.equilibrium(G, g, bulk_modulus=2.0, options=tube.TubeOptions(solver="dense"))
        ek = asj.equilibrium(G, g, bulk_modulus=2.0)
        with pytest.raises(asj.ConvergenceError, match="did not converge"):
            asj.equilibrium(G, g, bulk_modulus=2.0, fallback=False)
    assert int(ed.descent_steps) > 0 and bool(ed.converged) and float(ed.residual) < 1e-12
    assert float(jnp.max(jnp.abs(ed.w.values - ek.w.values))) < 1e-10


@pytest.mark.slow
# ---- linear theory, the flow form, the rate basis, the dynamics with force balance ----
def test_linear_theory_converges_to_the_axial_closed_form():
    """Axial sources log λ(ξ2), δn(ξ2), free rims: σ e2 = 0 gives
    ``u2' = (B δn - log λ - (B - 1) e)/B`` and the hoop strain ``e = (B⟨δn⟩ - ⟨log λ⟩)/(2B - 1)``
    (no hoop force); both backends converge spectrally to it."""
    B = 2.0
    mll = 0.3 * (1 - np.cos(1.7 * H)) / (1.7 * H)
    mdn = 0.1 * np.sin(H) / H
    e = (B * mdn - mll) / (2 * B - 1)
    for solver in ("dense", "krylov"):
        errs = []
        for n in (8, 12, 16):
            G = TubeGrid(n, 8, C, H)
            y = G.xi.imag
            ll, dn = 0.3 * jnp.sin(1.7 * y), 0.1 * jnp.cos(y)
            s = asj.linear_equilibrium(G, ll, dn, B, options=tube.TubeOptions(solver=solver))
            ep = float(s.period) / C - 1
            Hu = G.jacobian(s.displacement.at[..., 0].add(-ep * G.xi.real)).at[..., 0, 0].add(ep)
            u2p = (B * dn - ll - (B - 1) * e) / B
            errs.append(max(abs(ep - e), float(jnp.max(jnp.abs(Hu[..., 1, 1] - u2p))),
                            float(jnp.max(jnp.abs(Hu[..., 0, 1]))), float(jnp.max(jnp.abs(Hu[..., 1, 0])))))
            assert bool(s.converged)
        assert errs[0] > 1e7 * errs[-1] and errs[-1] < 1e-12, (solver, errs)
    # the stress is balanced, and its Airy function gives it back: σ11 = -p0 ∂2²θ, σ12 = p0 ∂1∂2θ
    G = TubeGrid(16, 32, C, H)
    x, y = G.xi.real, G.xi.imag
    ll = 0.05 * jnp.cos(K * x) * jnp.sin(y)
    s = asj.linear_equilibrium(G, ll, 0.0 * ll, B, options=tube.TubeOptions(tube.Clamped(C)))
    Hth = G.jacobian(G.gradient(s.airy))
    assert float(jnp.max(jnp.abs(s.total_stress[..., 0, 0] + Hth[..., 1, 1]))) < 1e-8
    assert float(jnp.max(jnp.abs(s.total_stress[..., 0, 1] - Hth[..., 0, 1]))) < 1e-8


@pytest.mark.slow
def test_linear_theory_is_the_linearisation_of_the_force_balance():
    """g = e^{2ε log λ} I, n = 1 + ε δn: the nonlinear map minus ξ, over ε, tends to the
    linear displacement, at rate ε (clamped rim 0, free rim 1)."""
    import warnings

    G = TubeGrid(8, 16, C, H)
    x, y = G.xi.real, G.xi.imag
    ll = jnp.cos(K * x) * jnp.sin(0.8 * y) + 0.3 * y
    dn = 0.5 * jnp.sin(K * x + y)
    opts = tube.TubeOptions((tube.Clamped(C), tube.Free()))
    lin = asj.linear_equilibrium(G, ll, dn, 2.0, options=opts)
    errs = []
    for eps in (1e-2, 5e-3):
        g = jnp.exp(2 * eps * ll)[..., None, None] * jnp.eye(2)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", asj.ResolutionWarning)
            e = asj.equilibrium(G, g, density=1 + eps * dn, bulk_modulus=2.0, options=opts)
        u = (e.w.values - G.xi) / eps
        errs.append(float(jnp.max(jnp.abs(u - (lin.displacement[..., 0] + 1j * lin.displacement[..., 1])))))
    assert errs[0] < 0.05 * float(jnp.max(jnp.abs(lin.displacement))) and 1.8 < errs[0] / errs[1] < 2.2, errs


@pytest.mark.slow
def test_flow_form_converges_and_is_the_tangent_of_the_map():
    """``∂̄_z ż = f`` on the tube: the residual falls spectrally, and ż is the tangent of the
    canonical map along ``ġ = Dzᵀ T(0, 4f) Dz`` (central differences of the map)."""
    res = []
    for n in (8, 12, 16):
        G = TubeGrid(n, 2 * n, C, H)
        _, g = _manufactured(G, 0.1)
        z = asj.isothermal_coordinates(G, g).map
        zv = z.values
        f = 0.05 * (1 + 0.3j) * jnp.cos(2 * np.pi / float(z.period.real) * zv.real) * jnp.exp(-0.2 * zv.imag)
        s = asj.beltrami_flow(G, z, f)
        res.append(float(s.residual))
    assert res[0] > 1e4 * res[-1] and res[-1] < 1e-7, res
    Dz = z.jacobian()
    gd = jnp.swapaxes(Dz, -1, -2) @ asj.tensor_from_complex(jnp.zeros(G.shape), 4 * f) @ Dz
    g0 = jnp.swapaxes(Dz, -1, -2) @ Dz
    h = 1e-5
    fd = (asj.isothermal_coordinates(G, g0 + h * gd).values - asj.isothermal_coordinates(G, g0 - h * gd).values) / (2 * h)
    assert float(jnp.max(jnp.abs(fd - s.map.values))) < 1e-8


@pytest.mark.slow
def test_rate_basis_and_the_dynamics_with_t1s_and_force_balance():
    """The tube's rate basis spans Fourier × Legendre modes; a uniform drive with T1s and force
    balance saturates at the closed form ``μ* = m_zz/(4γ)`` with no elastic shear (free rims)."""
    import warnings

    G = TubeGrid(8, 16, C, H)
    basis = tube.TubeDomain().rate_basis(G, 2)
    assert basis.n_modes == 9 and (0, 0) in basis.orders and (1, -1) in basis.orders
    with pytest.raises(ValueError, match="`max_order` must be in"):
        tube.TubeRate(G, 7)
    r, gamma = 0.8, 2.0
    model = asj.ActiveSolid(m=jnp.diag(jnp.array([r, -r])), gamma_t1=gamma)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", asj.ResolutionWarning)
        tr = asj.simulate(G, jnp.broadcast_to(jnp.eye(2), G.shape + (2, 2)), model=model, ts=[0.0, 2.0, 10.0],
                          progress=False)
    mu = np.abs(np.asarray(tr.mu_zeta_z[:, 0, 0]))
    assert abs(mu[-1] - 2 * r / (4 * gamma)) < 1e-6
    assert float(jnp.max(jnp.abs(tr.mu_z_w))) < 1e-9 and float(jnp.max(jnp.abs(tr.total_stress))) < 1e-9


# ---- gradients and a design ----
def _fd(loss, p, h=1e-5):
    p = np.asarray(p, float)
    grad = np.asarray(jax.grad(loss)(jnp.asarray(p)))
    fd = np.array([(float(loss(jnp.asarray(p + h * e))) - float(loss(jnp.asarray(p - h * e)))) / (2 * h)
                   for e in np.eye(p.size)])
    assert np.allclose(grad, fd, rtol=1e-5, atol=1e-7 * max(1.0, np.max(np.abs(fd)))), (grad, fd)
    return grad


@pytest.mark.slow
@pytest.mark.parametrize("solver", ["dense", "krylov"])
def test_gradients_through_loaded_and_clamped_rims_and_the_linear_theory(solver):
    """d/d(axial pull T, bulk modulus B, metric amplitude) of the force balance with a
    loaded rim and a clamped rim (implicit adjoint, both backends), and of the linear theory."""
    import warnings

    G = TubeGrid(8, 16, C, H)
    x, y = G.xi.real, G.xi.imag
    bump = jnp.cos(K * x) * jnp.sin(y)

    def loss(p):
        g = jnp.exp(2 * p[2] * bump)[..., None, None] * jnp.asarray(G0)
        opts = tube.TubeOptions((tube.Clamped(C), tube.Traction(1j * p[0])), solver=solver)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", asj.ResolutionWarning)
            e = asj.equilibrium(G, g, bulk_modulus=p[1], options=opts, throw=False)
            lin = asj.linear_equilibrium(G, p[2] * bump, 0.0 * bump, p[1], options=opts)
        return (jnp.mean(e.w.periodic.imag[-1]) + jnp.sum(e.w.periodic.real * jnp.sin(K * x)) / 10
                + jnp.sum(lin.displacement[..., 1] * bump))

    _fd(loss, [0.2, 2.0, 0.1])


@pytest.mark.slow
def test_design_and_gradients_of_a_run_on_the_tube():
    """A 20-step Heun run with T1s: FD-checked gradients in the drive's coefficients and γ;
    then a design of the drive (uniform shear + one axial mode) that doubles the modulus."""
    import diffrax

    G = TubeGrid(8, 16, C, H)
    basis = tube.TubeRate(G, 1, t_span=(0.0, 1.0))
    g0 = jnp.broadcast_to(jnp.eye(2), G.shape + (2, 2))

    def run(coeffs, gamma):
        model = asj.ActiveSolid(m=basis.rate(coeffs), gamma_t1=gamma, mechanics=False)
        g, a = asj.integrate(G, g0, g0, model=model, ts=jnp.array([0.0, 1.0]), solver=diffrax.Heun(),
                             stepsize_controller=diffrax.ConstantStepSize(), dt0=0.05, max_steps=20)
        return asj.derive_fields(G, model, 1.0, g[-1], a[-1])

    def loss(p):
        c = basis.zeros().at[0, 0, 0].set(p[0]).at[0, 3, 1].set(p[1])
        f = run(c, p[2])
        return jnp.log(G.aspect_ratio(f.boundary)) + jnp.mean(jnp.abs(f.mu_zeta_z) ** 2)

    _fd(loss, [-0.3, 0.1, 0.5])
    target = 2 * H / C

    def design_loss(p):
        c = basis.zeros().at[0, 0, 0].set(p[0]).at[0, 3, 0].set(p[1])
        f = run(c, 0.0)
        return (jnp.log(G.aspect_ratio(f.boundary) / target)) ** 2 + 1e-4 * jnp.sum(p**2)

    res = asj.design(design_loss, jnp.zeros(2), max_iter=40)
    f = run(basis.zeros().at[0, 0, 0].set(res.params[0]).at[0, 3, 0].set(res.params[1]), 0.0)
    assert abs(float(G.aspect_ratio(f.boundary)) / target - 1) < 1e-3, res
    assert float(res.params[0]) < 0  # contraction around (m11 < 0) lengthens the tube


# ---- inference from tracks on a cylindrical pull-back ----
def _tube_twin(tmp_path, fine, basis_fine, p_true, units, *, n_tracks, n_frames, noise_level, seed):
    """Tracks of random cells on `fine` (adaptive steps), irregular frames, 20% missing,
    Gaussian noise of `noise_level` × the displacement RMS, as a pull-back gives them: the
    coordinate around wrapped into [0, P(t)), written to CSV in µm and minutes, read back and
    unwrapped with the pull-back's circumference per frame."""
    import warnings

    from activesolid_jax import ObservedTracks

    rng = np.random.default_rng(seed)
    T = basis_fine.t_span[1]
    times = np.sort(np.concatenate([[0.0], rng.uniform(0.05 * T, T, n_frames - 1)]))
    g0 = jnp.broadcast_to(jnp.eye(2), fine.shape + (2, 2))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", asj.ResolutionWarning)
        traj = asj.simulate(fine, g0, model=asj.ActiveSolid(m=basis_fine.rate(p_true)), ts=times, rtol=1e-10,
                            atol=1e-12, progress=False)
    labels = fine.circumference * rng.uniform(size=n_tracks) + 1j * fine.length * rng.uniform(0.1, 0.9, n_tracks)
    maps = [fine.map(traj.w[k]) for k in range(times.size)]
    P = np.array([float(m.period.real) for m in maps])
    pos = np.stack([np.asarray(m.interpolate(jnp.asarray(labels))) for m in maps], 1)
    mask = rng.uniform(size=pos.shape) > 0.2
    mask[mask.sum(axis=1) < 2, :2] = True
    rms = np.sqrt(np.mean(np.abs(pos[:, 1:] - pos[:, :1]) ** 2))
    noise = noise_level * rms
    obs = pos + noise * (rng.standard_normal(pos.shape) + 1j * rng.standard_normal(pos.shape))
    # the pull-back's seam at the labels' angle 0 (another seam angle rotates the labels' frame,
    # and with it the drive: a symmetry of the data, as a translation is on the torus)
    obs = np.mod(obs.real, P) + 1j * obs.imag
    tid, tt = np.nonzero(mask)
    path = tmp_path / "pullback_tracks.csv"
    lines = ["track_id,t,x,y"] + [f"{i},{float(units.to_time(times[k]))!r},{float(units.to_length(obs[i, k].real))!r},"
                                  f"{float(units.to_length(obs[i, k].imag))!r}" for i, k in zip(tid, tt)]
    path.write_text("\n".join(lines) + "\n")
    data = ObservedTracks.from_tracks(asj.read_tracks(path), units)
    crossed = int(np.sum(np.abs(np.diff(np.where(mask, obs.real, np.nan), axis=1)) > P.mean() / 2))
    return tube.unwrap_around(data, units.length(units.to_length(P))), noise, crossed


@pytest.mark.slow
@pytest.mark.parametrize("noise_level,tol", [(0.01, 0.05), (0.03, 0.10)])
def test_track_inference_twin_on_a_cylindrical_pull_back(tmp_path, noise_level, tol):
    """A 300 µm-circumference tube over 120 min, tracks wrapped as a pull-back gives them:
    m recovered within 5% (L2) at 1% noise and 10% at 3%, as on the disk and the torus."""
    from activesolid_jax import TrackInference

    units = asj.Units(length_unit="µm", time_unit="min", length_scale=300.0 / C, time_scale=60.0)
    fine, coarse = TubeGrid(12, 24, C, H), TubeGrid(8, 16, C, H)
    bf, bc = tube.TubeRate(fine, 1, t_span=(0.0, 2.0)), tube.TubeRate(coarse, 1, t_span=(0.0, 2.0))
    p_true = jnp.asarray(0.2 * np.random.default_rng(11).standard_normal(bf.shape))
    data, noise, crossed = _tube_twin(tmp_path, fine, bf, p_true, units, n_tracks=80, n_frames=8,
                                      noise_level=noise_level, seed=5)
    assert crossed > 0  # some cells cross the pull-back's seam
    inf = TrackInference(coarse, bc, data, noise=noise, smoothness=0.0)
    res = inf.fit(max_iter=100)
    err = float(jnp.sqrt(bc.amplitude(jnp.asarray(res.params) - p_true) / bc.amplitude(p_true)))
    assert err < tol, err
    z = np.abs(res.params - np.asarray(p_true)) / res.std
    assert np.mean(z < 3) >= 0.8


def test_unwrap_refuses_bad_circumferences_and_ambiguous_tracks():
    from activesolid_jax import ObservedTracks
    from activesolid_jax._inference.observations import DataError

    data = ObservedTracks.from_arrays([0.0, 1.0, 2.0], np.array([[0.1 + 1j, 2.9 + 1j, 0.2 + 1j]]),
                                      np.ones((1, 3), bool))
    back = tube.unwrap_around(data, 3.0)
    assert np.allclose(np.asarray(back.positions[0]).real, [0.1, -0.1, 0.2])
    with pytest.raises(DataError, match="`circumference` must be positive"):
        tube.unwrap_around(data, -1.0)
    with pytest.raises(DataError, match="one value per frame"):
        tube.unwrap_around(data, [3.0, 3.0])
    jump = ObservedTracks.from_arrays([0.0, 1.0], np.array([[0.1 + 1j, 1.6 + 1j]]), np.ones((1, 2), bool))
    with pytest.raises(DataError, match="track 0 moves"):
        tube.unwrap_around(jump, 3.0)


@pytest.mark.slow
def test_plots_unrolled_and_rolled_up(tmp_path):
    """The generic plots draw the tube unrolled; `plot_tube_state` adds it rolled up in 3-D
    (a PNG is written); bad input is named."""
    import warnings

    G = TubeGrid(8, 16, C, H)
    model = asj.ActiveSolid(m=jnp.diag(jnp.array([-0.3, 0.3])), mechanics=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", asj.ResolutionWarning)
        tr = asj.simulate(G, jnp.broadcast_to(jnp.eye(2), G.shape + (2, 2)), model=model, ts=[0.0, 0.5],
                          progress=False)
    fig = tube.plot_tube_state(tr, tmp_path / "tube.png")
    unrolled = fig.axes[0]  # the axes say which way runs around the tube and which along it
    assert "around the tube" in unrolled.get_xlabel() and "along the tube" in unrolled.get_ylabel()
    from activesolid_jax.plotting import plot_state

    plot_state(tr, tmp_path / "state.png")
    assert (tmp_path / "tube.png").stat().st_size > 10_000 and (tmp_path / "state.png").stat().st_size > 10_000
    X = np.asarray(G.map(tr.w[-1]).cylinder())
    radius = np.hypot(X[..., 0], X[..., 1])
    assert np.allclose(radius, float(G.map(tr.w[-1]).period.real) / (2 * np.pi))  # uniform: a round tube
    with pytest.raises(TypeError, match="must be a TubeMap"):
        tube.plot_cylinder(None, tr.w[-1])


def test_rim_diagnosis_of_a_uniform_tube_and_the_periodic_self_overlap():
    """The rim diagnosis on the uniform state: no hoop stress, a straight rim, no overlap, and
    the surface-stability margin of the same material state on the disk (the margin does not
    depend on the rim's direction for isotropic moduli). The periodic self-overlap test on
    trochoids ``(t - b sin t, -b cos t)``: a loop for b > 1, none for b < 1."""
    from activesolid_jax.tube._diagnosis import _periodic_self_overlap, diagnose_tube

    grid = TubeGrid(8, 16, C, H)
    g = jnp.broadcast_to(jnp.eye(2), grid.shape + (2, 2))
    e = asj.equilibrium(grid, g, bulk_modulus=2.0)
    assert e.diagnosis is None  # resolved: nothing to diagnose
    from activesolid_jax._core.stress import MaterialField

    d = diagnose_tube(grid, MaterialField.from_arguments(grid, g, 1.0, 2.0), (tube.Free(), tube.Free()), e)
    disk = asj.DiskGrid(8, 16)
    gd = jnp.broadcast_to(jnp.eye(2), disk.shape + (2, 2))
    dd = asj.diagnose_disk(disk, gd, asj.Material(bulk_modulus=2.0), asj.equilibrium(disk, gd, bulk_modulus=2.0))
    assert np.max(np.abs(np.asarray(d.hoop))) < 1e-10 and d.curvature_max < 1e-8 and not bool(d.self_overlap)
    assert d.lopatinskii_min == pytest.approx(dd.lopatinskii_min, rel=1e-10) and 0.1 < d.lopatinskii_min < 1
    assert not d.creased and float(d.acoustic_min) > 0 and d.rim in (0, 1)
    t = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    for b, loops in ((0.5, False), (0.95, False), (1.5, True), (3.0, True)):
        assert _periodic_self_overlap(t - b * np.sin(t) - 1j * b * np.cos(t), 2 * np.pi) is loops
    assert not _periodic_self_overlap(t + 0j, 2 * np.pi)


@pytest.mark.slow  # ~1 min: a strongly anisotropic tube on 32×64, then refined to 64×128
def test_a_creased_free_rim_of_the_tube_is_named_and_refinement_stops():
    """Case 0 of the strong robust table (bench_robust.py): it converges on 32×64 but does not
    resolve; the warning names the creased rim instead of recommending a finer grid, and
    ``refine=True`` stops after the doubling that confirms it ("cannot converge")."""
    import warnings

    from helpers import random_tube_metric

    rng = np.random.default_rng(12345)
    mm, lam = float(rng.uniform(0.6, 0.9)), float(rng.uniform(0.0, 0.3))

    def g(xi):
        return random_tube_metric(TubeGrid(*xi.shape), 1000, mm, lam_amp=lam)

    grid = TubeGrid(32, 64)
    with pytest.warns(asj.ResolutionWarning) as record:
        e = asj.equilibrium(grid, g(grid.xi), bulk_modulus=2.0)
    d = e.diagnosis
    assert bool(e.converged) and not bool(e.resolved) and d is not None and d.creased and d.at_rim
    assert d.hoop_min < -0.1 and d.lopatinskii_min < 0.05
    msg = str(record[-1].message)
    assert f"the free rim {d.rim}" in msg and "creases at θ*" in msg and "refining the grid will not converge" in msg
    assert "try a" not in msg and "line_tension" not in msg  # the tube has no rim cable to suggest
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", asj.ResolutionWarning)
        r = asj.equilibrium(grid, g, bulk_modulus=2.0, options=tube.TubeOptions(refine=True, max_grid=(64, 128)))
    assert r.refinement_stop == "cannot converge" and [s[0] for s in r.refinement] == [32, 64]
    assert r.refinement[1][2] > 0.1 * r.refinement[0][2] and r.diagnosis.creased


@pytest.mark.slow  # ~30 s: a strong metric on 32×64 between two rings
def test_a_strongly_anisotropic_tube_between_two_rings_converges_from_the_ring_start():
    """Case 3 of the strong robust table (max|μ| 0.78) held by rings at its Lagrangian size:
    the isothermal reference blended onto the rings folds, Newton and the descent from it fail,
    and the solve restarts from the straight interpolation between the rings (the identity
    here). The result balances forces (independent residual) and sits on the rings."""
    from helpers import independent_force_residual, random_tube_metric

    rng = np.random.default_rng(12345)
    draws = [(float(rng.uniform(0.6, 0.9)), float(rng.uniform(0.0, 0.3))) for _ in range(4)]
    mm, lam = draws[3]
    grid = TubeGrid(32, 64)
    g = random_tube_metric(grid, 1003, mm, lam_amp=lam)
    rims = (tube.Clamped(grid.circumference), tube.Clamped(grid.circumference, 1j * grid.length))
    from activesolid_jax.tube._equilibrium import _RimData, _core, _rim_data, _start
    from activesolid_jax._core.stress import MaterialField

    mat = MaterialField.from_arguments(grid, g, 1.0, 2.0)
    rim = _rim_data(grid, rims, g.dtype)
    assert isinstance(rim, _RimData)
    h0, p = _start(grid, mat, rim, None)
    _, ok_iso = _core(grid, mat, rim, h0, jnp.asarray(p), 1e-10, 50, False, "newton")
    assert not bool(ok_iso)  # from the blended isothermal reference, Newton fails
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", asj.ResolutionWarning)
        e = asj.equilibrium(grid, g, bulk_modulus=2.0, options=tube.TubeOptions(rims=rims))
    assert bool(e.converged) and independent_force_residual(grid, e) <= 1e-8
    w = np.asarray(e.w.values)
    np.testing.assert_allclose(w[0], np.asarray(grid.xi[0]), atol=1e-10)  # on the rings
    np.testing.assert_allclose(w[-1], np.asarray(grid.xi[-1]), atol=1e-10)


def test_the_pruned_segment_crossing_test_agrees_with_all_pairs():
    """The self-overlap test (disk and tube) only compares segments whose x- and y-ranges
    overlap: on 300 random noisy trochoids (loops and none), open and closed, it agrees with
    the test of every pair."""
    from activesolid_jax._rims.diagnosis import _segments_cross

    def all_pairs(a, b, closed=False):
        ax, ay, bx, by = a.real, a.imag, b.real, b.imag

        def orient(px, py, qx, qy, rx, ry):
            return np.sign((qx - px) * (ry - py) - (qy - py) * (rx - px))

        i, j = np.triu_indices(a.size, k=2)
        if closed:
            i, j = i[j - i != a.size - 1], j[j - i != a.size - 1]
        o1, o2 = orient(ax[i], ay[i], bx[i], by[i], ax[j], ay[j]), orient(ax[i], ay[i], bx[i], by[i], bx[j], by[j])
        o3, o4 = orient(ax[j], ay[j], bx[j], by[j], ax[i], ay[i]), orient(ax[j], ay[j], bx[j], by[j], bx[i], by[i])
        return bool(np.any((o1 * o2 < 0) & (o3 * o4 < 0)))

    rng = np.random.default_rng(0)
    seen = set()
    for _ in range(300):
        n = int(rng.integers(5, 200))
        t = np.linspace(0, 2 * np.pi * rng.uniform(1, 4), n)
        b = rng.uniform(0, 3)
        noise = 0.3 * rng.uniform() * (rng.standard_normal(n) + 1j * rng.standard_normal(n))
        pts = t - b * np.sin(t) - 1j * b * np.cos(t) + noise
        expected = all_pairs(pts[:-1], pts[1:])
        assert _segments_cross(pts[:-1], pts[1:], 2) is expected
        assert _segments_cross(pts, np.roll(pts, -1), 2, closed=True) is all_pairs(pts, np.roll(pts, -1), True)
        seen.add(expected)
    assert seen == {True, False}


def test_a_failed_newton_restarts_from_its_last_iterate_with_a_fresh_preconditioner():
    """An axial ramp of anisotropy whose axes turn along the tube, ``μ = 0.57 s e^{iπs/2}``
    (``s = 2ξ2/H - 1``), on 8×16 with no descent: Newton from the isothermal start stops short
    (GMRES stalls with the preconditioner of the start), and restarted from its last iterate
    with one linearised there it converges. The axisymmetric pattern gives an axisymmetric
    equilibrium: the same periodic part on every node of a ring. (On the tube's grid of the
    other tests, so that its compiled solve comes from the persistent cache.)"""
    import warnings

    from helpers import independent_force_residual

    grid = TubeGrid(8, 16, C, H)
    s = 2 * grid.xi.imag / grid.length - 1
    g = asj.metric_from_beltrami(0.57 * s * jnp.exp(0.5j * jnp.pi * s), jnp.ones_like(s))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", asj.ResolutionWarning)
        e = asj.equilibrium(grid, g, bulk_modulus=2.0, fallback=False)
    assert bool(e.converged) and int(e.descent_steps) == 0
    assert independent_force_residual(grid, e) <= 1e-8
    h = np.asarray(e.w.periodic)
    np.testing.assert_allclose(h, h[:, :1] * np.ones_like(h), atol=1e-10)  # axisymmetric
