"""Maps of the periodic cell into the plane, carried as affine part + periodic part.

A map on the torus is ``f(ξ) = a ξ + b ξ̄ + h(ξ)`` with complex constants ``a, b``
and a periodic complex field ``h`` (whose mean is the translation). The affine
part is carried explicitly and never dropped: its Cartesian matrix
``[[Re(a+b), Im(b-a)], [Im(a+b), Re(a-b)]]`` is the map's macroscopic
deformation gradient, and the lattice periods of the image are ``f(ξ + L) - f(ξ) =
(a + b) L`` and ``f(ξ + iL) - f(ξ) = i (a - b) L``.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Complex, Float

from ._geometry import jacobian_from_wirtinger, wirtinger_from_jacobian
from ._grid import PeriodicGrid


class PeriodicMap(eqx.Module):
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
        from ._resolution import spectral_tail

        vals = self.values
        return spectral_tail(self.grid, self.periodic, jnp.max(jnp.abs(vals - jnp.mean(vals))))

    @property
    def affine_matrix(self) -> Float[Array, "2 2"]:
        """Cartesian matrix of the affine part (the mean deformation gradient)."""
        return jacobian_from_wirtinger(self.a, self.b)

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


def as_map(grid, w, name: str = "w"):
    """`w` itself if it is a map object (:class:`PeriodicMap`, :class:`DiskMap`), else the map
    of `grid` with node positions `w` (``grid.map(w)``), so that arrays from trajectories and
    fields plug into the statics."""
    if isinstance(w, eqx.Module):
        return w
    try:
        return grid.map(w)
    except ValueError as err:
        raise ValueError(f"`{name}`: {err}") from None
