"""Periodic grids and their spectral operators.

Conventions (docs/theory.md §1): complex coordinate ``ξ = ξ1 + i ξ2``, Wirtinger
derivatives ``∂ = (∂1 - i∂2)/2`` and ``∂̄ = (∂1 + i∂2)/2``, ``Δ = 4∂∂̄``. Fields are
plain arrays: a scalar field has shape ``grid.shape``, a vector field
``(*grid.shape, 2)`` and a tensor field ``(*grid.shape, 2, 2)`` in Cartesian
components, axis 0 along ξ1 and axis 1 along ξ2 (``indexing="ij"``).
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Complex, Float, Shaped

from .._core.domain import AbstractGrid, AbstractMap
from .._core.geometry import jacobian_from_wirtinger, wirtinger_from_jacobian


class PeriodicGrid(AbstractGrid):
    """A square periodic cell ``[0, length)²`` with ``n × n`` equispaced nodes.

    Node ``(i, j)`` sits at ``ξ = (i + i·j) · length / n`` (complex notation).
    The grid is a static object: its fields are Python numbers, so it can be closed
    over or passed to jitted functions without retracing for equal grids.

    **Arguments:**

    - `n`: nodes per side; an even integer ≥ 4.
    - `length`: the period (side of the cell) in Lagrangian length units.
    """

    n: int = eqx.field(static=True)
    n_rims: ClassVar[int] = 0
    length: float = eqx.field(static=True)

    def __init__(self, n: int, length: float = 2 * np.pi):
        if not isinstance(n, (int, np.integer)) or isinstance(n, bool):
            raise TypeError(f"PeriodicGrid: `n` must be an int, got {type(n).__name__}")
        if n < 4 or n % 2:
            raise ValueError(f"PeriodicGrid: `n` must be an even integer >= 4, got {n}")
        length = float(length)
        if not np.isfinite(length) or length <= 0:
            raise ValueError(f"PeriodicGrid: `length` must be positive and finite, got {length}")
        self.n = int(n)
        self.length = length

    # ------------------------------------------------------------------ geometry
    @property
    def spectral_modes(self) -> int:
        """Resolved wavenumbers along the least-resolved direction (``n // 2``); sets the
        bands of the resolution estimate."""
        return self.n // 2

    @property
    def shape(self) -> tuple[int, int]:
        return (self.n, self.n)

    @property
    def spacing(self) -> float:
        return self.length / self.n

    @property
    def cell_area(self) -> float:
        """Lagrangian area of one node's quadrature cell, ``(length/n)²``."""
        return self.spacing**2

    @property
    def xi(self) -> Complex[Array, "n n"]:
        """Complex node positions ξ."""
        x = jnp.arange(self.n) * self.spacing
        return x[:, None] + 1j * x[None, :]

    @property
    def wavenumbers(self) -> tuple[Float[Array, "n n"], Float[Array, "n n"]]:
        """Angular wavenumbers ``(k1, k2)`` on the FFT layout, Nyquist mode set to 0.

        Zeroing the Nyquist mode in derivatives keeps real fields real and makes
        the discrete derivatives exact transposes of each other up to sign.
        """
        k = np.fft.fftfreq(self.n, d=1.0 / self.n)
        k[self.n // 2] = 0.0
        k = 2 * np.pi / self.length * k
        return jnp.asarray(k[:, None] * np.ones(self.n)[None, :]), jnp.asarray(
            np.ones(self.n)[:, None] * k[None, :]
        )

    # ----------------------------------------------------------------- operators
    def symbol_d(self) -> Complex[Array, "n n"]:
        """Fourier symbol of ``∂``: ``(i k1 + k2)/2``."""
        k1, k2 = self.wavenumbers
        return (1j * k1 + k2) / 2

    def symbol_dbar(self) -> Complex[Array, "n n"]:
        """Fourier symbol of ``∂̄``: ``(i k1 - k2)/2``."""
        k1, k2 = self.wavenumbers
        return (1j * k1 - k2) / 2

    def symbol_beurling(self) -> Complex[Array, "n n"]:
        """Fourier symbol of the Beurling transform ``S = ∂/∂̄``, set to 0 at k = 0.

        Nyquist modes, where the derivative symbols are zeroed, also get 0.
        """
        d, db = self.symbol_d(), self.symbol_dbar()
        zero = (jnp.abs(db) == 0) | ~self.resolved_mask()
        return jnp.where(zero, 0.0, d / jnp.where(zero, 1.0, db))

    def resolved_mask(self) -> Array:
        """Boolean mask of the modes that are not Nyquist in either direction."""
        idx = np.arange(self.n) != self.n // 2
        return jnp.asarray(idx[:, None] & idx[None, :])

    def fft(self, f: Shaped[Array, "n n *rest"]) -> Array:
        return jnp.fft.fft2(f, axes=(0, 1))

    def ifft(self, f: Shaped[Array, "n n *rest"]) -> Array:
        return jnp.fft.ifft2(f, axes=(0, 1))

    def _apply(self, symbol: Array, f: Array) -> Array:
        extra = (None,) * (f.ndim - 2)
        out = self.ifft(symbol[(...,) + extra] * self.fft(f))
        return out

    def d(self, f: Shaped[Array, "n n"]) -> Complex[Array, "n n"]:
        """``∂f`` of a periodic (real or complex) field."""
        return self._apply(self.symbol_d(), f)

    def dbar(self, f: Shaped[Array, "n n"]) -> Complex[Array, "n n"]:
        """``∂̄f`` of a periodic (real or complex) field."""
        return self._apply(self.symbol_dbar(), f)

    def partial(self, f: Float[Array, "n n *rest"], axis: int) -> Float[Array, "n n *rest"]:
        """Real partial derivative ``∂f/∂ξ_{axis+1}`` of a real periodic field."""
        k = self.wavenumbers[axis]
        return jnp.real(self._apply(1j * k, f))

    def gradient(self, f: Float[Array, "n n"]) -> Float[Array, "n n 2"]:
        """Gradient of a real scalar field, shape ``(*grid.shape, 2)``."""
        fh = self.fft(f)
        k1, k2 = self.wavenumbers
        return jnp.stack(
            [jnp.real(self.ifft(1j * k1 * fh)), jnp.real(self.ifft(1j * k2 * fh))], axis=-1
        )

    def jacobian(self, u: Float[Array, "n n 2"]) -> Float[Array, "n n 2 2"]:
        """Cartesian Jacobian ``J[..., a, b] = ∂u_a/∂ξ_b`` of a periodic vector field."""
        uh = self.fft(u)
        k1, k2 = self.wavenumbers
        d1 = jnp.real(self.ifft(1j * k1[..., None] * uh))
        d2 = jnp.real(self.ifft(1j * k2[..., None] * uh))
        return jnp.stack([d1, d2], axis=-1)

    def divergence(self, v: Float[Array, "n n 2"]) -> Float[Array, "n n"]:
        """Divergence ``∂_a v_a`` of a real vector field."""
        k1, k2 = self.wavenumbers
        vh = self.fft(v)
        return jnp.real(self.ifft(1j * k1 * vh[..., 0] + 1j * k2 * vh[..., 1]))

    def tensor_divergence(self, t: Float[Array, "n n 2 2"]) -> Float[Array, "n n 2"]:
        """Row divergence ``∂_b T_ab`` of a tensor field (force density of a stress)."""
        k1, k2 = self.wavenumbers
        th = self.fft(t)
        return jnp.real(self.ifft(1j * k1[..., None] * th[..., 0] + 1j * k2[..., None] * th[..., 1]))

    def laplacian(self, f: Shaped[Array, "n n"]) -> Array:
        """``Δf``; keeps the dtype class (real in, real out)."""
        k1, k2 = self.wavenumbers
        out = self._apply(-(k1**2 + k2**2), f)
        return out if jnp.iscomplexobj(f) else jnp.real(out)

    def inverse_laplacian(self, f: Shaped[Array, "n n"]) -> Array:
        """The zero-mean solution ``u`` of ``Δu = f - mean(f)``."""
        k1, k2 = self.wavenumbers
        k2sum = k1**2 + k2**2
        sym = jnp.where(k2sum == 0, 0.0, -1.0 / jnp.where(k2sum == 0, 1.0, k2sum))
        out = self._apply(sym, f)
        return out if jnp.iscomplexobj(f) else jnp.real(out)

    def inverse_dbar(self, f: Shaped[Array, "n n"]) -> Complex[Array, "n n"]:
        """The zero-mean periodic ``h`` with ``∂̄h = f - mean(f)``."""
        db = self.symbol_dbar()
        zero = (jnp.abs(db) == 0) | ~self.resolved_mask()
        return self._apply(jnp.where(zero, 0.0, 1.0 / jnp.where(zero, 1.0, db)), f)

    def dealias(self, f: Shaped[Array, "n n *rest"], fraction: float = 2.0 / 3.0) -> Array:
        """Apply the 2/3-rule filter: zero all modes with ``|k_i| > fraction · n/2`` (in index
        units; default ``n/3``).

        Use it on a product of band-limited fields to remove the aliased part.
        """
        k = np.abs(np.fft.fftfreq(self.n, d=1.0 / self.n))
        keep = k <= fraction * self.n / 2
        mask = jnp.asarray(keep[:, None] & keep[None, :])
        extra = (None,) * (f.ndim - 2)
        out = self.ifft(mask[(...,) + extra] * self.fft(f))
        return out if jnp.iscomplexobj(f) else jnp.real(out)

    def product(self, a: Shaped[Array, "n n"], b: Shaped[Array, "n n"]) -> Array:
        """Dealiased product ``a·b`` (2/3-rule)."""
        return self.dealias(a * b)

    def integrate(self, f: Shaped[Array, "n n *rest"]) -> Array:
        """``∫ f dξ`` over the cell (trapezoidal rule, spectrally accurate)."""
        return jnp.sum(f, axis=(0, 1)) * self.cell_area

    def mean(self, f: Shaped[Array, "n n *rest"]) -> Array:
        return jnp.mean(f, axis=(0, 1))

    def metadata(self) -> dict:
        """The grid as plain data (the one format of every file: ``grid_from_metadata``)."""
        return {"grid_kind": "torus", "n": int(self.n), "length": float(self.length)}

    def map(self, values: Complex[Array, "n n"], periods=None):
        """The :class:`PeriodicMap` whose node positions are `values` (e.g. ``traj.w[k]`` of a
        trajectory): ``values = a ξ + b ξ̄ + periodic``.

        The affine part is exact from `periods` ``(P1, P2)``, the images of the lattice
        vectors ``L`` and ``iL`` (``traj.boundary[k]`` on the torus): ``a + b = P1/L``,
        ``a - b = P2/(iL)``. Without them it is the least-squares fit that leaves the
        periodic part with the least content on the Nyquist lines, where the sawtooth of the
        non-periodic ``ξ`` is and a resolved map is not: exact for the solvers' maps (whose
        Nyquist content is zero), and to the truncation error for other data.
        """
        v = jnp.asarray(values)
        self.check_field(v, "values")
        v = v.astype(jnp.result_type(v.dtype, 1j))
        xi = self.xi.astype(v.dtype)
        if periods is not None:
            P = jnp.asarray(periods, v.dtype)
            if P.shape != (2,):
                raise ValueError(f"`periods` must be the two complex periods (P1, P2), got shape {P.shape}")
            s, d = P[0] / self.length, P[1] / (1j * self.length)
            a, b = (s + d) / 2, (s - d) / 2
        else:
            def high(f):  # the Nyquist lines: the sawtooth of ξ is there, a resolved map is not
                return f - self.dealias(f, 1.0 - 1.0 / self.n)

            basis = [xi, 1j * xi, jnp.conj(xi), 1j * jnp.conj(xi)]
            hb = jnp.stack([high(f).ravel() for f in basis])
            A = jnp.real(jnp.conj(hb) @ hb.T)
            r = jnp.real(jnp.conj(hb) @ high(v).ravel())
            x = jnp.linalg.solve(A, r)
            a, b = x[0] + 1j * x[1], x[2] + 1j * x[3]
        return PeriodicMap(self, a, b, v - a * xi - b * jnp.conj(xi))

    def interpolate(self, f: Shaped[Array, "n n"], points: Complex[Array, "..."]) -> Array:
        """Spectral (trigonometric) interpolation of a periodic field to arbitrary points ``ξ``
        (complex; any shape, periodic images allowed): the Fourier series of the node values,
        the Nyquist modes split symmetrically so that a real field interpolates to real values.
        Exact at the nodes; differentiable in `f` and in `points`."""
        f = jnp.asarray(f)
        self.check_field(f, "f")
        pts = jnp.asarray(points)
        shape = pts.shape
        pts = pts.reshape(-1)
        rdt = jnp.real(f).dtype
        fh = jnp.fft.fft2(f) / (self.n * self.n)
        k = jnp.asarray(np.fft.fftfreq(self.n, 1.0 / self.n), rdt)
        nyq = self.n // 2
        q = 2 * np.pi / self.length

        def waves(x):  # (m, n) with the Nyquist column as cos(nyq q x)
            e = jnp.exp(1j * q * x[:, None] * k[None, :])
            return e.at[:, nyq].set(jnp.cos(nyq * q * x))

        ex, ey = waves(jnp.real(pts).astype(rdt)), waves(jnp.imag(pts).astype(rdt))
        out = jnp.einsum("ab,ma,mb->m", fh, ex, ey)
        out = out if jnp.iscomplexobj(f) else jnp.real(out)
        return out.reshape(shape)

    def aspect_ratio(self, outline: Complex[Array, " 2"], n_points: int | None = None) -> Array:
        """``|P1| / |P2|``, the ratio of the lengths of the two periods `outline`
        (``map.outline()``, ``traj.boundary[k]``) of the deformed cell (jittable). The periods
        are exact: `n_points` (the resampling of a boundary curve on the disk) has no role here."""
        per = jnp.asarray(outline)
        return jnp.abs(per[0]) / jnp.abs(per[1])

    def check_field(self, f: Array, name: str, trailing: tuple[int, ...] = ()) -> None:
        """Raise a ``ValueError`` naming `name` if `f` does not live on this grid."""
        from .._core.validate import check_field_shape

        check_field_shape(self.shape, f, name, trailing, f"{self.n}x{self.n} grid")

    def contains(self, labels) -> np.ndarray:
        """Every label lies on the torus (labels are taken modulo the period)."""
        return np.ones(np.shape(labels), bool)

    def mesh_lines(self, values, stride: int = 1) -> list:
        """The images of the grid lines ``ξ2 = const`` and ``ξ1 = const`` (every `stride`-th),
        as complex polylines (periodic images not drawn)."""
        p = np.asarray(values)[::stride, ::stride]
        return list(p) + list(p.T)

    def rim_lines(self, values) -> list:
        """The torus has no rim."""
        return []



class PeriodicMap(AbstractMap):
    """``f(ξ) = a ξ + b ξ̄ + periodic(ξ)`` sampled on a :class:`PeriodicGrid`.

    **Fields:**

    - `grid`: the Lagrangian grid.
    - `a`, `b`: complex scalars, the affine part (coefficients of ξ and ξ̄).
    - `periodic`: complex array of shape ``grid.shape``.
    """

    grid: PeriodicGrid
    a: Complex[Array, ""]
    b: Complex[Array, ""]
    periodic: Complex[Array, "n n"]

    @property
    def values(self) -> Complex[Array, "n n"]:
        """Node positions ``f(ξ)`` (complex)."""
        xi = self.grid.xi
        return self.a * xi + self.b * jnp.conj(xi) + self.periodic

    @property
    def affine(self) -> tuple[Complex[Array, ""], Complex[Array, ""]]:
        return self.a, self.b

    def resolution(self) -> Array:
        """Spectral-tail estimate of the truncation error: the decay of the top of the
        spectrum of the periodic part, extrapolated to the grid's edge, relative to the size
        of the map (see the docs, "Converged is not resolved")."""
        from .._core.resolution import spectral_tail

        vals = self.values
        return spectral_tail(self.grid, self.periodic, jnp.max(jnp.abs(vals - jnp.mean(vals))))

    @property
    def affine_matrix(self) -> Float[Array, "2 2"]:
        """Cartesian matrix of the affine part (the mean deformation gradient)."""
        return jacobian_from_wirtinger(self.a, self.b)

    def interpolate(self, points: Complex[Array, "..."]) -> Complex[Array, "..."]:
        """The map at arbitrary labels ``ξ`` (complex, any shape): the affine part exactly and the
        periodic part by spectral interpolation (:meth:`PeriodicGrid.interpolate`)."""
        pts = jnp.asarray(points)
        return self.a * pts + self.b * jnp.conj(pts) + self.grid.interpolate(self.periodic, pts)

    def outline(self) -> Complex[Array, " 2"]:
        """The two periods ``(P1, P2)`` (:attr:`periods`): what ``fields.boundary`` saves on the torus."""
        return jnp.stack(self.periods)

    @property
    def periods(self) -> tuple[Complex[Array, ""], Complex[Array, ""]]:
        """Images of the two lattice vectors: ``f(ξ+L) - f(ξ)`` and ``f(ξ+iL) - f(ξ)``."""
        L = self.grid.length
        return (self.a + self.b) * L, 1j * (self.a - self.b) * L

    def wirtinger(self) -> tuple[Complex[Array, "n n"], Complex[Array, "n n"]]:
        """``(∂f, ∂̄f)`` at the nodes (spectral)."""
        return self.a + self.grid.d(self.periodic), self.b + self.grid.dbar(self.periodic)

    def jacobian(self) -> Float[Array, "n n 2 2"]:
        """Cartesian Jacobian ``∂f_a/∂ξ_b`` at the nodes."""
        return jacobian_from_wirtinger(*self.wirtinger())

    def beltrami_coefficient(self) -> Complex[Array, "n n"]:
        """``μ_f = ∂̄f / ∂f``."""
        fz, fzb = self.wirtinger()
        return fzb / fz

    @classmethod
    def from_affine_matrix(cls, grid: PeriodicGrid, F: Float[Array, "2 2"], periodic=None) -> "PeriodicMap":
        a, b = wirtinger_from_jacobian(jnp.asarray(F))
        if periodic is None:
            periodic = jnp.zeros(grid.shape, dtype=jnp.result_type(a))
        return cls(grid, a, b, periodic)

    @classmethod
    def from_displacement(
        cls, grid: PeriodicGrid, F: Float[Array, "2 2"], u: Float[Array, "n n 2"]
    ) -> "PeriodicMap":
        """``w(ξ) = F ξ + u(ξ)`` with a periodic real displacement ``u``."""
        return cls.from_affine_matrix(grid, F, u[..., 0] + 1j * u[..., 1])

    def compose_linear(self, A: Float[Array, "2 2"]) -> "PeriodicMap":
        """The map ``ξ ↦ A f(ξ)`` for a constant real 2×2 matrix ``A``."""
        pa, pb = wirtinger_from_jacobian(jnp.asarray(A))  # A v = pa v + pb v̄

        def lin(v):
            return pa * v + pb * jnp.conj(v)

        # A(aξ + bξ̄) = (pa a + pb b̄) ξ + (pa b + pb ā) ξ̄
        a = pa * self.a + pb * jnp.conj(self.b)
        b = pa * self.b + pb * jnp.conj(self.a)
        return PeriodicMap(self.grid, a, b, lin(self.periodic))
