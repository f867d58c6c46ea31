"""The tube grid: Fourier around the circumference × Chebyshev along the axis.

Lagrangian labels ``ξ = ξ1 + i ξ2``: ``ξ1 ∈ [0, C)`` is the material arclength around the
tube (periodic, ``C = circumference``), ``ξ2 ∈ [0, H]`` the position along its axis
(``H = length``; rim 0 at ``ξ2 = 0``, rim 1 at ``ξ2 = H``). Nodes ``(j, k)`` sit at
``ξ1 = C k / n_theta`` and ``ξ2 = H (1 - cos(π j / (n_s - 1))) / 2`` (Chebyshev–Lobatto,
so rows 0 and ``n_s - 1`` are the two rims). A field has shape ``(n_s, n_theta, ...)``.

A map of the tube into the plane is a periodic strip: ``f(ξ1 + C, ξ2) = f(ξ1, ξ2) + P``
with ``P`` the image's period (the physical circumference, complex in general). A
:class:`TubeMap` stores ``P`` and the periodic part ``f - (P/C) ξ1``; rolled up with period
``P`` it is the tube in three dimensions (:meth:`TubeMap.cylinder`).
"""

from __future__ import annotations

import functools
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Complex, Float, Shaped

from .._core.domain import AbstractGrid, AbstractMap


@functools.lru_cache(maxsize=None)
def _tables(n_s: int, n_theta: int, circumference: float, length: float):
    """Host-side tables: nodes, the axial differentiation matrix, quadrature weights, the
    Chebyshev transform and the barycentric weights (cached per grid)."""
    N = n_s - 1
    j = np.arange(n_s)
    x = np.cos(np.pi * j / N)  # 1 … -1
    s = length * (1 - x) / 2  # 0 … H
    c = np.where((j == 0) | (j == N), 2.0, 1.0) * (-1.0) ** j
    X = np.tile(x, (n_s, 1)).T
    dX = X - X.T
    D = np.outer(c, 1 / c) / (dX + np.eye(n_s))
    D = D - np.diag(D.sum(axis=1))  # d/dx on the Lobatto nodes (Trefethen, Spectral Methods in MATLAB)
    Ds = -(2.0 / length) * D  # d/ds with s = H (1 - x) / 2
    # Clenshaw–Curtis weights on [-1, 1], then on [0, H]
    theta = np.pi * j / N
    w = np.zeros(n_s)
    v = np.ones(N - 1)
    if N % 2 == 0:
        w[0] = w[N] = 1.0 / (N**2 - 1)
        for k in range(1, N // 2):
            v -= 2 * np.cos(2 * k * theta[1:-1]) / (4 * k**2 - 1)
        v -= np.cos(N * theta[1:-1]) / (N**2 - 1)
    else:
        w[0] = w[N] = 1.0 / N**2
        for k in range(1, (N - 1) // 2 + 1):
            v -= 2 * np.cos(2 * k * theta[1:-1]) / (4 * k**2 - 1)
    w[1:-1] = 2 * v / N
    ws = w * length / 2
    T = np.cos(np.outer(theta, np.arange(n_s)))  # T_n(x_j)
    Tinv = np.linalg.inv(T)
    bary = (-1.0) ** j * np.where((j == 0) | (j == N), 0.5, 1.0)
    k = np.fft.fftfreq(n_theta, 1.0 / n_theta)
    return {"s": s, "x": x, "Ds": Ds, "Ds2": Ds @ Ds, "ws": ws, "T": T, "Tinv": Tinv, "bary": bary,
            "k": 2 * np.pi * k / circumference, "m": k}


class TubeGrid(AbstractGrid):
    """A tube ``[0, C) × [0, H]`` (periodic around, two rims) with ``n_s × n_theta`` nodes:
    Chebyshev–Lobatto along the axis, equispaced around (module docs).

    **Arguments:**

    - `n_s`: nodes along the axis, the two rims included (≥ 4).
    - `n_theta`: nodes around (even, ≥ 8).
    - `circumference`: the Lagrangian circumference ``C`` (length units; default ``2π``).
    - `length`: the Lagrangian length ``H`` along the axis (length units; default ``2π``).

    **Units.** Labels are material lengths: arclength around and position along the axis.
    """

    n_s: int = eqx.field(static=True)
    n_theta: int = eqx.field(static=True)
    circumference: float = eqx.field(static=True)
    length: float = eqx.field(static=True)
    n_rims: ClassVar[int] = 2

    def __init__(self, n_s: int, n_theta: int, circumference: float = 2 * np.pi, length: float = 2 * np.pi):
        for name, v in (("n_s", n_s), ("n_theta", n_theta)):
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool):
                raise TypeError(f"TubeGrid: `{name}` must be an int, got {type(v).__name__}")
        if n_s < 4:
            raise ValueError(f"TubeGrid: `n_s` must be >= 4, got {n_s}")
        if n_theta < 8 or n_theta % 2:
            raise ValueError(f"TubeGrid: `n_theta` must be an even integer >= 8, got {n_theta}")
        for name, v in (("circumference", circumference), ("length", length)):
            v = float(v)
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"TubeGrid: `{name}` must be positive and finite, got {v}")
        self.n_s, self.n_theta = int(n_s), int(n_theta)
        self.circumference, self.length = float(circumference), float(length)

    # ------------------------------------------------------------------ geometry
    @property
    def _t(self):
        return _tables(self.n_s, self.n_theta, self.circumference, self.length)

    @property
    def shape(self) -> tuple[int, int]:
        return (self.n_s, self.n_theta)

    @property
    def spectral_modes(self) -> int:
        return min(self.n_s - 1, self.n_theta // 2)

    @property
    def s(self) -> Float[Array, " n_s"]:
        """Axial node positions ``ξ2`` (``0`` … ``H``)."""
        return jnp.asarray(self._t["s"])

    @property
    def theta(self) -> Float[Array, " n_theta"]:
        """Angular node positions ``2π ξ1 / C``."""
        return jnp.asarray(2 * np.pi * np.arange(self.n_theta) / self.n_theta)

    @property
    def xi(self) -> Complex[Array, "n_s n_theta"]:
        x1 = self.circumference * np.arange(self.n_theta) / self.n_theta
        return jnp.asarray(x1[None, :] + 1j * self._t["s"][:, None])

    @property
    def weights(self) -> Float[Array, "n_s n_theta"]:
        """Quadrature weights: Clenshaw–Curtis along the axis × trapezoid around."""
        return jnp.asarray(np.outer(self._t["ws"], np.full(self.n_theta, self.circumference / self.n_theta)))

    @property
    def area(self) -> float:
        return self.circumference * self.length

    def metadata(self) -> dict:
        return {"grid_kind": "tube", "n_s": int(self.n_s), "n_theta": int(self.n_theta),
                "circumference": float(self.circumference), "length": float(self.length)}

    def map(self, values: Complex[Array, "n_s n_theta"], period=None) -> "TubeMap":
        """The :class:`TubeMap` with node positions `values`; its `period` ``P`` is given, or
        fitted as the sawtooth that leaves the periodic part without a θ-Nyquist component
        (exact for the solvers' own maps, whose periodic parts are band-limited)."""
        v = jnp.asarray(values)
        self.check_field(v, "values")
        v = v.astype(jnp.result_type(v.dtype, 1j))
        x1 = self.xi.real
        if period is None:
            sign = (-1.0) ** np.arange(self.n_theta)
            period = jnp.sum(v * sign) / jnp.sum(x1 * sign) * self.circumference
        period = jnp.asarray(period, v.dtype)
        return TubeMap(self, period, v - (period / self.circumference) * x1)

    # ------------------------------------------------------------------ operators
    def _fourier(self, f, order: int):
        fh = jnp.fft.fft(f, axis=1)
        k = jnp.asarray(self._t["k"]).reshape((1, -1) + (1,) * (f.ndim - 2))
        mult = (1j * k) ** order
        if order % 2:  # odd derivatives of the Nyquist mode are not resolved
            mult = jnp.where(jnp.abs(jnp.asarray(self._t["m"])).reshape(k.shape) == self.n_theta // 2, 0.0, mult)
        out = jnp.fft.ifft(fh * mult, axis=1)
        return out if jnp.iscomplexobj(f) else jnp.real(out)

    def _axial(self, f, D):
        return jnp.einsum("ij,j...->i...", jnp.asarray(D, dtype=jnp.result_type(f.dtype, 1.0)), f)

    def partial(self, f: Shaped[Array, "n_s n_theta *rest"], axis: int) -> Array:
        """``∂f/∂ξ1`` (`axis` 0: around, Fourier) or ``∂f/∂ξ2`` (`axis` 1: along, Chebyshev)."""
        f = jnp.asarray(f)
        return self._fourier(f, 1) if axis == 0 else self._axial(f, self._t["Ds"])

    def d(self, f):
        return 0.5 * (self.partial(f, 0) - 1j * self.partial(f, 1))

    def dbar(self, f):
        return 0.5 * (self.partial(f, 0) + 1j * self.partial(f, 1))

    def gradient(self, f):
        return jnp.stack([self.partial(f, 0), self.partial(f, 1)], -1)

    def jacobian(self, u):
        return jnp.stack([self.partial(u, 0), self.partial(u, 1)], -1)

    def divergence(self, v):
        return self.partial(v[..., 0], 0) + self.partial(v[..., 1], 1)

    def tensor_divergence(self, t):
        return self.partial(t[..., 0], 0) + self.partial(t[..., 1], 1)

    def laplacian(self, f):
        f = jnp.asarray(f)
        return self._fourier(f, 2) + self._axial(f, self._t["Ds2"])

    def nyquist(self, f):
        """The θ-Nyquist component ``(-1)^k ⟨(-1)^k f⟩`` of `f` on every ring."""
        f = jnp.asarray(f)
        sign = jnp.asarray((-1.0) ** np.arange(self.n_theta)).reshape((1, -1) + (1,) * (f.ndim - 2))
        return sign * jnp.mean(f * sign, axis=1, keepdims=True)

    def integrate(self, f):
        f = jnp.asarray(f)
        w = self.weights.reshape(self.shape + (1,) * (f.ndim - 2))
        return jnp.sum(f * w, axis=(0, 1))

    def mean(self, f):
        return self.integrate(f) / self.area

    def dealias(self, f, fraction: float = 2.0 / 3.0):
        """`f` without the Fourier modes above `fraction` of ``n_theta / 2`` and the Chebyshev
        coefficients above `fraction` of ``n_s``."""
        f = jnp.asarray(f)
        m = np.abs(self._t["m"])
        keep_m = jnp.asarray(m <= fraction * (self.n_theta // 2)).reshape((1, -1) + (1,) * (f.ndim - 2))
        fh = jnp.fft.fft(f, axis=1) * keep_m
        out = jnp.fft.ifft(fh, axis=1)
        out = out if jnp.iscomplexobj(f) else jnp.real(out)
        keep_n = (np.arange(self.n_s) <= fraction * (self.n_s - 1)).astype(float)
        P = self._t["T"] @ (keep_n[:, None] * self._t["Tinv"])
        return self._axial(out, P)

    def interpolate(self, f, points):
        """Spectral interpolation of `f` at labels `points` (complex, any shape; ``ξ1`` taken
        modulo ``C``, ``ξ2`` in ``[0, H]``): trigonometric around, barycentric along."""
        f = jnp.asarray(f)
        pts = jnp.asarray(points)
        shape = pts.shape
        pts = pts.reshape(-1)
        t = self._t
        x = 1 - 2 * pts.imag / self.length  # Chebyshev variable
        xn = jnp.asarray(t["x"])
        diff = x[:, None] - xn[None, :]
        exact = jnp.abs(diff) < 1e-14
        wb = jnp.asarray(t["bary"]) / jnp.where(exact, 1.0, diff)
        wb = jnp.where(jnp.any(exact, axis=1, keepdims=True), exact.astype(wb.dtype), wb)
        L = wb / jnp.sum(wb, axis=1, keepdims=True)  # (m, n_s)
        n = self.n_theta
        fh = jnp.fft.fft(f, axis=1) / n  # (n_s, n)
        m = jnp.asarray(t["m"])
        phase = jnp.exp(1j * 2 * np.pi * jnp.outer(pts.real / self.circumference, m))  # (m, n)
        # the Nyquist mode as a cosine (a real interpolant of real data)
        nyq = jnp.cos(np.pi * n * pts.real[:, None] / self.circumference)
        trig = jnp.where(jnp.abs(m) == n // 2, nyq, phase)
        out = jnp.einsum("mj,jk,mk->m", L, fh, trig)
        out = out if jnp.iscomplexobj(f) else jnp.real(out)
        return out.reshape(shape)

    def aspect_ratio(self, outline, n_points: int | None = None) -> Array:
        """Length over circumference of a deformed tube from its outline (``map.outline()``:
        the two rims and the period): the distance between the rims' mean positions across
        the period's direction, over ``|P|``."""
        o = jnp.asarray(outline)
        n = self.n_theta
        P = o[2 * n]
        d = jnp.mean(o[n:2 * n]) - jnp.mean(o[:n])
        return jnp.abs(jnp.imag(d * jnp.conj(P))) / jnp.abs(P) ** 2

    def check_field(self, f: Array, name: str, trailing: tuple[int, ...] = ()) -> None:
        from .._core.validate import check_field_shape

        check_field_shape(self.shape, f, name, trailing, f"{self.n_s}x{self.n_theta} tube grid")

    def contains(self, labels) -> np.ndarray:
        """Whether each label lies on the tube (``0 ≤ ξ2 ≤ H``; ``ξ1`` is periodic)."""
        y = np.imag(np.asarray(labels))
        return (y >= 0) & (y <= self.length)

    def project_labels(self, labels):
        """Labels beyond a rim moved along the axis onto it (``ξ2`` clipped to ``[0, H]``)."""
        return jnp.real(labels) + 1j * jnp.clip(jnp.imag(labels), 0.0, self.length)

    def on_rim(self, labels, tol: float = 1e-9) -> np.ndarray:
        y = np.imag(np.asarray(labels))
        return (y <= tol * self.length) | (y >= (1.0 - tol) * self.length)

    def mesh_lines(self, values, stride: int = 1) -> list:
        """Rings around (every `stride`-th) and axial lines (every other), in the unrolled
        strip; the rings close over one period when `values` are a :class:`TubeMap`'s."""
        p = np.asarray(values.values if isinstance(values, TubeMap) else values)
        per = None if not isinstance(values, TubeMap) else complex(values.period)
        rings = [np.append(r, r[0] + per) if per is not None else r for r in p[::stride]]
        return rings + [p[:, k] for k in range(0, self.n_theta, 2 * stride)]

    def rim_lines(self, values) -> list:
        p = np.asarray(values.values if isinstance(values, TubeMap) else values)
        return [p[0], p[-1]]


class TubeMap(AbstractMap):
    """A map of the tube into the plane, a periodic strip: ``f = (P/C) ξ1 + h`` with ``h``
    periodic around (module docs).

    **Fields:** `grid`; `period` ``P`` (complex scalar: the image of one turn); `periodic`
    (``h`` at the nodes).
    """

    grid: TubeGrid
    period: Complex[Array, ""]
    periodic: Complex[Array, "n_s n_theta"]

    @property
    def values(self) -> Complex[Array, "n_s n_theta"]:
        return self.periodic + (self.period / self.grid.circumference) * self.grid.xi.real

    def fold(self, d):
        """``d - n P`` with ``n`` the nearest integer to ``Re(d / P)``: a pull-back gives the
        coordinate around modulo the circumference (a seam), and the model's own period at
        the frame folds the difference, so that the data need no unwrapping."""
        n = jax.lax.stop_gradient(jnp.round(jnp.real(d / self.period)))
        return d - n * self.period

    def wirtinger(self):
        a = self.period / self.grid.circumference
        return 0.5 * a + self.grid.d(self.periodic), 0.5 * a + self.grid.dbar(self.periodic)

    def jacobian(self) -> Float[Array, "n_s n_theta 2 2"]:
        a = self.period / self.grid.circumference
        d1 = a + self.grid.partial(self.periodic, 0)
        d2 = self.grid.partial(self.periodic, 1)
        return jnp.stack([jnp.stack([d1.real, d2.real], -1), jnp.stack([d1.imag, d2.imag], -1)], -2)

    def resolution(self) -> Array:
        from .._core.resolution import spectral_tail

        return spectral_tail(self.grid, self.periodic, jnp.max(jnp.abs(self.values - jnp.mean(self.values))))

    def outline(self) -> Complex[Array, " k"]:
        """The two rims and the period: ``(2 n_theta + 1,)``, rim 0, rim 1, ``P``."""
        v = self.values
        return jnp.concatenate([v[0], v[-1], self.period[None]])

    def interpolate(self, points):
        pts = jnp.asarray(points)
        return self.grid.interpolate(self.periodic, pts) + (self.period / self.grid.circumference) * pts.real

    def cylinder(self) -> Float[Array, "n_s n_theta 3"]:
        """The tube in three dimensions: the strip rolled up with its period ``P``
        (circumference ``|P|``, axis across ``P``)."""
        v = self.values
        P = self.period
        u = v * jnp.conj(P) / jnp.abs(P)  # rotate P onto the real axis
        R = jnp.abs(P) / (2 * np.pi)
        phi = 2 * np.pi * u.real / jnp.abs(P)
        return jnp.stack([R * jnp.cos(phi), R * jnp.sin(phi), u.imag], -1)
