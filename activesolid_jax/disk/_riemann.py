"""The Riemann map of the unit disk onto an observed tissue outline, and the flat initial
metric whose natural-BC isothermal map reproduces it.

**Construction (Theodorsen's method, solved by Newton).** The outline is a closed polygon,
star-shaped about a centre ``c`` (by default its area centroid), written in polar form
``x = c + R(φ) e^{iφ}``. ``log R`` is represented by its Fourier series truncated at
`n_modes` modes (the polygon's corners and the data's pixel noise are smoothed away; the
misfit below reports what that costs). The map is ``f(ξ) = c + ξ e^{h(ξ)}`` with ``h``
analytic in the disk; on the rim ``f(e^{iθ}) = c + R(θ + ψ(θ)) e^{i(θ + ψ(θ))}``, so
``h = log R(θ + ψ) + iψ`` there, and analyticity of ``h`` is Theodorsen's equation

    ψ = K[log R(θ + ψ)],

``K`` the periodic conjugate-function (Hilbert) operator, exact on the Fourier modes. We
solve it for ``ψ`` at `n_boundary` rim points by Newton (optimistix, dense Jacobian of size
`n_boundary`; plain fixed-point iteration converges only for near-circles). The normalisation
is ``f(0) = c``, ``f'(0) > 0`` (``ψ`` has zero mean), the gauge of the isothermal map.

**Initial metric.** ``g₀ = |f'(ξ)|² 𝟙`` is flat (zero Gaussian curvature) and conformal, so its
natural-BC isothermal map is ``z = f - c`` (docs/theory.md §3.1: ``Δ_g u = -K_g = 0`` with
``u = 0`` on the rim gives ``u ≡ 0``, and the gauge ``z(0) = 0``, ``arg ∂_ξ z(0) = 0`` is that
of ``f - c``). It is stress-free: the tissue starts in the observed shape with no stress. The
**outline misfit** compares the outline of that isothermal map on the grid (so it includes the
grid's truncation and the smoothing) with the polygon: the distance of each rim node to the
polygon and of each polygon vertex to the rim curve, RMS and maximum.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Complex, Float

from .._inference.observations import DataError
from .._inference.outlines import self_intersection
from ._beltrami import disk_isothermal_coordinates
from ._grid import DiskGrid


class OutlineMap(eqx.Module):
    """The Riemann map ``f`` of the unit disk onto an outline (module docs).

    **Fields:** `grid`; `centre` ``c = f(0)``; `coefficients` of ``h(ξ) = Σ_n c_n ξ^n``;
    `values` ``f(ξ) - c`` at the grid's nodes; `g0` the flat initial metric ``|f'|² 𝟙``;
    `misfit_rms`, `misfit_max`: the outline misfit (same length unit as the outline);
    `map_error`: the largest ``|z - (f - c)|`` at the nodes, ``z`` the natural-BC isothermal
    map of `g0` on the grid (the grid's truncation error);
    `newton_steps`.
    """

    grid: DiskGrid
    centre: complex = eqx.field(static=True)
    coefficients: Complex[Array, " n_coef"]
    values: Complex[Array, "n_r n_theta"]
    g0: Float[Array, "n_r n_theta 2 2"]
    misfit_rms: float = eqx.field(static=True)
    misfit_max: float = eqx.field(static=True)
    map_error: float = eqx.field(static=True)
    newton_steps: int = eqx.field(static=True)

    def __call__(self, xi) -> Array:
        """``f(ξ)`` at complex labels ``|ξ| ≤ 1``."""
        return self.centre + _f(self.coefficients, jnp.asarray(xi))


def _h(c, xi):
    return jnp.polyval(c[::-1], xi)


def _f(c, xi):
    return xi * jnp.exp(_h(c, xi))


def _df(c, xi):
    dc = c[1:] * jnp.arange(1, c.size)
    return jnp.exp(_h(c, xi)) * (1.0 + xi * jnp.polyval(dc[::-1], xi))


def _polar_outline(q: np.ndarray, n: int):
    """``log R`` of the star-shaped polygon `q` (about 0, counter-clockwise) at `n`
    equispaced angles: the exact ray–polygon intersections."""
    phi = np.unwrap(np.angle(q))
    phi_c = np.concatenate([phi, [phi[0] + 2 * np.pi]])
    qc = np.concatenate([q, q[:1]])
    ang = phi[0] + 2 * np.pi * np.arange(n) / n
    j = np.clip(np.searchsorted(phi_c, ang, side="right") - 1, 0, q.size - 1)
    a, b = qc[j], qc[j + 1]
    d = np.exp(1j * ang)
    # the ray t d meets the segment a + s (b - a): t d = a + s (b - a), solved in the real plane
    e = b - a
    den = d.real * e.imag - d.imag * e.real
    t = (a.real * e.imag - a.imag * e.real) / den
    return ang, np.log(t)


def _conjugate(f: Array) -> Array:
    """The periodic conjugate function ``K f`` (mode n times ``-i sign n``) at equispaced points."""
    n = f.shape[-1]
    k = jnp.fft.fftfreq(n, 1.0 / n)
    return jnp.real(jnp.fft.ifft(-1j * jnp.sign(k) * jnp.fft.fft(f)))


def riemann_map(grid: DiskGrid, outline, *, centre: complex | None = None, n_modes: int = 24,
                n_boundary: int = 256) -> OutlineMap:
    """The Riemann map of the unit disk onto the polygon `outline` and the flat initial metric
    that starts the tissue in that shape (module docs).

    **Arguments:** `grid` a :class:`DiskGrid`; `outline` the polygon's vertices (complex, at
    least 8, in the simulation's length unit, closed implicitly); `centre` the image of
    ``ξ = 0`` (default: the polygon's area centroid); `n_modes` the Fourier modes of ``log R``
    kept; `n_boundary` rim points of the Newton solve.

    Raises :class:`DataError` for an outline that is not a simple polygon star-shaped about
    `centre`, and ``RuntimeError`` if Newton fails (an outline far from star-shaped with
    respect to the conformal centre).
    """
    if not isinstance(grid, DiskGrid):
        raise TypeError(f"`grid` must be a DiskGrid, got {type(grid).__name__}")
    p = np.asarray(outline, complex).ravel()
    if p.size < 8 or not np.all(np.isfinite(p)):
        raise DataError(f"`outline` must be at least 8 finite vertices, got {p.size}")
    if p[0] == p[-1]:
        p = p[:-1]
    if self_intersection(p) is not None:
        raise DataError("`outline` intersects itself")
    area2 = np.sum(p.real * np.roll(p.imag, -1) - np.roll(p.real, -1) * p.imag)
    if area2 < 0:
        p, area2 = p[::-1], -area2
    if centre is None:
        cross = p.real * np.roll(p.imag, -1) - np.roll(p.real, -1) * p.imag
        centre = complex(np.sum((p + np.roll(p, -1)) * cross) / (3.0 * area2))
    q = p - centre
    if np.any(np.abs(q) == 0) or np.any(np.diff(np.unwrap(np.angle(np.concatenate([q, q[:1]])))) <= 0):
        raise DataError(f"`outline` is not star-shaped about its centre {complex(centre):.4g} (the polar angle "
                        "must increase along it); trim the outline or give `centre`")
    n_modes = int(n_modes)
    if not 1 <= n_modes < n_boundary // 4:
        raise ValueError(f"`n_modes` must be in [1, n_boundary/4), got {n_modes}")
    ang, logr = _polar_outline(q, 4 * n_boundary)
    # the truncated Fourier series of log R(φ), evaluated anywhere
    spec = np.fft.rfft(logr) / logr.size
    spec[n_modes + 1:] = 0.0
    # padded to a fixed length, so that one compiled solve serves every `n_modes`
    amp = np.zeros(n_boundary // 4, complex)
    amp[: n_modes + 1] = spec[: n_modes + 1] * np.exp(-1j * np.arange(n_modes + 1) * ang[0])
    amp = jnp.asarray(amp)
    coef, ok, steps = _solve(amp, n_boundary)
    if not bool(ok):
        raise RuntimeError("riemann_map: Theodorsen's equation did not converge (is the outline far from "
                           "star-shaped about its conformal centre?); smooth the outline or lower `n_modes`")
    xi = grid.xi
    values = _f(coef, xi)
    lam2 = jnp.abs(_df(coef, xi)) ** 2
    g0 = lam2[..., None, None] * jnp.eye(2)
    # the outline of the natural-BC isothermal map of g0 on the grid, resampled spectrally
    iso = disk_isothermal_coordinates(grid, g0, throw=False)
    if not bool(iso.converged):
        raise RuntimeError(f"riemann_map: the {grid.n_r}×{grid.n_theta} grid does not resolve the map onto this "
                           "outline (the isothermal map of g0 failed); refine the grid or lower `n_modes`")
    rim = np.asarray(iso.map.boundary_curve(2048))
    verts = q[:: max(1, q.size // 2048)]
    misfit = np.concatenate([_distance_to_polygon(rim, q), _distance_to_polygon(verts, rim)])
    map_error = float(jnp.max(jnp.abs(iso.map.values - values)))
    return OutlineMap(grid, complex(centre), coef, values, g0, float(np.sqrt(np.mean(misfit**2))),
                      float(np.max(misfit)), map_error, int(steps))


def _log_r(amp, phi):
    """The truncated Fourier series ``log R(φ) = Re Σ_k (2 - δ_k0) amp_k e^{ikφ}``."""
    k = jnp.arange(amp.size)
    w = jnp.where(k == 0, 1.0, 2.0)
    return jnp.sum(w * jnp.real(amp * jnp.exp(1j * k * phi[..., None])), axis=-1)


def _theodorsen(psi, amp):
    theta = 2 * jnp.pi * jnp.arange(psi.size) / psi.size
    return psi - _conjugate(_log_r(amp, theta + psi))


@eqx.filter_jit
def _solve(amp, n_boundary: int):
    """Newton on Theodorsen's equation; the coefficients of ``h`` (``h(0)`` real), status, steps."""
    sol = optx.root_find(_theodorsen, optx.Newton(rtol=1e-13, atol=1e-13), jnp.zeros(n_boundary), args=amp,
                         max_steps=60, throw=False)
    psi = sol.value
    theta = 2 * jnp.pi * jnp.arange(n_boundary) / n_boundary
    ch = jnp.fft.fft(_log_r(amp, theta + psi) + 1j * psi) / n_boundary
    coef = ch[: n_boundary // 2].at[0].set(jnp.real(ch[0]))
    ok = (sol.result == optx.RESULTS.successful) & jnp.all(jnp.isfinite(coef))
    return coef, ok, sol.stats["num_steps"]


def _distance_to_polygon(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance of each point to the closed polygon `poly` (in chunks of points)."""
    a, b = poly, np.roll(poly, -1)
    e = b - a
    e2 = np.maximum(np.abs(e) ** 2, 1e-300)
    out = []
    step = max(1, 2**22 // max(poly.size, 1))
    for i in range(0, points.size, step):
        d = points[i:i + step, None] - a
        t = np.clip(np.real(d * np.conj(e)) / e2, 0.0, 1.0)
        out.append(np.min(np.abs(d - t * e), axis=1))
    return np.concatenate(out)
