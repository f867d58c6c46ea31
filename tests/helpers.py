"""Manufactured solutions shared by the tests."""

import re

import jax.numpy as jnp
import numpy as np

import activesolid_jax as asj


def manufactured_map(grid, amp=0.25, b=0.2 + 0.1j):
    """A smooth, non-band-limited map z = ξ + b ξ̄ + h with zero-mean periodic h."""
    X, Y = grid.xi.real, grid.xi.imag
    h = amp * (jnp.exp(jnp.sin(X) * jnp.cos(Y)) * (1 + 0.5j) + 0.4j * jnp.exp(jnp.cos(X + Y)) + 0.3 * jnp.sin(2 * X - Y))
    h = h - jnp.mean(h)
    return asj.PeriodicMap(grid, jnp.array(1.0 + 0j), jnp.array(b + 0j), h)


def manufactured_metric(grid, zmap, lam_amp=0.2):
    X, Y = grid.xi.real, grid.xi.imag
    lam = jnp.exp(lam_amp * jnp.cos(X) * jnp.sin(Y))
    return lam[..., None, None] ** 2 * asj.pullback(zmap.jacobian()), lam


def max_mu(zmap):
    return float(jnp.max(jnp.abs(zmap.beltrami_coefficient())))


def map_with_max_mu(grid, target, b=0.1 + 0.05j):
    """Manufactured map whose max|μ| equals `target` (bisection on the amplitude, on a 128² grid)."""
    import activesolid_jax as asj

    fine = asj.PeriodicGrid(128, grid.length)
    lo, hi = 0.0, 2.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if max_mu(manufactured_map(fine, mid, b)) < target:
            lo = mid
        else:
            hi = mid
    return manufactured_map(grid, 0.5 * (lo + hi), b)


def disk_metric_with_max_mu(grid, target, lam_amp=0.1):
    """A smooth disk metric with μ_g = c (0.6 + 0.3 ξ + 0.25 i ξ̄² + 0.2 |ξ|²) e^{i ξ1} scaled so that
    max|μ_g| = `target` over the closed disk (evaluated on a fine polar sample), and
    λ = exp(lam_amp ξ1 ξ2)."""
    import numpy as np

    def pattern(xi):
        return (0.6 + 0.3 * xi + 0.25j * jnp.conj(xi) ** 2 + 0.2 * jnp.abs(xi) ** 2) * jnp.exp(1j * xi.real)

    r, t = np.meshgrid(np.linspace(0, 1, 81), np.linspace(0, 2 * np.pi, 160, endpoint=False))
    peak = float(jnp.max(jnp.abs(pattern(jnp.asarray(r * np.exp(1j * t))))))
    xi = grid.xi
    mu = target / peak * pattern(xi)
    lam = jnp.exp(lam_amp * xi.real * xi.imag)
    return asj.metric_from_beltrami(mu, lam)


def random_torus_metric(grid, seed, max_mu, lam_amp=0.2, n_modes=4, kmax=3):
    """A random smooth torus metric: μ a sum of `n_modes` random Fourier modes with
    ``|k_i| ≤ kmax`` scaled to max|μ| = `max_mu`, and ``log λ`` a sum of three random real
    modes scaled to max|log λ| = `lam_amp` (the issue's "random smooth metrics")."""
    import numpy as np

    import activesolid_jax as asj

    rng = np.random.default_rng(seed)
    X, Y = grid.xi.real * (2 * np.pi / grid.length), grid.xi.imag * (2 * np.pi / grid.length)

    def modes(n, complex_):
        ks = [k for k in rng.integers(-kmax, kmax + 1, size=(4 * n, 2)) if k[0] or k[1]][:n]
        f = 0
        for k in ks:
            c = rng.standard_normal() + (1j * rng.standard_normal() if complex_ else 0)
            ph = rng.uniform(0, 2 * np.pi)
            f = f + c * (jnp.exp(1j * (k[0] * X + k[1] * Y + ph)) if complex_ else jnp.cos(k[0] * X + k[1] * Y + ph))
        return f

    mu = modes(n_modes, True)
    mu = max_mu * mu / jnp.max(jnp.abs(mu))
    ll = modes(3, False)
    ll = lam_amp * ll / jnp.max(jnp.abs(ll))
    return asj.metric_from_beltrami(mu, jnp.exp(ll))


def _disk_metric_scaled(grid, pm, pl, max_mu, lam_amp):
    """The metric of ``μ = pm(ξ)`` and ``log λ = pl(ξ)`` scaled so that max|μ| = `max_mu` and
    max|log λ - mean| = `lam_amp` over the closed disk (a fixed fine polar sample, so the same
    function on every grid)."""
    import numpy as np

    import activesolid_jax as asj

    r, t = np.meshgrid(np.linspace(0, 1, 65), np.linspace(0, 2 * np.pi, 128, endpoint=False))
    fine = jnp.asarray(r * np.exp(1j * t))
    mu = max_mu * pm(grid.xi) / float(jnp.max(jnp.abs(pm(fine))))
    ll_fine = pl(fine)
    ll = lam_amp * (pl(grid.xi) - jnp.mean(ll_fine)) / float(jnp.max(jnp.abs(ll_fine - jnp.mean(ll_fine))))
    return asj.metric_from_beltrami(mu, jnp.exp(ll))


def random_disk_metric(grid, seed, max_mu, lam_amp=0.2, n_terms=4, degree=3):
    """A random smooth disk metric: μ a sum of `n_terms` random monomials ``ξ^a ξ̄^b``
    (``a + b ≤ degree``) and ``log λ`` of three random real polynomials, scaled to
    max|μ| = `max_mu` and max|log λ| = `lam_amp` over the closed disk (fine polar sample)."""
    import numpy as np


    rng = np.random.default_rng(seed)

    def poly(n, complex_):
        terms = []
        for _ in range(n):
            a, b = rng.integers(0, degree + 1, size=2)
            while a + b > degree:
                a, b = rng.integers(0, degree + 1, size=2)
            c = rng.standard_normal() + 1j * rng.standard_normal()
            terms.append((int(a), int(b), c))

        def f(xi):
            v = sum(c * xi**a * jnp.conj(xi) ** b for a, b, c in terms)
            return v if complex_ else jnp.real(v)

        return f

    return _disk_metric_scaled(grid, poly(n_terms, True), poly(3, False), max_mu, lam_amp)


def plane_wave_disk_metric(grid, seed, max_mu, lam_amp=0.3, oscillations=(1.0, 3.0), n_waves=3):
    """A random tension pattern with real structure across the disk: μ a sum of `n_waves`
    complex plane waves ``c e^{i k·ξ}`` and ``log λ`` a sum of three real ones, each with
    ``|k| = π n`` for a number of oscillations ``n`` across the diameter drawn uniformly from
    `oscillations`, random directions and phases; scaled to max|μ| = `max_mu` and
    max|log λ - mean| = `lam_amp` over the closed disk (fine polar sample). These reach
    ∫|K| dA of 10-50, where :func:`random_disk_metric` (degree ≤ 3) stays near 3."""
    import numpy as np


    rng = np.random.default_rng(seed)

    def waves(n, complex_):
        ks = [np.pi * rng.uniform(*oscillations) * np.exp(1j * rng.uniform(0, 2 * np.pi)) for _ in range(n)]
        cs = [rng.standard_normal() + (1j * rng.standard_normal() if complex_ else 0) for _ in range(n)]
        phs = [rng.uniform(0, 2 * np.pi) for _ in range(n)]

        def f(xi):
            v = sum(c * jnp.exp(1j * ((k * jnp.conj(xi)).real + ph)) for k, c, ph in zip(ks, cs, phs))
            return v if complex_ else jnp.real(v)

        return f

    return _disk_metric_scaled(grid, waves(n_waves, True), waves(3, False), max_mu, lam_amp)


def assert_grad_matches_central_fd(loss, p, h=1e-5, rtol=1e-6, floor=1e-2):
    """``jax.grad(loss)(p)`` against central differences of step `h`, component by component:
    ``|grad_i - fd_i| ≤ rtol · max(|fd_i|, floor)``. Returns the gradient."""
    import jax

    grad = jax.grad(loss)(p)
    for i in range(p.shape[0]):
        fd = (loss(p.at[i].add(h)) - loss(p.at[i].add(-h))) / (2 * h)
        assert abs(float(grad[i] - fd)) <= rtol * max(abs(float(fd)), floor), (i, grad, fd)
    return grad


def independent_force_residual(grid, e):
    """Force residual of an equilibrium recomputed from its outputs, not from the solver's own
    residual: ``Div(J σ_tot F⁻ᵀ)`` from ``e.w`` and ``e.total_stress``, relative to max|σ|. On
    the disk the free rim's rigid-motion multipliers (the net force that truncation leaves; part
    of the resolution estimate, zero in the continuum) are added, and only the interior rows
    the collocation solves are kept."""
    import activesolid_jax as asj
    from activesolid_jax.disk._equilibrium import _rigid_modes
    from activesolid_jax._core.geometry import det2, inv2

    F = e.w.jacobian()
    P = det2(F)[..., None, None] * jnp.einsum("...ab,...cb->...ac", e.total_stress, inv2(F))
    div = grid.tensor_divergence(P)
    if isinstance(grid, asj.DiskGrid):
        div = div + sum(lam * m for lam, m in zip(e.multipliers, _rigid_modes(grid, div.dtype)))
        div = (div - grid.nyquist(div))[1:]
    if isinstance(grid, asj.tube.TubeGrid):
        div = div + e.multipliers
        div = (div - grid.nyquist(div))[1:-1]
    return float(jnp.max(jnp.abs(div)) / jnp.max(jnp.abs(e.stress)))


def _tube_metric_scaled(grid, fm, fl, max_mu, lam_amp):
    """The tube metric of ``μ = fm(ξ1, ξ2)`` and ``log λ = fl(ξ1, ξ2)`` scaled so that max|μ| =
    `max_mu` and max|log λ| = `lam_amp` over a fixed 97² sample (the same function on every grid)."""
    import numpy as np

    import activesolid_jax as asj

    xs, ys = np.meshgrid(np.linspace(0, grid.circumference, 97), np.linspace(0, grid.length, 97))
    sm, sl = np.max(np.abs(fm(xs, ys))), np.max(np.abs(fl(xs, ys)))
    x, y = np.asarray(grid.xi.real), np.asarray(grid.xi.imag)
    mu = max_mu * fm(x, y) / sm
    ll = lam_amp * fl(x, y) / sl
    return asj.metric_from_beltrami(jnp.asarray(mu), jnp.exp(jnp.asarray(ll)))


def random_tube_metric(grid, seed, max_mu, lam_amp=0.2, n_modes=4, kmax=3, oscillations=2.0):
    """A random smooth tube metric: μ a sum of `n_modes` random modes ``e^{i(k 2πξ1/C + q ξ2)}``
    (``|k| ≤ kmax`` around, ``|q| ≤ π·oscillations/H`` along, so up to `oscillations` waves
    along the tube) scaled to max|μ| = `max_mu` over a fine sample, and ``log λ`` three random
    real ones scaled to max|log λ| = `lam_amp`: the same function on every grid."""
    import numpy as np

    rng = np.random.default_rng(seed)

    def modes(n, complex_):
        terms = []
        for _ in range(n):
            k = int(rng.integers(-kmax, kmax + 1))
            q = float(rng.uniform(-1, 1)) * np.pi * oscillations / grid.length
            c = rng.standard_normal() + (1j * rng.standard_normal() if complex_ else 0)
            terms.append((k, q, c, float(rng.uniform(0, 2 * np.pi))))

        def f(x, y):
            ph = sum(c * (np.exp(1j * (2 * np.pi * k * x / grid.circumference + q * y + p)) if complex_
                          else np.cos(2 * np.pi * k * x / grid.circumference + q * y + p)) for k, q, c, p in terms)
            return ph

        return f

    return _tube_metric_scaled(grid, modes(n_modes, True), modes(3, False), max_mu, lam_amp)


def polynomial_tube_metric(grid, seed, max_mu, lam_amp=0.2, n_terms=4, kmax=1, degree=3):
    """The tube's analogue of :func:`random_disk_metric` (the developers' low-degree
    polynomials): μ a sum of `n_terms` random terms ``c s^d e^{i(2πkξ1/C + φ)}`` with
    ``|k| ≤ kmax`` around, ``d ≤ degree`` in the axial coordinate ``s = 2ξ2/H - 1 ∈ [-1, 1]``,
    and ``log λ`` three real ones, scaled to max|μ| = `max_mu` and max|log λ| = `lam_amp` over a
    fixed fine sample: the same function on every grid. Its ∫|K| dA (K the Gaussian curvature
    of the tension metric) has median 9.5 on strong draws, against 4.8 for the disk's
    polynomials and 63 for :func:`random_tube_metric`."""
    import numpy as np

    rng = np.random.default_rng(seed)

    def terms(n, complex_):
        ts = []
        for _ in range(n):
            k, d = int(rng.integers(-kmax, kmax + 1)), int(rng.integers(0, degree + 1))
            c = rng.standard_normal() + (1j * rng.standard_normal() if complex_ else 0)
            ts.append((k, d, c, float(rng.uniform(0, 2 * np.pi))))

        def f(x, y):
            s = 2 * y / grid.length - 1
            return sum(c * s**d * (np.exp(1j * (2 * np.pi * k * x / grid.circumference + p)) if complex_
                                   else np.cos(2 * np.pi * k * x / grid.circumference + p)) for k, d, c, p in ts)

        return f

    return _tube_metric_scaled(grid, terms(n_terms, True), terms(3, False), max_mu, lam_amp)


def disk_tracking_rate_against_fd(grid, g, bc, t=0.4, h=1e-5):
    """The disk's tracked rate ẏ (ġ = ṅ = 0) under a time-dependent boundary `bc` (a callable
    t ↦ boundary) at time `t`, and the central difference in t of fresh equilibria: returns
    ``(dy_w, fd, ok)`` for the tests to compare."""
    import jax.numpy as jnp

    import activesolid_jax as asj
    from activesolid_jax.disk._tracking import _tracking_preconditioner, _tracking_rate
    from activesolid_jax.disk._modes import _vec

    n = jnp.ones(grid.shape)

    def solve(t_):
        eq = asj.equilibrium(grid, g, density=n, bulk_modulus=2.0, options=asj.DiskOptions(boundary=bc(t_)))
        return _vec(eq.w.values), eq.multipliers

    y = solve(t)
    kw = dict(bulk_modulus=2.0, p0=1.0, boundary=bc)
    pre = _tracking_preconditioner(grid, n, dtype=g.dtype, **kw)
    dy, ok = _tracking_rate(grid, (g, n, y), (0 * g, 0 * n), material=asj.Material(2.0, 1.0), boundary=bc, relax=0.0,
                            pre=pre, t=t)
    fd = (solve(t + h)[0] - solve(t - h)[0]) / (2 * h)
    return dy[0], fd, ok


def extending_disk_twin(fine, basis_fine, p_true, *, n_tracks, n_frames, noise_level, seed, rim_frac=0.3,
                        late_frac=0.3, gap=0.2, t1=0.0):
    """Tracks of a disk tissue that extends (the drive `p_true` on `fine`, adaptive steps, T1s
    at rate `t1` with force balance when positive): `n_tracks` cells, `rim_frac` of them in
    the outer ring ``0.9 ≤ |ξ| ≤ 0.99``, `late_frac` first seen at a random frame of the first
    half (tracks that start late or enter the field), `gap` of the samples missing, Gaussian
    noise on each coordinate of `noise_level` times the displacement RMS. Returns ``(data,
    noise, extension)``: :class:`ObservedTracks`, σ, and the largest rim radius at the end
    over the initial radius."""
    import warnings

    from activesolid_jax._inference.observed import ObservedTracks

    rng = np.random.default_rng(seed)
    times = np.linspace(0.0, basis_fine.t_span[1], n_frames)
    g0 = jnp.broadcast_to(jnp.eye(2), fine.shape + (2, 2))
    model = asj.ActiveSolid(m=basis_fine.rate(p_true), gamma_t1=t1, mechanics=t1 > 0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", asj.ResolutionWarning)
        traj = asj.simulate(fine, g0, model=model, ts=times, rtol=1e-10, atol=1e-12, progress=False)
    n_rim = int(rim_frac * n_tracks)
    r = np.concatenate([0.9 * np.sqrt(rng.uniform(size=n_tracks - n_rim)), rng.uniform(0.9, 0.99, n_rim)])
    labels = r * np.exp(2j * np.pi * rng.uniform(size=n_tracks))
    pos = np.stack([np.asarray(fine.map(traj.w[k]).interpolate(jnp.asarray(labels))) for k in range(n_frames)], 1)
    mask = rng.uniform(size=pos.shape) > gap
    late = rng.uniform(size=n_tracks) < late_frac
    start = rng.integers(1, max(n_frames // 2, 2), size=n_tracks)
    mask[late[:, None] & (np.arange(n_frames)[None, :] < start[:, None])] = False
    short = mask.sum(axis=1) < 2
    mask[short, -2:] = True
    rms = np.sqrt(np.mean(np.abs(pos[:, 1:] - pos[:, :1]) ** 2))
    noise = noise_level * rms
    obs = pos + noise * (rng.standard_normal(pos.shape) + 1j * rng.standard_normal(pos.shape))
    extension = float(np.abs(np.asarray(traj.w[-1][0])).max() / np.abs(np.asarray(traj.w[0][0])).max())
    return ObservedTracks.from_arrays(times, obs, mask), noise, extension


def bending_amplitude_solve(bending=0.01, n_r=8):
    """``(grid, solve)``: the free disk `n_r`×`2 n_r` with ``Free(bending=…)`` and the metric of
    :func:`disk_metric_with_max_mu` at max|μ| = `a`; ``solve(a, **keywords)`` is its equilibrium
    (``bulk_modulus=2``, ``throw=False``; the keywords go to :func:`equilibrium`). Newton alone
    fails at a = 0.6 with K = 0.01 on 8×16, so the solve needs the K continuation there."""
    import activesolid_jax as asj

    grid = asj.DiskGrid(n_r, 2 * n_r)
    mu = asj.beltrami_coefficient(disk_metric_with_max_mu(grid, 1.0))
    lam = jnp.exp(0.1 * grid.xi.real * grid.xi.imag)
    opts = asj.DiskOptions(boundary=asj.Free(bending=bending))

    def solve(a, **keywords):
        return asj.equilibrium(grid, asj.metric_from_beltrami(a * mu, lam), bulk_modulus=2.0, throw=False,
                               options=opts, **keywords)

    return grid, solve


def largest_constant_bytes(lowered) -> int:
    """The largest array constant in a lowered (``jax.jit(f).lower(...)``) program, in bytes."""
    def walk(op):
        yield op
        for region in op.operation.regions:
            for block in region.blocks:
                for inner in block.operations:
                    yield from walk(inner)

    big = 0
    for top in lowered.compiler_ir("stablehlo").body.operations:
        for op in walk(top):
            if op.operation.name == "stablehlo.constant":
                t = op.result.type
                elt = str(t.element_type)  # "f64", "complex<f32>", "i1", …
                bits = int(re.findall(r"\d+", elt)[-1]) * (2 if elt.startswith("complex") else 1)
                big = max(big, int(np.prod(t.shape)) * max(bits // 8, 1) if t.shape else 0)
    return big
