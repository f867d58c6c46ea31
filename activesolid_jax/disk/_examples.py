"""Ready-made inverse problem on the disk: shape design."""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array

from .._dynamics.dynamics import ActiveSolid, integrate
from .._design.losses import boundary_error, boundary_loss
from .._core.statics import isothermal_coordinates
from ._domain import DYNAMICS_RESIDUAL_TOL
from ._options import DiskOptions
from ._grid import DiskGrid


class ShapeDesign(eqx.Module):
    """Inverse design of a tissue shape: the drive ``m(ξ)`` that turns the unit disk into a
    target shape by time `T` (paper Sect. "Active tension dynamics"; issue demo (a)).

    The tissue is free and follows its stress-free reference (``mechanics=False``, so the
    boundary is ``z(∂D)`` of the final tension metric, natural boundary conditions);
    ``m`` is a :class:`ZernikeRate` (shear and trace, squashed to ``|m_zz| < bound``)
    integrated with `n_steps` fixed Tsit5 steps. ``loss(params)`` is
    :func:`boundary_loss` (optionally modulo rigid motion) plus `smoothness` times
    ``basis.smoothness(params)``; :meth:`error` is the Hausdorff distance over the
    target's diameter.
    """

    grid: DiskGrid
    basis: object
    target: Array
    T: float
    n_steps: int
    rigid: bool
    smoothness: float

    def __init__(self, grid: DiskGrid, target, *, basis=None, T: float = 1.0, n_steps: int = 10,
                 rigid: bool = False, smoothness: float = 1e-6, max_order: int = 4, bound: float = 4.0):
        from ._bases import ZernikeRate

        if not isinstance(grid, DiskGrid):
            raise TypeError(f"ShapeDesign needs a DiskGrid, got {type(grid).__name__}")
        if not T > 0 or int(n_steps) < 1:
            raise ValueError(f"`T` must be positive and `n_steps` >= 1, got T={T}, n_steps={n_steps}")
        self.grid = grid
        self.basis = ZernikeRate(grid, max_order, components=("shear", "trace"), bound=bound,
                                 t_span=(0.0, T)) if basis is None else basis
        self.target = jnp.asarray(target)
        self.T, self.n_steps, self.rigid, self.smoothness = float(T), int(n_steps), bool(rigid), float(smoothness)

    def final_metric(self, params):
        g0 = jnp.broadcast_to(jnp.eye(2, dtype=jnp.asarray(params).dtype), self.grid.shape + (2, 2))
        model = ActiveSolid(m=self.basis.rate(params))
        g, _ = integrate(self.grid, g0, g0, model=model, ts=jnp.array([0.0, self.T]), solver=diffrax.Tsit5(),
                         stepsize_controller=diffrax.ConstantStepSize(), dt0=self.T / self.n_steps,
                         max_steps=self.n_steps)
        return g[-1]

    def boundary(self, params):
        """The tissue boundary at time `T` (complex, at the rim nodes)."""
        sol = isothermal_coordinates(self.grid, self.final_metric(params), throw=False,
                                     options=DiskOptions(residual_tol=DYNAMICS_RESIDUAL_TOL))
        return sol.map.boundary()

    def loss(self, params):
        return boundary_loss(self.boundary(params), self.target, rigid=self.rigid) + \
            self.smoothness * self.basis.smoothness(params)

    def error(self, params) -> float:
        return boundary_error(eqx.filter_jit(self.boundary)(params), self.target, rigid=self.rigid)
