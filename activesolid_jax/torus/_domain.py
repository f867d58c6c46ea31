"""The torus behind the domain interface (see ``activesolid_jax._domain``): a periodic cell of
the tissue, maps ``z = a ξ + b ξ̄ + periodic``, free or imposed periods."""

from __future__ import annotations

import numpy as np

from .._domain import AbstractDomain, register_domain, reject_options
from .._validate import is_concrete
from ._beltrami import torus_beltrami_flow, torus_isothermal
from ._equilibrium import torus_equilibrium
from ._grid import PeriodicGrid
from ._linear import torus_linear_equilibrium


class TorusDomain(AbstractDomain):
    """The periodic cell: Fourier spectral solvers (``activesolid_jax.torus``)."""

    name = "torus"
    grid_type = PeriodicGrid

    def grid_from_metadata(self, meta: dict) -> PeriodicGrid:
        return PeriodicGrid(int(meta["n"]), float(meta["length"]))

    def isothermal(self, grid, g, *, solver, throw, normalization="natural", residual_tol=None, **options):
        reject_options("isothermal_coordinates", grid, options)
        if normalization != "natural":
            raise TypeError("`normalization` applies to DiskGrid only (on the torus z = ξ + b ξ̄ + periodic)")
        if residual_tol is not None:
            raise TypeError("`residual_tol` applies to DiskGrid only (the torus solve is judged by its linear residual)")
        return torus_isothermal(grid, g, solver=solver, throw=throw)

    def beltrami_flow(self, grid, z, f, *, solver, throw, trace_rate=0.0, normalization="natural", **options):
        reject_options("beltrami_flow", grid, options)
        if not (isinstance(normalization, str) and normalization == "natural"):
            raise TypeError("`normalization` applies to DiskGrid only (the torus flow has no boundary condition)")
        if not (is_concrete(trace_rate) and np.all(np.asarray(trace_rate) == 0)):
            raise TypeError("`trace_rate` applies to DiskGrid only (the boundary condition Re ∂_z ż = trace_rate)")
        return torus_beltrami_flow(grid, z, f, solver=solver, throw=throw)

    def equilibrium(self, grid, g, **kwargs):
        known = {"macro_deformation", "gmres_restart", "boundary", "solver"}
        common = {"density", "bulk_modulus", "p0", "eos", "rtol", "max_steps", "throw", "resolution_tol",
                  "require_resolved", "fallback"}
        reject_options("equilibrium", grid, {k: v for k, v in kwargs.items() if k not in known | common})
        return torus_equilibrium(grid, g, **kwargs)

    def linear_equilibrium(self, grid, log_lambda, delta_n, bulk_modulus, p0, *, boundary=None, solver=None,
                           resolution_tol=None, require_resolved=False, **options):
        reject_options("linear_equilibrium", grid, options)
        return torus_linear_equilibrium(grid, log_lambda, delta_n, bulk_modulus, p0, boundary=boundary,
                                        solver=solver, resolution_tol=resolution_tol,
                                        require_resolved=require_resolved)

    def rate_basis(self, grid, order: int, **kwargs):
        from ._bases import FourierRate

        return FourierRate(grid, order, **kwargs)

    def check_model_options(self, model) -> bool:
        if model.boundary is not None:
            raise TypeError("`model.boundary` applies to DiskGrid only; on the torus use `model.macro_deformation`")
        return model.macro_deformation is None

    def mechanics(self, grid, g, density, model, warm=None, t=None):
        return torus_equilibrium(grid, g, density=density, bulk_modulus=model.bulk_modulus, p0=model.p0,
                                 throw=False, macro_deformation=model.macro_deformation)


TORUS = register_domain(TorusDomain())
