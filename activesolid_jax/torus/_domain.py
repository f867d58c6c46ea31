"""The torus behind the domain interface (see ``activesolid_jax._core.domain``): a periodic cell of
the tissue, maps ``z = a ξ + b ξ̄ + periodic``, free or imposed periods."""

from __future__ import annotations

from .._core.domain import AbstractDomain, register_domain
from ._beltrami import torus_beltrami_flow, torus_isothermal
from ._equilibrium import torus_equilibrium
from ._grid import PeriodicGrid
from ._linear import torus_linear_equilibrium
from ._options import TorusOptions
from .._core.stress import Material
from .._core.tolerances import SolveControls


class TorusDomain(AbstractDomain):
    """The periodic cell: Fourier spectral solvers (``activesolid_jax.torus``)."""

    name = "torus"
    grid_type = PeriodicGrid
    options_type = TorusOptions
    config_grid_keys = {"n": (int, 16, 4, "torus: nodes per side (even)"),
                        "length": (float, 6.283185307179586, 0.0, "torus: period L (length units)", True)}
    design_problems = ("flow_inference",)

    def grid_from_metadata(self, meta: dict) -> PeriodicGrid:
        return PeriodicGrid(int(meta["n"]), float(meta["length"]))

    def isothermal(self, grid, g, options: TorusOptions, *, throw):
        return torus_isothermal(grid, g, solver=options.solver, throw=throw)

    def beltrami_flow(self, grid, z, f, options: TorusOptions, *, throw):
        return torus_beltrami_flow(grid, z, f, solver=options.solver, throw=throw)

    def equilibrium(self, grid, g, options: TorusOptions, material, controls):
        return torus_equilibrium(grid, g, material, options, controls)

    def linear_equilibrium(self, grid, log_lambda, delta_n, bulk_modulus, p0, options: TorusOptions, *,
                           resolution_tol=None, require_resolved=False):
        if options.macro_deformation is not None:
            raise TypeError("linear_equilibrium: `options.macro_deformation` does not apply (the linear theory "
                            "on the torus has free periods)")
        return torus_linear_equilibrium(grid, log_lambda, delta_n, bulk_modulus, p0, resolution_tol=resolution_tol,
                                        require_resolved=require_resolved)

    def rate_basis(self, grid, order: int, **kwargs):
        from ._bases import FourierRate

        return FourierRate(grid, order, **kwargs)

    def area_is_free(self, options: TorusOptions) -> bool:
        return options.macro_deformation is None

    def mechanics(self, grid, g, density, model, warm=None, t=None):
        opts = self.check_options(model.options, "model.options")
        return torus_equilibrium(grid, g, Material(model.bulk_modulus, model.p0, density=density), opts,
                                 SolveControls(throw=False))


TORUS = register_domain(TorusDomain())
