"""The disk behind the domain interface (see ``activesolid_jax._domain``): a tissue with a free,
loaded or clamped boundary, Fourier–Chebyshev collocation solvers."""

from __future__ import annotations

import jax.numpy as jnp

from .._domain import AbstractDomain, register_domain, reject_options
from .._errors import check_converged
from ._beltrami import disk_beltrami_flow, disk_isothermal_coordinates
from ._equilibrium import (Free, _fields_from_w, _tracking_preconditioner, _tracking_rate, _vec, boundary_at,
                           disk_equilibrium, linear_disk_equilibrium)
from ._grid import DiskGrid, DiskMap

#: disk Beltrami residual (truncation included) above which a solve inside the ODE right-hand
#: side counts as failed (the step is then rejected)
DYNAMICS_RESIDUAL_TOL = 1e-2


class DiskDomain(AbstractDomain):
    """The unit disk of Lagrangian labels: Fourier–Chebyshev solvers (``activesolid_jax.disk``)."""

    name = "disk"
    grid_type = DiskGrid

    def grid_from_metadata(self, meta: dict) -> DiskGrid:
        return DiskGrid(int(meta["n_r"]), int(meta["n_theta"]))

    def isothermal(self, grid, g, *, solver, throw, normalization="natural", residual_tol=None, **options):
        reject_options("isothermal_coordinates", grid, options)
        return disk_isothermal_coordinates(grid, g, normalization=normalization, throw=throw,
                                           residual_tol=residual_tol, solver=solver)

    def beltrami_flow(self, grid, z, f, *, solver, throw, trace_rate=0.0, normalization="natural", **options):
        reject_options("beltrami_flow", grid, options)
        sol = disk_beltrami_flow(grid, z, f, trace_rate, boundary=normalization, solver=solver)
        if throw:
            msg = ("beltrami_flow: the disk flow solve failed (residual of ∂̄_z ż = f above its tolerance, or "
                   "non-finite values); refine the grid or check that z and f are smooth")
            sol = check_converged(sol, sol.converged, msg, lambda: f"residual={float(sol.residual):.3e}")
        return sol

    def equilibrium(self, grid, g, *, macro_deformation=None, gmres_restart=None, boundary=None, **kwargs):
        if macro_deformation is not None:
            raise TypeError("`macro_deformation` applies to PeriodicGrid only; on the disk use `boundary`")
        if gmres_restart is not None:
            raise TypeError("`gmres_restart` applies to PeriodicGrid only; on the disk pass "
                            "`solver=KrylovCollocation(restart=...)`")
        known = {"density", "bulk_modulus", "p0", "eos", "rtol", "max_steps", "throw", "resolution_tol",
                 "require_resolved", "fallback", "solver", "initial", "refine", "max_grid"}
        reject_options("equilibrium", grid, {k: v for k, v in kwargs.items() if k not in known})
        return disk_equilibrium(grid, g, boundary="free" if boundary is None else boundary, **kwargs)

    def linear_equilibrium(self, grid, log_lambda, delta_n, bulk_modulus, p0, *, boundary=None, solver=None,
                           resolution_tol=None, require_resolved=False, **options):
        reject_options("linear_equilibrium", grid, options)
        return linear_disk_equilibrium(grid, log_lambda, delta_n, bulk_modulus, p0=p0,
                                       boundary="free" if boundary is None else boundary, solver=solver,
                                       resolution_tol=resolution_tol, require_resolved=require_resolved)

    def rate_basis(self, grid, order: int, **kwargs):
        from ._bases import ZernikeRate

        return ZernikeRate(grid, order, **kwargs)

    # ---- dynamics ----
    def check_model_options(self, model) -> bool:
        if model.macro_deformation is not None:
            raise TypeError("`model.macro_deformation` applies to PeriodicGrid only; on the disk use `model.boundary`")
        bc = boundary_at(model.boundary, 0.0)
        return bc is None or isinstance(bc, Free) or (isinstance(bc, str) and bc == "free")

    def mechanics(self, grid, g, density, model, warm=None, t=None):
        bc = boundary_at(model.boundary, jnp.zeros((), g.dtype) if t is None else jnp.asarray(t, g.dtype))
        kw = {} if bc is None else {"boundary": bc}
        return disk_equilibrium(grid, g, density=density, bulk_modulus=model.bulk_modulus, p0=model.p0,
                                throw=False, initial=warm, **kw)

    def dynamics_isothermal_options(self) -> dict:
        return {"residual_tol": DYNAMICS_RESIDUAL_TOL}

    def filter_rate(self, grid, rate):
        return grid.dealias(rate)  # keep Chebyshev/Fourier truncation noise from accumulating

    def tracks_equilibrium(self, model) -> bool:
        return model.needs_mechanics()

    def tracked_initial(self, grid, g0, density, model, t=None):
        eq = self.mechanics(grid, g0, density, model, t=t)
        nan = jnp.asarray(jnp.nan, g0.dtype)
        return (jnp.where(eq.converged, _vec(eq.w.values), nan), jnp.where(eq.converged, eq.multipliers, nan))

    def tracked_preconditioner(self, grid, density, model, dtype):
        return _tracking_preconditioner(grid, density, bulk_modulus=model.bulk_modulus, p0=model.p0,
                                        boundary=model.boundary, dtype=dtype)

    def tracked_fields(self, grid, g, density, model, wy):
        wv = wy[0][..., 0] + 1j * wy[0][..., 1]
        Jw, stress, p, tot, n_phys = _fields_from_w(grid, g, density, model.bulk_modulus, model.p0, wv)
        return DiskMap(grid, wv), Jw, stress, p, tot, n_phys

    def tracked_rate(self, grid, g, density, wy, dg, dn, model, relax, pre, t=None):
        return _tracking_rate(grid, g, density, wy, dg, dn, bulk_modulus=model.bulk_modulus, p0=model.p0,
                              boundary=model.boundary, relax=relax, pre=pre, t=t)


DISK = register_domain(DiskDomain())
