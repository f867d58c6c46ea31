"""The disk behind the domain interface (see ``activesolid_jax._core.domain``): a tissue with a free,
loaded or clamped boundary, Fourier–Chebyshev collocation solvers."""

from __future__ import annotations

import jax.numpy as jnp

from .._core.domain import AbstractDomain, AbstractTracker, register_domain
from .._errors import check_converged
from ._beltrami import disk_beltrami_flow, disk_isothermal_coordinates
from ._equilibrium import AbstractBoundary, Clamped, Free, boundary_at, disk_equilibrium
from ._tracking import _fields_from_w, _tracking_preconditioner, _tracking_rate
from ._linear_theory import linear_disk_equilibrium
from ._modes import _vec
from ._grid import DiskGrid, DiskMap
from ._options import DiskOptions
from .._core.stress import Material
from .._core.tolerances import SolveControls

#: disk Beltrami residual (truncation included) above which a solve inside the ODE right-hand
#: side counts as failed (the step is then rejected)
DYNAMICS_RESIDUAL_TOL = 1e-2


class RampedCable:
    """``t ↦ Free(line_tension=Γ0 + Γ̇ t, bending=K0 + K̇ t)``: a rim cable ramped in time (a
    purse string that contracts or stiffens over the movie; a hashable callable, so that a
    jitted run compiles once per value)."""

    def __init__(self, gam0: float, gdot: float, k0: float = 0.0, kdot: float = 0.0):
        self.gam0, self.gdot, self.k0, self.kdot = gam0, gdot, k0, kdot

    def __call__(self, t):
        if self.k0 == 0 and self.kdot == 0:
            return Free(line_tension=self.gam0 + self.gdot * t)
        return Free(line_tension=self.gam0 + self.gdot * t, bending=self.k0 + self.kdot * t)

    def _key(self):
        return (self.gam0, self.gdot, self.k0, self.kdot)

    def __eq__(self, other):
        return isinstance(other, RampedCable) and self._key() == other._key()

    def __hash__(self):
        return hash(self._key())


class DiskDomain(AbstractDomain):
    """The unit disk of Lagrangian labels: Fourier–Chebyshev solvers (``activesolid_jax.disk``)."""

    name = "disk"
    grid_type = DiskGrid
    options_type = DiskOptions
    config_grid_keys = {"n_r": (int, 16, 4, "disk: radial nodes"),
                        "n_theta": (int, 32, 8, "disk: angular nodes (even)")}
    config_model_keys = {
        "boundary": (str, "free", ("free", "clamped"), "disk rim with mechanics: free, or clamped at the unit circle"),
        "line_tension": (float, 0.0, 0.0, "disk, free rim, mechanics: the rim cable's line tension Γ at t = 0 "
                         "(units of p0 × length; docs/theory.md 'The free rim')"),
        "line_tension_rate": (float, 0.0, None, "dΓ/dt of the rim cable (Γ(t) = line_tension + "
                              "line_tension_rate t; must stay ≥ 0 up to t_end)"),
        "bending": (float, 0.0, 0.0, "disk, free rim, mechanics: the rim cable's bending stiffness K at t = 0, "
                    "rim energy ∮(Γ + ½Kκ²) ds (units of p0 × length³; docs/theory.md 'The bending cable')"),
        "bending_rate": (float, 0.0, None, "dK/dt of the rim cable (K(t) = bending + bending_rate t; must stay "
                         "≥ 0 up to t_end)"),
    }
    design_problems = ("shape",)

    def check_config(self, config):
        m = config["model"]
        for key, what in (("line_tension", "line tension (a cable pulls: Γ ≥ 0)"),
                          ("bending", "bending stiffness (K ≥ 0)")):
            if m[key] or m[f"{key}_rate"]:
                need = ("`model.boundary` = 'free'" if m["boundary"] == "clamped"
                        else "`model.mechanics` = true" if not m["mechanics"] else None)
                if need is not None:
                    raise ValueError(f"`model.{key}` / `model.{key}_rate` (a rim cable) need {need}")
                t_end = config.get("time", {}).get("t_end")
                if t_end is not None and m[key] + m[f"{key}_rate"] * t_end < 0:
                    raise ValueError(f"`model.{key}_rate` = {m[f'{key}_rate']} makes the {what.split(' (')[0]} "
                                     f"negative before `time.t_end` = {t_end} ({what.split('(')[1]}")
        if config.get("cells", {}).get("n_cells") and (m["line_tension_rate"] or m["bending_rate"]):
            raise ValueError("`cells.n_cells` with `model.line_tension_rate` or `model.bending_rate` ≠ 0: the "
                             "cells' rim cable is fixed in time; use a constant `model.line_tension` and `model.bending`")

    def grid_from_metadata(self, meta: dict) -> DiskGrid:
        return DiskGrid(int(meta["n_r"]), int(meta["n_theta"]))

    def isothermal(self, grid, g, options: DiskOptions, *, throw):
        return disk_isothermal_coordinates(grid, g, normalization=options.normalization, throw=throw,
                                           residual_tol=options.residual_tol, solver=options.solver)

    def beltrami_flow(self, grid, z, f, options: DiskOptions, *, throw):
        sol = disk_beltrami_flow(grid, z, f, options.trace_rate, boundary=options.normalization,
                                 solver=options.solver)
        if throw:
            msg = ("beltrami_flow: the disk flow solve failed (residual of ∂̄_z ż = f above its tolerance, or "
                   "non-finite values); refine the grid or check that z and f are smooth")
            sol = check_converged(sol, sol.converged, msg, lambda: f"residual={float(sol.residual):.3e}")
        return sol

    def equilibrium(self, grid, g, options: DiskOptions, material, controls):
        if callable(options.boundary) and not isinstance(options.boundary, AbstractBoundary):
            raise TypeError("equilibrium: `options.boundary` is a callable t ↦ boundary, which only the dynamics "
                            "take (ActiveSolid(options=...)); pass the boundary at one time")
        return disk_equilibrium(grid, g, material, options, controls)

    def linear_equilibrium(self, grid, log_lambda, delta_n, bulk_modulus, p0, options: DiskOptions, *,
                           resolution_tol=None, require_resolved=False):
        return linear_disk_equilibrium(grid, log_lambda, delta_n, bulk_modulus, p0=p0, options=options,
                                       resolution_tol=resolution_tol, require_resolved=require_resolved)

    def rate_basis(self, grid, order: int, **kwargs):
        from ._bases import ZernikeRate

        return ZernikeRate(grid, order, **kwargs)

    # ---- dynamics ----
    def options_from_config(self, model: dict, grid) -> DiskOptions:
        # `model.boundary` = 'clamped' holds the rim on the unit circle; a free rim may carry a
        # cable `line_tension`, ramped at `line_tension_rate` (docs/cli.md)
        if model["boundary"] == "clamped":
            return DiskOptions(boundary=Clamped(grid.xi[0]))
        if model["line_tension_rate"] or model["bending_rate"]:
            return DiskOptions(boundary=RampedCable(float(model["line_tension"]), float(model["line_tension_rate"]),
                                                    float(model["bending"]), float(model["bending_rate"])))
        if model["line_tension"] or model["bending"]:
            return DiskOptions(boundary=Free(line_tension=float(model["line_tension"]), bending=float(model["bending"])))
        return DiskOptions()

    def area_is_free(self, options: DiskOptions) -> bool:
        bc = boundary_at(options.boundary, 0.0)
        return (isinstance(bc, str) and bc == "free") or bc.frees_area

    def mechanics(self, grid, g, density, model, warm=None, t=None):
        bc = boundary_at(self.check_options(model.options, "model.options").boundary, jnp.zeros((), g.dtype) if t is None else jnp.asarray(t, g.dtype))
        opts = DiskOptions(boundary=bc, solver=self.check_options(model.options, "model.options").solver)
        return disk_equilibrium(grid, g, Material(model.bulk_modulus, model.p0, density=density), opts,
                                SolveControls(throw=False), initial=warm)

    def dynamics_options(self, options: DiskOptions) -> DiskOptions:
        # natural gauge (the dynamics' frame), and a failed-solve threshold that rejects the step
        return DiskOptions(solver=options.solver, residual_tol=DYNAMICS_RESIDUAL_TOL)

    def filter_rate(self, grid, rate):
        return grid.dealias(rate)  # keep Chebyshev/Fourier truncation noise from accumulating

    def tracker(self, model):
        return DiskTracker() if model.needs_mechanics() else None


class DiskTracker(AbstractTracker):
    """The disk's force balance carried along a run: the state is ``(w, multipliers)``, ``w``
    the node positions as real pairs ``(n_r, n_theta, 2)`` (docs/theory.md §3.3)."""

    checkpoint_keys = ("w", "multipliers")

    def initial(self, grid, g0, density, model, t=None):
        eq = DISK.mechanics(grid, g0, density, model, t=t)
        nan = jnp.asarray(jnp.nan, g0.dtype)
        return (jnp.where(eq.converged, _vec(eq.w.values), nan), jnp.where(eq.converged, eq.multipliers, nan))

    def preconditioner(self, grid, density, model, dtype):
        return _tracking_preconditioner(grid, density, bulk_modulus=model.bulk_modulus, p0=model.p0,
                                        boundary=DISK.check_options(model.options, "model.options").boundary,
                                        dtype=dtype)

    def fields(self, grid, g, density, model, state):
        wv = self.warm_start(state)
        Jw, stress, p, tot, n_phys = _fields_from_w(grid, g, density, model.bulk_modulus, model.p0, wv)
        return DiskMap(grid, wv), Jw, stress, p, tot, n_phys

    def rate(self, grid, model, at, along, relax, pre, t=None):
        return _tracking_rate(grid, at, along, material=model.constitutive,
                              boundary=DISK.check_options(model.options, "model.options").boundary, relax=relax,
                              pre=pre, t=t)

    def warm_start(self, state):
        return state[0][..., 0] + 1j * state[0][..., 1]


DISK = register_domain(DiskDomain())
