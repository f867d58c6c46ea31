"""Rate basis of the tube: Fourier modes around × Legendre polynomials along the axis (see
``activesolid_jax._dynamics.bases`` for the basis interface)."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from .._dynamics.bases import AbstractRateBasis, _check_common
from ._grid import TubeGrid


class TubeRate(AbstractRateBasis):
    """``P_n(2ξ2/H - 1) cos(k 2πξ1/C)`` and ``… sin(k 2πξ1/C)`` for ``n + k ≤ max_order``
    (``k ≥ 0`` the wavenumber around, ``n`` the Legendre degree along the axis):
    ``(N+1)(N+2)/2`` cosine modes and ``N(N+1)/2`` sine modes. Orders ``(n, k)``, the sine
    modes with ``k < 0``."""

    grid: TubeGrid
    modes: Array
    n_time: int
    t_span: tuple[float, float]
    components: tuple[str, ...]
    bound: float | None
    orders: tuple = eqx.field(static=True)

    def __init__(self, grid: TubeGrid, max_order: int = 2, *, n_time: int = 1, t_span=(0.0, 1.0),
                 components=("shear",), bound: float | None = None):
        if not isinstance(grid, TubeGrid):
            raise TypeError(f"TubeRate needs a TubeGrid, got {type(grid).__name__}")
        top = min(grid.n_s - 1, grid.n_theta // 2)
        if not (0 <= int(max_order) < top):
            raise ValueError(f"`max_order` must be in [0, {top}) for this grid, got {max_order}")
        self.n_time, self.t_span, self.components, self.bound = _check_common(n_time, t_span, components, bound)
        self.grid = grid
        x = 2 * np.asarray(grid.s) / grid.length - 1
        th = np.asarray(grid.theta)
        modes, orders = [], []
        for n in range(int(max_order) + 1):
            Pn = np.polynomial.legendre.Legendre.basis(n)(x)[:, None]
            for k in range(0, int(max_order) - n + 1):
                modes.append(Pn * np.cos(k * th)[None, :])
                orders.append((n, k))
                if k > 0:
                    modes.append(Pn * np.sin(k * th)[None, :])
                    orders.append((n, -k))
        self.modes = jnp.asarray(np.stack(modes))
        self.orders = tuple(orders)
