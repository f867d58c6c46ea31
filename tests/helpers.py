"""Manufactured solutions shared by the tests."""

import jax.numpy as jnp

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
