"""Rate basis of the disk: Zernike polynomials (see ``activesolid_jax._dynamics.bases`` for the
basis interface).
"""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from .._dynamics.bases import AbstractRateBasis, _check_common
from ._grid import DiskGrid


def _zernike_radial(n: int, k: int, r):
    k = abs(k)
    out = np.zeros_like(r)
    for s in range((n - k) // 2 + 1):
        c = (-1) ** s * math.factorial(n - s) / (
            math.factorial(s) * math.factorial((n + k) // 2 - s) * math.factorial((n - k) // 2 - s))
        out = out + c * r ** (n - 2 * s)
    return out


class ZernikeRate(AbstractRateBasis):
    """Zernike polynomials on the unit disk, ``R_n^k(r) cos kθ`` and ``R_n^k(r) sin kθ`` for
    ``n ≤ max_order`` (``(N+1)(N+2)/2`` real modes, smooth at the centre)."""

    grid: DiskGrid
    modes: Array
    n_time: int
    t_span: tuple[float, float]
    components: tuple[str, ...]
    bound: float | None
    orders: tuple = eqx.field(static=True)

    def __init__(self, grid: DiskGrid, max_order: int = 2, *, n_time: int = 1, t_span=(0.0, 1.0),
                 components=("shear",), bound: float | None = None):
        if not isinstance(grid, DiskGrid):
            raise TypeError(f"ZernikeRate needs a DiskGrid, got {type(grid).__name__}")
        if int(max_order) < 0 or int(max_order) >= min(2 * grid.n_r, grid.n_theta // 2):
            raise ValueError(f"`max_order` must be in [0, {min(2 * grid.n_r, grid.n_theta // 2)}) for this grid, "
                             f"got {max_order}")
        self.n_time, self.t_span, self.components, self.bound = _check_common(n_time, t_span, components, bound)
        self.grid = grid
        r = np.asarray(grid.r)[:, None] * np.ones(grid.shape)
        th = np.asarray(grid.theta)[None, :] * np.ones(grid.shape)
        modes, orders = [], []
        for n in range(int(max_order) + 1):
            for k in range(-n, n + 1, 2):
                R = _zernike_radial(n, k, r)
                modes.append(R * (np.cos(k * th) if k >= 0 else np.sin(-k * th)))
                orders.append((n, k))
        self.modes = jnp.asarray(np.stack(modes))
        self.orders = tuple(orders)
