"""Rate basis of the torus: Fourier modes (see ``activesolid_jax._dynamics.bases`` for the basis
interface).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from .._dynamics.bases import AbstractRateBasis, _check_common
from ._grid import PeriodicGrid


class FourierRate(AbstractRateBasis):
    """Fourier modes on the torus: ``1, cos(k·ξ), sin(k·ξ)`` for ``|k_x|, |k_y| ≤ max_mode``
    (wavenumbers ``2π k/L``, one of each ``±k`` pair), ``(2 max_mode + 1)²`` real modes."""

    grid: PeriodicGrid
    modes: Array
    n_time: int
    t_span: tuple[float, float]
    components: tuple[str, ...]
    bound: float | None
    wavevectors: tuple = eqx.field(static=True)

    def __init__(self, grid: PeriodicGrid, max_mode: int = 1, *, n_time: int = 1, t_span=(0.0, 1.0),
                 components=("shear",), bound: float | None = None):
        if not isinstance(grid, PeriodicGrid):
            raise TypeError(f"FourierRate needs a PeriodicGrid, got {type(grid).__name__}")
        if int(max_mode) < 0 or 2 * int(max_mode) >= grid.n:
            raise ValueError(f"`max_mode` must be in [0, n/2) = [0, {grid.n // 2}), got {max_mode}")
        self.n_time, self.t_span, self.components, self.bound = _check_common(n_time, t_span, components, bound)
        self.grid = grid
        K = int(max_mode)
        X, Y = np.real(np.asarray(grid.xi)), np.imag(np.asarray(grid.xi))
        q = 2 * np.pi / grid.length
        modes, ks = [np.ones(grid.shape)], [(0, 0, 0)]
        for kx in range(-K, K + 1):
            for ky in range(-K, K + 1):
                if not (kx > 0 or (kx == 0 and ky > 0)):  # one of each ±k pair
                    continue
                ph = q * (kx * X + ky * Y)
                modes += [np.cos(ph), np.sin(ph)]
                ks += [(kx, ky, 0), (kx, ky, 1)]
        self.modes = jnp.asarray(np.stack(modes))
        self.wavevectors = tuple(ks)
