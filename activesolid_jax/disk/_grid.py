"""The unit disk as a Lagrangian domain: a spectral Fourier–Chebyshev grid.

Discretisation (Trefethen, *Spectral Methods in MATLAB*, ch. 11): Fourier in the
angle θ and Chebyshev in the radius with the *parity trick*. A smooth function
on the disk, restricted to a line through the origin, is smooth on ``x ∈ [-1, 1]``
with ``u(-r, θ) = u(r, θ + π)``. We take the ``N + 1 = 2 n_r`` Chebyshev points
``x_j = cos(π j / N)`` (``N`` odd, so the origin is not a node) and keep the
``n_r`` positive ones as radii. Radial derivatives fold the negative half back
onto the positive one with a half-turn in θ, so every operator stays
spectrally accurate and no node sits at the coordinate singularity ``r = 0``.

Layout: a scalar field has shape ``(n_r, n_theta)``; axis 0 is the radius,
*decreasing* from ``r[0] = 1`` (the boundary ring) towards the centre; axis 1 is
``θ_k = 2π k / n_theta``. Vector and tensor fields add trailing axes ``(2,)`` and
``(2, 2)`` of Cartesian components, as on :class:`PeriodicGrid`. Conventions for
``∂``, ``∂̄`` are those of docs/theory.md §1.
"""

from __future__ import annotations

import functools
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Complex, Float, Shaped

from .._core.domain import AbstractGrid, AbstractMap


@functools.lru_cache(maxsize=32)
def _cheb(N: int):
    """Chebyshev points and differentiation matrix (Trefethen's ``cheb``)."""
    x = np.cos(np.pi * np.arange(N + 1) / N)
    c = np.ones(N + 1)
    c[0] = c[-1] = 2.0
    c = c * (-1.0) ** np.arange(N + 1)
    X = np.tile(x, (N + 1, 1)).T
    dX = X - X.T
    D = np.outer(c, 1.0 / c) / (dX + np.eye(N + 1))
    D = D - np.diag(D.sum(axis=1))
    return x, D


@functools.lru_cache(maxsize=32)
def _disk_tables(n_r: int, n_theta: int):
    N = 2 * n_r - 1
    x, D = _cheb(N)
    r = x[:n_r]
    # fold: columns j >= n_r hold u(r_{N-j}, θ+π)
    E1 = D[:n_r, :n_r]
    E2 = D[:n_r, N - np.arange(n_r)]
    # quadrature ∫_0^1 r p(r) dr for the even interpolant on the full line
    gx, gw = np.polynomial.legendre.leggauss(N + 8)
    gx = 0.5 * (gx + 1.0)
    gw = 0.5 * gw
    bw = np.ones(N + 1)
    bw[0] = bw[-1] = 0.5
    bw = bw * (-1.0) ** np.arange(N + 1)
    diff = gx[:, None] - x[None, :]
    L = (bw / diff) / np.sum(bw / diff, axis=1, keepdims=True)  # Lagrange basis at Gauss nodes
    wfull = (gw * gx) @ L
    wr = wfull[:n_r] + wfull[N - np.arange(n_r)]
    weights = np.outer(wr, np.full(n_theta, 2 * np.pi / n_theta))
    k = np.fft.fftfreq(n_theta, d=1.0 / n_theta)
    kd = k.copy()
    kd[n_theta // 2] = 0.0
    return dict(x=x, r=r, E1=E1, E2=E2, bary=bw, weights=weights, k=k, kd=kd)


class DiskGrid(AbstractGrid):
    """The closed unit disk ``|ξ| ≤ 1`` with ``n_r × n_theta`` Fourier–Chebyshev nodes.

    Node ``(i, k)`` sits at ``ξ = r_i e^{iθ_k}`` with ``r_i = cos(π i / (2 n_r - 1))``
    (so ``r_0 = 1`` is the boundary and the innermost radius is ``≈ π/(4 n_r)``)
    and ``θ_k = 2π k / n_theta``. Like :class:`PeriodicGrid` the grid is static:
    equal grids never retrace a jitted function.

    **Arguments:**

    - `n_r`: number of radial nodes in ``(0, 1]`` (≥ 4).
    - `n_theta`: number of angular nodes (even, ≥ 8).

    **Units.** Lagrangian lengths are measured in units of the tissue's Lagrangian
    radius (the unit disk), areas in units of its square.
    """

    n_r: int = eqx.field(static=True)
    n_theta: int = eqx.field(static=True)
    n_rims: ClassVar[int] = 1

    def __init__(self, n_r: int, n_theta: int):
        for name, v in (("n_r", n_r), ("n_theta", n_theta)):
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool):
                raise TypeError(f"DiskGrid: `{name}` must be an int, got {type(v).__name__}")
        if n_r < 4:
            raise ValueError(f"DiskGrid: `n_r` must be >= 4, got {n_r}")
        if n_theta < 8 or n_theta % 2:
            raise ValueError(f"DiskGrid: `n_theta` must be an even integer >= 8, got {n_theta}")
        self.n_r = int(n_r)
        self.n_theta = int(n_theta)

    # ------------------------------------------------------------------ geometry
    @property
    def _t(self):
        return _disk_tables(self.n_r, self.n_theta)

    def metadata(self) -> dict:
        """The grid as plain data (the one format of every file: ``grid_from_metadata``)."""
        return {"grid_kind": "disk", "n_r": int(self.n_r), "n_theta": int(self.n_theta)}

    def map(self, values: Complex[Array, "n_r n_theta"]) -> "DiskMap":
        """The :class:`DiskMap` whose node positions are `values` (e.g. ``traj.w[k]``)."""
        v = jnp.asarray(values)
        self.check_field(v, "values")
        return DiskMap(self, v.astype(jnp.result_type(v.dtype, 1j)))

    @property
    def spectral_modes(self) -> int:
        """Resolved wavenumbers along the least-resolved direction: ``min(n_theta // 2,
        2 n_r - 1)`` (θ-Fourier, Chebyshev along the diameter); sets the bands of the
        resolution estimate."""
        return min(self.n_theta // 2, 2 * self.n_r - 1)

    @property
    def shape(self) -> tuple[int, int]:
        return (self.n_r, self.n_theta)

    @property
    def size(self) -> int:
        return self.n_r * self.n_theta

    @property
    def r(self) -> Float[Array, " n_r"]:
        """Radii of the rings, decreasing from 1."""
        return jnp.asarray(self._t["r"])

    @property
    def theta(self) -> Float[Array, " n_theta"]:
        return jnp.asarray(2 * np.pi * np.arange(self.n_theta) / self.n_theta)

    @property
    def xi(self) -> Complex[Array, "n_r n_theta"]:
        """Complex node positions ξ."""
        t = self._t
        th = 2 * np.pi * np.arange(self.n_theta) / self.n_theta
        return jnp.asarray(t["r"][:, None] * np.exp(1j * th)[None, :])

    @property
    def weights(self) -> Float[Array, "n_r n_theta"]:
        """Quadrature weights: ``∫_D f dA ≈ Σ weights · f`` (spectrally accurate)."""
        return jnp.asarray(self._t["weights"])

    @property
    def area(self) -> float:
        return float(np.pi)

    def boundary_normal(self) -> Complex[Array, " n_theta"]:
        """Outward unit normal ``e^{iθ}`` of the Lagrangian boundary circle (complex)."""
        return jnp.exp(1j * self.theta)

    # ----------------------------------------------------------------- operators
    def _shift(self, f):
        return jnp.roll(f, -self.n_theta // 2, axis=1)  # f(r, θ + π)

    def partial_r(self, f: Shaped[Array, "n_r n_theta *rest"]) -> Array:
        """``∂f/∂r`` at the nodes (parity-folded Chebyshev derivative)."""
        t = self._t
        E1 = jnp.asarray(t["E1"], dtype=_real_dtype(f))
        E2 = jnp.asarray(t["E2"], dtype=_real_dtype(f))
        return jnp.tensordot(E1, f, axes=(1, 0)) + jnp.tensordot(E2, self._shift(f), axes=(1, 0))

    def partial_theta(self, f: Shaped[Array, "n_r n_theta *rest"]) -> Array:
        """``∂f/∂θ`` (Fourier; the Nyquist mode is dropped)."""
        k = jnp.asarray(self._t["kd"], dtype=_real_dtype(f))
        k = k.reshape((1, -1) + (1,) * (f.ndim - 2))
        out = jnp.fft.ifft(1j * k * jnp.fft.fft(f, axis=1), axis=1)
        return out if jnp.iscomplexobj(f) else jnp.real(out)

    def _polar_to_cartesian(self, fr, ft, axis: int, ndim: int):
        t = self._t
        th = 2 * np.pi * np.arange(self.n_theta) / self.n_theta
        c, s = np.cos(th)[None, :], np.sin(th)[None, :]
        inv_r = (1.0 / t["r"])[:, None]
        if axis == 0:
            a, b = c, -s * inv_r
        elif axis == 1:
            a, b = s, c * inv_r
        else:
            raise ValueError(f"`axis` must be 0 or 1, got {axis}")
        extra = (None,) * (ndim - 2)
        dt = _real_dtype(fr)
        return jnp.asarray(a, dt)[(...,) + extra] * fr + jnp.asarray(b, dt)[(...,) + extra] * ft

    def partial(self, f: Shaped[Array, "n_r n_theta *rest"], axis: int) -> Array:
        """Cartesian partial derivative ``∂f/∂ξ_{axis+1}``."""
        return self._polar_to_cartesian(self.partial_r(f), self.partial_theta(f), axis, f.ndim)

    def _both_partials(self, f):
        """``(∂1 f, ∂2 f)`` sharing one radial and one angular derivative."""
        fr, ft = self.partial_r(f), self.partial_theta(f)
        return self._polar_to_cartesian(fr, ft, 0, f.ndim), self._polar_to_cartesian(fr, ft, 1, f.ndim)

    def d(self, f: Shaped[Array, "n_r n_theta"]) -> Complex[Array, "n_r n_theta"]:
        """``∂f = (∂1 f - i ∂2 f)/2``."""
        return 0.5 * (self.partial(f, 0) - 1j * self.partial(f, 1))

    def dbar(self, f: Shaped[Array, "n_r n_theta"]) -> Complex[Array, "n_r n_theta"]:
        """``∂̄f = (∂1 f + i ∂2 f)/2``."""
        return 0.5 * (self.partial(f, 0) + 1j * self.partial(f, 1))

    def gradient(self, f: Float[Array, "n_r n_theta"]) -> Float[Array, "n_r n_theta 2"]:
        return jnp.stack(self._both_partials(f), axis=-1)

    def jacobian(self, u: Float[Array, "n_r n_theta 2"]) -> Float[Array, "n_r n_theta 2 2"]:
        """``J[..., a, b] = ∂u_a/∂ξ_b``."""
        return jnp.stack(self._both_partials(u), axis=-1)

    def divergence(self, v: Float[Array, "n_r n_theta 2"]) -> Float[Array, "n_r n_theta"]:
        return self.partial(v[..., 0], 0) + self.partial(v[..., 1], 1)

    def tensor_divergence(self, t: Float[Array, "n_r n_theta 2 2"]) -> Float[Array, "n_r n_theta 2"]:
        """Row divergence ``∂_b T_ab``."""
        p1, p2 = self._both_partials(t)
        return p1[..., 0] + p2[..., 1]

    def laplacian(self, f: Shaped[Array, "n_r n_theta"]) -> Array:
        return self.partial(self.partial(f, 0), 0) + self.partial(self.partial(f, 1), 1)

    def nyquist(self, f: Shaped[Array, "n_r n_theta *rest"]) -> Array:
        """The Nyquist component ``c(r) (-1)^k`` of a field in θ.

        First derivatives drop this mode, so a ``(-1)^k`` checkerboard is invisible to
        the gradient; the collocation solvers pin it to zero (it is spectrally small
        for any resolved field).
        """
        sign = jnp.asarray((-1.0) ** np.arange(self.n_theta), dtype=_real_dtype(f))
        sign = sign.reshape((1, -1) + (1,) * (f.ndim - 2))
        c = jnp.mean(f * sign, axis=1, keepdims=True)
        return c * sign

    def filter(self, f: Shaped[Array, "n_r n_theta *rest"], order: int = 16, strength: float = 36.0) -> Array:
        """Exponential spectral filter ``exp(-strength (k/k_max)^order)`` in θ and in the
        Chebyshev degree along the diameter.

        Leaves resolved fields untouched to about ``exp(-strength (1/2)^order)`` ≈ 1e-3·δ
        for the upper half of the spectrum only. Not idempotent; the dynamics use the sharp
        projection :meth:`dealias` instead (this filter was their former stabiliser).
        """
        n, N = self.n_theta, 2 * self.n_r - 1
        kt = np.abs(np.fft.fftfreq(n, 1.0 / n)) / (n / 2)
        kr = np.arange(2 * N)
        kr = np.minimum(kr, 2 * N - kr) / N
        return self._spectral_weights(f, np.exp(-strength * kt**order), np.exp(-strength * kr**order))

    def dealias(self, f: Shaped[Array, "n_r n_theta *rest"], fraction: float = 2.0 / 3.0) -> Array:
        """Sharp spectral projection: keep the θ-modes ``|k| < fraction · n_theta/2`` and the
        Chebyshev degrees ``< fraction · (2 n_r - 1)`` along the diameter, drop the rest.

        The 2/3 rule: a quadratic product of two projected fields is then free of aliasing
        on the grid. Idempotent (``dealias(dealias(f)) == dealias(f)`` to roundoff), unlike
        :meth:`filter`; the dynamics apply it to the metric rates.
        """
        n, N = self.n_theta, 2 * self.n_r - 1
        kt = np.abs(np.fft.fftfreq(n, 1.0 / n))
        keep_t = (kt < fraction * n / 2).astype(float)
        kr = np.arange(2 * N)
        kr = np.minimum(kr, 2 * N - kr)
        keep_r = (kr < fraction * N).astype(float)
        return self._spectral_weights(f, keep_t, keep_r)

    def _spectral_weights(self, f, wt, wr):
        """Multiply the θ-Fourier coefficients by `wt` and the Chebyshev coefficients along the
        full diameter (DCT-I by FFT of the even extension) by `wr`."""
        extra = (1,) * (f.ndim - 2)
        dt = _real_dtype(f)
        fh = jnp.fft.fft(f, axis=1) * jnp.asarray(wt, dt).reshape((1, -1) + extra)
        f1 = jnp.fft.ifft(fh, axis=1)
        f1 = f1 if jnp.iscomplexobj(f) else jnp.real(f1)
        full = jnp.concatenate([f1, self._shift(f1)[::-1]], axis=0)  # (N+1, n_theta, ...)
        ext = jnp.concatenate([full, full[-2:0:-1]], axis=0)  # even extension, length 2N
        c = jnp.fft.fft(ext, axis=0)
        back = jnp.fft.ifft(c * jnp.asarray(wr, dt).reshape((-1, 1) + extra), axis=0)[: self.n_r]
        return back if jnp.iscomplexobj(f) else jnp.real(back)

    # --------------------------------------------------------------- quadrature
    def integrate(self, f: Shaped[Array, "n_r n_theta *rest"]) -> Array:
        """``∫_D f dA`` (Clenshaw–Curtis-type in r, trapezoidal in θ)."""
        w = self.weights.astype(_real_dtype(f))
        return jnp.tensordot(w, f, axes=((0, 1), (0, 1)))

    def mean(self, f: Shaped[Array, "n_r n_theta *rest"]) -> Array:
        return self.integrate(f) / np.pi

    def boundary(self, f: Shaped[Array, "n_r n_theta *rest"]) -> Array:
        """Values on the boundary circle (the ring ``r = 1``), shape ``(n_theta, *rest)``."""
        return f[0]

    def boundary_integrate(self, f: Shaped[Array, "n_theta ..."]) -> Array:
        """``∮ f dθ`` over the Lagrangian boundary circle (trapezoidal)."""
        return jnp.sum(f, axis=0) * (2 * np.pi / self.n_theta)

    # ------------------------------------------------------------- interpolation
    def interpolate(self, f: Shaped[Array, "n_r n_theta"], points: Complex[Array, " m"]) -> Array:
        """Spectral interpolation of a scalar field to arbitrary points ``|ξ| ≤ 1``.

        Trigonometric interpolation in θ at ``θ`` and ``θ + π``, then barycentric
        Chebyshev interpolation on the full diameter.
        """
        t = self._t
        pts = jnp.asarray(points)
        shape = pts.shape
        pts = pts.reshape(-1)
        rr = jnp.abs(pts)
        th = jnp.angle(pts)
        fh = jnp.fft.fft(f, axis=1) / self.n_theta  # (n_r, n_theta)
        k = jnp.asarray(t["k"], dtype=_real_dtype(f))
        nyq = self.n_theta // 2
        wk = jnp.where(jnp.arange(self.n_theta) == nyq, 0.0, 1.0)

        def trig(theta):
            e = jnp.exp(1j * k[None, :] * theta[:, None]) * wk  # (m, n_theta)
            ny = jnp.cos(nyq * theta)[:, None] * fh[:, nyq][None, :]  # (m, n_r)
            return e @ fh.T + ny  # (m, n_r)

        v_pos = trig(th)
        v_neg = trig(th + np.pi)
        vals = jnp.concatenate([v_pos, v_neg[:, ::-1]], axis=1)  # ordered like x_0..x_N
        x = jnp.asarray(t["x"], dtype=_real_dtype(f))
        bw = jnp.asarray(t["bary"], dtype=_real_dtype(f))
        diff = rr[:, None] - x[None, :]
        hit = jnp.abs(diff) < 1e-14
        safe = jnp.where(hit, 1.0, diff)
        c = jnp.where(hit, 0.0, bw / safe)
        interp = jnp.sum(c * vals, axis=1) / jnp.sum(c, axis=1)
        exact = jnp.sum(jnp.where(hit, vals, 0.0), axis=1)
        out = jnp.where(jnp.any(hit, axis=1), exact, interp)
        out = out if jnp.iscomplexobj(f) else jnp.real(out)
        return out.reshape(shape)

    def interpolate_boundary(self, f_b: Shaped[Array, " n_theta"], theta: Float[Array, " m"]) -> Array:
        """Trigonometric interpolation of boundary values to angles `theta`."""
        t = self._t
        fh = jnp.fft.fft(f_b) / self.n_theta
        k = jnp.asarray(t["k"], dtype=_real_dtype(f_b))
        nyq = self.n_theta // 2
        wk = jnp.where(jnp.arange(self.n_theta) == nyq, 0.0, 1.0)
        th = jnp.asarray(theta)
        out = (jnp.exp(1j * k[None, :] * th[..., None]) * wk) @ fh + jnp.cos(nyq * th) * fh[nyq]
        return out if jnp.iscomplexobj(f_b) else jnp.real(out)

    def aspect_ratio(self, outline: Complex[Array, " n_theta"], n_points: int = 256) -> Array:
        """Principal-axis ratio of the boundary curve `outline` (``map.outline()``,
        ``traj.boundary[k]``), resampled spectrally to `n_points` (jittable; 1 for a circle)."""
        from .._design.losses import curve_aspect_ratio, upsample_closed_curve

        return curve_aspect_ratio(upsample_closed_curve(outline, n_points))

    def contains(self, labels) -> np.ndarray:
        """Whether each label lies in the closed unit disk ``|ξ| ≤ 1``."""
        return np.abs(np.asarray(labels)) <= 1.0

    def project_labels(self, labels):
        """Labels outside the unit disk moved radially onto its rim ``|ξ| = 1``."""
        r = jnp.abs(labels)
        return jnp.where(r > 1.0, labels / jnp.where(r > 1.0, r, 1.0), labels)

    def on_rim(self, labels, tol: float = 1e-9) -> np.ndarray:
        return np.abs(np.asarray(labels)) >= 1.0 - tol

    def mesh_lines(self, values, stride: int = 1) -> list:
        """The images of the rings (closed; every `stride`-th) and of the spokes through the
        centre (every other node pair), as complex polylines."""
        p = np.asarray(values)
        lines = [np.append(row, row[0]) for row in p[::stride]]
        nt = p.shape[1]
        lines += [np.concatenate([p[:, k], p[::-1, k + nt // 2]]) for k in range(0, nt // 2, 2 * stride)]
        return lines

    def rim_lines(self, values) -> list:
        """The image of the rim ``|ξ| = 1`` (ring 0), closed."""
        p = np.asarray(values)
        return [np.append(p[0], p[0, 0])]

    def check_field(self, f: Array, name: str, trailing: tuple[int, ...] = ()) -> None:
        """Raise a ``ValueError`` naming `name` if `f` does not live on this grid."""
        from .._core.validate import check_field_shape

        check_field_shape(self.shape, f, name, trailing, f"{self.n_r}x{self.n_theta} disk grid (n_r x n_theta)")


def _real_dtype(f):
    dt = jnp.result_type(f)
    if jnp.issubdtype(dt, jnp.complexfloating):
        return jnp.finfo(dt).dtype
    if jnp.issubdtype(dt, jnp.floating):
        return dt
    return jnp.result_type(float)


class DiskMap(AbstractMap):
    """A map of the Lagrangian unit disk into the plane, sampled at the nodes.

    **Fields:** `grid` (a :class:`DiskGrid`) and `values` (complex node positions,
    shape ``grid.shape``). Same interface as :class:`PeriodicMap` where it applies.
    """

    grid: DiskGrid
    values: Complex[Array, "n_r n_theta"]

    def wirtinger(self) -> tuple[Complex[Array, "n_r n_theta"], Complex[Array, "n_r n_theta"]]:
        return self.grid.d(self.values), self.grid.dbar(self.values)

    def resolution(self) -> Array:
        """Spectral-tail estimate of the truncation error: the decay of the top of the
        θ-Fourier and Chebyshev spectrum of the node positions, extrapolated to the grid's
        edge, relative to the size of the map (see the docs, "Converged is not resolved")."""
        from .._core.resolution import spectral_tail

        return spectral_tail(self.grid, self.values)

    def jacobian(self) -> Float[Array, "n_r n_theta 2 2"]:
        from .._core.geometry import jacobian_from_wirtinger

        return jacobian_from_wirtinger(*self.wirtinger())

    def beltrami_coefficient(self) -> Complex[Array, "n_r n_theta"]:
        fz, fzb = self.wirtinger()
        return fzb / fz

    def boundary(self) -> Complex[Array, " n_theta"]:
        """Images of the boundary nodes ``e^{iθ_k}``: the tissue boundary curve."""
        return self.values[0]

    def outline(self) -> Complex[Array, " n_theta"]:
        """The boundary curve (:meth:`boundary`): what ``fields.boundary`` saves on the disk."""
        return self.values[0]

    def boundary_curve(self, n_points: int = 256) -> Complex[Array, " m"]:
        """The boundary curve resampled at `n_points` equispaced Lagrangian angles."""
        th = jnp.linspace(0, 2 * np.pi, n_points, endpoint=False)
        return self.grid.interpolate_boundary(self.boundary(), th)

    def boundary_geometry(self):
        """``(tangent, normal, speed, curvature)`` of the boundary curve at the nodes.

        `tangent` and `normal` are complex unit vectors (normal outward for an
        orientation-preserving map), `speed` is ``|∂_θ w|`` (physical arc length per
        unit Lagrangian angle) and `curvature` the signed curvature (1 for the
        unit circle).
        """
        b = self.boundary()
        db = self.grid.partial_theta(b[None, :])[0]
        ddb = self.grid.partial_theta(db[None, :])[0]
        speed = jnp.abs(db)
        tangent = db / speed
        normal = -1j * tangent
        curvature = jnp.imag(jnp.conj(db) * ddb) / speed**3
        return tangent, normal, speed, curvature

    def interpolate(self, points: Complex[Array, " m"]) -> Complex[Array, " m"]:
        """The map evaluated at arbitrary Lagrangian points (spectral interpolation)."""
        return self.grid.interpolate(self.values, points)
