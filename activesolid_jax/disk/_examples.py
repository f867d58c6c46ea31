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
from .._core.stress import Material
from .._core.tolerances import SolveControls
from .._rims.conditions import AbstractRim


class ShapeDesign(eqx.Module):
    """Inverse design of a tissue shape: the drive ``m(ξ)`` that turns the unit disk into a
    target shape by time `T` (paper Sect. "Active tension dynamics"; issue demo (a)).

    By default the tissue is free and follows its stress-free reference (``mechanics=False``,
    so the boundary is ``z(∂D)`` of the final tension metric, natural boundary conditions).
    With a rim condition `rim` (e.g. ``Free(bending=0.01)``, the bending cable of docs/theory.md
    "The bending cable") the designed shape is the force-balanced one instead: the rim of the
    nonlinear equilibrium ``w`` of the final metric under `material` (default
    ``Material(bulk_modulus=2.0)``; paper eq. div_sigma_tot), differentiated implicitly, with
    the solver's fallbacks (the bending continuation, the energy descent) compiled in. A trial
    drive whose final metric is not finite and positive definite, or whose equilibrium does not
    converge, gives a NaN boundary (and loss): the optimiser's line search backs off, and
    :func:`design` reports it when an accepted iterate has one.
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
    rim: AbstractRim | None
    material: Material | None

    def __init__(self, grid: DiskGrid, target, *, basis=None, T: float = 1.0, n_steps: int = 10,
                 rigid: bool = False, smoothness: float = 1e-6, max_order: int = 4, bound: float = 4.0,
                 rim: AbstractRim | None = None, material: Material | None = None):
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
        if rim is not None and not isinstance(rim, AbstractRim):
            raise TypeError(f"ShapeDesign: `rim` must be a rim condition such as Free(bending=0.01), got {rim!r}")
        if material is not None and not isinstance(material, Material):
            raise TypeError(f"ShapeDesign: `material` must be a Material, got {type(material).__name__}")
        if material is not None and rim is None:
            raise ValueError("ShapeDesign: `material` needs a `rim` (the force-balanced shape); without one the "
                             "design follows the stress-free reference")
        self.rim = rim
        self.material = Material(bulk_modulus=2.0) if (rim is not None and material is None) else material

    def final_metric(self, params):
        g0 = jnp.broadcast_to(jnp.eye(2, dtype=jnp.asarray(params).dtype), self.grid.shape + (2, 2))
        model = ActiveSolid(m=self.basis.rate(params))
        g, _ = integrate(self.grid, g0, g0, model=model, ts=jnp.array([0.0, self.T]), solver=diffrax.Tsit5(),
                         stepsize_controller=diffrax.ConstantStepSize(), dt0=self.T / self.n_steps,
                         max_steps=self.n_steps)
        return g[-1]

    def boundary(self, params):
        """The tissue boundary at time `T` (complex, at the rim nodes)."""
        if self.rim is not None:
            from ._equilibrium import disk_equilibrium

            g = self.final_metric(params)
            # an optimiser's trial drive can blow the metric up; the loss is then NaN (as on
            # the stress-free path), not an error from the equilibrium's input check
            det = g[..., 0, 0] * g[..., 1, 1] - g[..., 0, 1] * g[..., 1, 0]
            valid = jnp.all(jnp.isfinite(g)) & jnp.all(det > 0) & jnp.all(g[..., 0, 0] > 0)
            g = jnp.where(valid, g, jnp.broadcast_to(jnp.eye(2, dtype=g.dtype), g.shape))
            sol = disk_equilibrium(self.grid, g, self.material,
                                   DiskOptions(boundary=self.rim), SolveControls(throw=False, fallback=True))
            # a solve that did not converge gives NaN too: its implicit adjoint (at a point that
            # is not a root) then gets a zero cotangent instead of a right-hand side it cannot solve
            return jnp.where(valid & sol.converged, sol.w.boundary(), jnp.nan)
        sol = isothermal_coordinates(self.grid, self.final_metric(params), throw=False,
                                     options=DiskOptions(residual_tol=DYNAMICS_RESIDUAL_TOL))
        return sol.map.boundary()

    def loss(self, params):
        return boundary_loss(self.boundary(params), self.target, rigid=self.rigid) + \
            self.smoothness * self.basis.smoothness(params)

    def error(self, params) -> float:
        return boundary_error(eqx.filter_jit(self.boundary)(params), self.target, rigid=self.rigid)
