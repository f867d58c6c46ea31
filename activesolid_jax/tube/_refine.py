"""Refinement on the tube (TubeOptions(refine=True)): re-solve on doubled grids from the
interpolated coarse solution until the result is resolved, the grid limit is reached, the
estimate stalls, or the diagnosis says that no grid can resolve it.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .._errors import ConvergenceError, check_converged
from .._core.resolution import default_resolution_tol, interpolate_field, report_resolution
from .._rims.diagnosis import CREASE_CALIBRATED_N_R
from .._core.validate import all_concrete
from ._grid import TubeGrid, TubeMap
from ._equilibrium import TubeEquilibriumSolution, tube_equilibrium


def _check_refinable_rims(rims):
    """Rim data given as arrays of one grid's nodes cannot follow the grid."""
    for k, r in enumerate(rims):
        for name, v in vars(r).items():
            if v is not None and not callable(v) and np.ndim(v) >= 1:
                raise ValueError(f"`refine=True`: give rim {k}'s `{name}` as a number or a callable of ξ1, so "
                                 "that it can be evaluated on the finer grids (got an array of one grid's nodes)")


def _solve_on(grid, g, material, how, init):
    """One grid of the refinement (`how`: its options and quiet controls): from `init`, the
    interpolated coarse solution, and from the grid's own start if there is no root near it
    (on strongly anisotropic patterns the coarse root can be an artefact of the coarse grid)."""
    import warnings

    from .._core.resolution import ResolutionWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ResolutionWarning)
        sol = tube_equilibrium(grid, g, material, *how, initial=init)
        if init is not None and not bool(sol.converged):
            sol = tube_equilibrium(grid, g, material, *how)
    return sol


def tube_refine(grid: TubeGrid, g, material, options, controls) -> TubeEquilibriumSolution:
    """``TubeOptions(refine=True)`` (its docstring): the force balance on doubled grids, with
    the :class:`Material` `material` and the solver keywords `controls`."""
    import dataclasses

    density, throw = material.density, controls.throw
    resolution_tol, require_resolved = controls.resolution_tol, controls.require_resolved
    one_grid = dataclasses.replace(options, refine=False)
    quiet = dataclasses.replace(controls, throw=False, require_resolved=False)

    if not all_concrete(*(x for x in (g, density) if not callable(x))):
        raise TypeError("`refine=True` needs concrete inputs (an eager call, not under jit/grad/vmap)")
    _check_refinable_rims(options.rims)
    max_ns, max_nt = options.max_grid
    if grid.n_s > max_ns or grid.n_theta > max_nt:
        raise ValueError(f"TubeOptions: `max_grid` {options.max_grid} is smaller than the grid "
                         f"({grid.n_s}, {grid.n_theta})")
    steps, current, init, stop = [], grid, None, None
    g_cur = g(grid.xi) if callable(g) else jnp.asarray(g)
    d_cur = density(grid.xi) if callable(density) else density

    best = None  # the finest converged solution so far
    creased_before = False
    while True:
        last = 2 * current.n_s > max_ns or 2 * current.n_theta > max_nt
        fine = None if last else TubeGrid(2 * current.n_s, 2 * current.n_theta, current.circumference,
                                          current.length)
        try:
            sol = _solve_on(current, g_cur, dataclasses.replace(material, density=d_cur), (one_grid, quiet), init)
        except ConvergenceError:  # the reference folds on this grid: a finer one may resolve it
            if last and best is None:
                raise
            sol = None
        conv = sol is not None and bool(sol.converged)
        res = float(sol.resolution) if sol is not None else float("inf")
        d = sol.diagnosis if sol is not None else None
        # as on the disk: a crease verdict from the margin or the curvature alone is confirmed
        # on the next doubling (it stops there if that grid says so too and the estimate fell
        # by less than 10×); a self-overlapping rim stops at once
        confirmed = bool(steps) and creased_before and res > 0.1 * steps[-1][2]
        creased_before = d is not None and d.creased
        steps.append((current.n_s, current.n_theta, res, conv))
        if conv:
            best = sol
        if conv and bool(sol.resolved):
            stop = "resolved"
        elif conv and d is not None and d.refinement_cannot_converge and (
                not d.creased or bool(d.self_overlap) or confirmed):
            stop = "cannot converge"
        elif not conv and best is None and d is not None and d.creased and (
                current.n_s >= CREASE_CALIBRATED_N_R or confirmed or last):
            stop = "cannot converge"  # the last iterate's rim crosses itself: no equilibrium to refine
        elif conv and len(steps) > 1 and steps[-2][3] and steps[-1][2] > 0.5 * steps[-2][2]:
            stop = "stalled"
        elif last:
            stop = "grid limit" if conv else ("finer grid failed" if best is not None else "not converged")
        else:  # the next grid: from the interpolated solution, or its own start after a failure
            init = (TubeMap(fine, sol.w.period, interpolate_field(current, fine, sol.w.periodic)) if conv else None)
            g_cur = g(fine.xi) if callable(g) else interpolate_field(current, fine, g_cur)
            d_cur = density(fine.xi) if callable(density) else interpolate_field(current, fine, d_cur)
            current = fine
            continue
        break
    if not conv and best is not None:  # a finer grid failed: keep the finest converged solution
        sol = best
        current = best.w.grid
    sol = dataclasses.replace(sol, refinement=tuple(steps), refinement_stop=stop)
    if throw and not bool(sol.converged):
        seq = ", ".join(f"{ns}×{nt}" for ns, nt, _, _ in steps)
        d = sol.diagnosis
        why = d.message() if d is not None and d.creased else "raise `max_steps` or `max_grid`, or check the rim data"
        check_converged(sol, False, "equilibrium (refine=True): Newton force balance on the tube did not converge "
                        f"on the grids {seq}; {why}",
                        lambda: f"residual={float(sol.residual):.3e}, steps={int(sol.num_steps)}")
    tol = float(default_resolution_tol(sol.residual.dtype) if resolution_tol is None else resolution_tol)
    report_resolution("equilibrium", current, sol.converged, sol.resolution, tol, require_resolved, sol.diagnosis)
    return sol
