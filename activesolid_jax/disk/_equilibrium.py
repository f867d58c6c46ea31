"""Force balance on the disk: nonlinear equilibrium with free, traction, clamped
and mixed boundaries; the linearised Navier and Airy forms; the
conformal–isogonal decomposition (paper eqs. div_sigma_tot, navier,
PN_condition, Airy_linear, Airy_stress_continuum; appendices "Boundary
conditions" and "The isogonal-conformal decomposition").

**Formulation.** As on the torus (docs/theory.md §3.2) force balance is
``Div_ξ P = 0`` for the first Piola stress ``P = ∂W/∂F`` of the energy density
``W_t + W_p`` (per unit ξ-area), ``F = ∂w/∂ξ``. On the disk it is solved in
strong form by spectral collocation: the force balance at every interior node
and one vector boundary condition at every boundary node,

- free:      ``P·N = 0``;
- traction:  ``P·N = t`` — a dead load ``t`` per unit *Lagrangian* arc length
  (:class:`Traction`), or the follower load ``σ̄·n`` per unit *physical* length of
  a uniform Cauchy stress σ̄ (:class:`StressTraction`, by Nanson ``P·N = J σ̄ F⁻ᵀ N``);
- clamped:   ``w = w_b`` (:class:`Clamped`);
- mixed:     clamped where a mask holds, traction elsewhere (:class:`Mixed`).

``N = e^{iθ}`` is the Lagrangian outward normal. With no clamped node the
solution is unique up to a rigid motion; three Lagrange multipliers border the
system with the gauge ``∫ w dA = 0`` and ``∫ (ξ1 w2 - ξ2 w1) dA = 0`` (no net
translation or rotation relative to ξ). The multipliers vanish exactly when the
loads are balanced; unbalanced tractions are an error.

The nonlinear system is solved by Newton–Krylov (``optimistix.Newton`` with GMRES,
:class:`KrylovCollocation`, the default): the residual is left-preconditioned by the
exact inverse of the flat linearised (Navier) collocation operator, which decouples
into real blocks for the Fourier pairs ``{m, 2 - m}`` (``_disk_modes``), so the GMRES
count per Newton step does not grow with the grid and the cost grows like ``N^1.1``
(benchmarks/RESULTS.md). ``solver=DenseCollocation()`` uses a dense LU of the assembled
Jacobian instead (``2 n_r n_θ`` unknowns: small grids, and the reference). Gradients
with respect to ``g``, the density, the EOS and the loads are implicit
(``optimistix.ImplicitAdjoint``), by a matrix-free GMRES solve with the transposed
preconditioned Jacobian on the Krylov backend.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx
from jax import lax
from jaxtyping import Array

from .._errors import ConvergenceError  # noqa: F401
from ._grid import DiskGrid, DiskMap
from ._beltrami import _natural_jit
from ._modes import FloorGMRES, KrylovCollocation, NavierPreconditioner, _vec, check_disk_solver
from .._core.geometry import det2, inv2
from .._core.newton import _NEWTON_STEP_ACCEPT, DampedNewton
from .._core.newton import _check_reference, _stop
from .._core.stress import Material, pressure_balance_scale
from .._core.tolerances import SolveControls
from ._options import DiskOptions
from .._core.resolution import default_resolution_tol, interpolate_field, report_resolution, spectral_tail
from .._rims.diagnosis import CREASE_CALIBRATED_N_R, diagnose_disk
from .._core.validate import all_concrete, is_concrete
from .._errors import check_converged
from .._rims.cable import RimCable, scale_bending, traced_bending_ladder
from .._rims.conditions import AbstractRim, Clamped, Free, Mixed, StressTraction, Traction  # noqa: F401
from ._rims import _boundary_field  # noqa: F401  (registers the disk's rim resolvers)
from .._core.tolerances import tolerance
from ._cable_force import (_as_cable, _bending_continuation, _bending_tol_scale, _cable_means, cable_force,
                           cable_pair_response)
from ._solutions import DiskEquilibriumSolution
from ._descent import _CONSERVATIVE, _check_balanced_traction, _energy_descent

AbstractBoundary = AbstractRim  # the disk's name for the family's base class


def _resolve_boundary(boundary):
    if boundary is None or boundary == "free":
        return Free()
    if not isinstance(boundary, AbstractBoundary):
        raise TypeError("`boundary` must be 'free' or one of Free(), Traction(t), StressTraction(σ), "
                        f"Clamped(w_b), Mixed(mask, w_b, t); got {boundary!r}")
    return boundary


def boundary_at(boundary, t):
    """The boundary condition at time `t`: `boundary` itself, or ``boundary(t)`` when it is a
    callable ``t ↦ boundary`` (time-dependent rim data in the dynamics, e.g.
    ``lambda t: Free(line_tension=0.1 + 0.05 * t)``; ``ActiveSolid.boundary``)."""
    if callable(boundary) and not isinstance(boundary, AbstractBoundary):
        out = boundary(t)
        if not isinstance(out, AbstractBoundary) and not (isinstance(out, str) and out == "free"):
            raise TypeError("a time-dependent `boundary` must be a callable t ↦ boundary returning Free(...), "
                            f"Traction(...), StressTraction(...), Clamped(...) or Mixed(...); got {out!r}")
        return out
    return boundary


def _rigid_modes(grid: DiskGrid, dtype):
    xi = grid.xi
    one = jnp.ones(grid.shape, dtype)
    zero = jnp.zeros(grid.shape, dtype)
    t1 = jnp.stack([one, zero], -1)
    t2 = jnp.stack([zero, one], -1)
    rot = jnp.stack([-xi.imag, xi.real], -1).astype(dtype)
    return t1, t2, rot


def _collocation_residual(grid, P_fn, y, rim, free, scale):
    """Interior ``Div P`` (+ rigid-mode multipliers), boundary rows, gauge rows, at the unknowns
    `y` ``(w, λ)``; `rim` is ``(mask, clamped positions, traction_fn, cable_fn)``.

    The θ-Nyquist checkerboard ``(-1)^k`` is invisible to first derivatives, so on
    the interior rings its component of the force balance is replaced by the
    condition that the checkerboard component of ``w`` vanish there (spectrally
    small for a resolved solution). The boundary rows are imposed in full;
    ``cable_fn(w_b)`` (None: no cable) is the rim cable's force, added to the load.
    """
    (w, lam), (mask, wb, traction_fn, cable_fn) = y, rim
    F = grid.jacobian(w)
    P = P_fn(F)
    div = grid.tensor_divergence(P)
    dtype = w.dtype
    N = jnp.stack([jnp.cos(grid.theta), jnp.sin(grid.theta)], -1).astype(dtype)
    PN = jnp.einsum("kab,kb->ka", P[0], N)
    trac = PN - traction_fn(F[0])
    if cable_fn is not None:
        trac = trac - cable_fn(w[0])
    clamp = scale * (w[0] - wb)
    c = jnp.asarray(mask, dtype)[:, None]  # clamped weight per boundary node (0 or 1 unless blended)
    rb = c * clamp + (1 - c) * trac
    if free:
        modes = _rigid_modes(grid, dtype)
        div = div + sum(l * m for l, m in zip(lam, modes))
        wts = grid.weights.astype(dtype)
        gauge = jnp.stack([jnp.sum(wts[..., None] * m * w) for m in modes])
    else:
        gauge = lam  # unused multipliers pinned to zero
    interior = div - grid.nyquist(div) + scale * grid.nyquist(w)
    res = interior.at[0].set(rb)
    return res, gauge, div, rb


def _newton_solve(grid, residual_of, y0, args, free, budget, solver, pre=None):
    """Newton on the collocation residual, globalised by a backtracking line search on
    ``½‖R‖²`` (:class:`~activesolid_jax._core.newton.DampedNewton`). `residual_of` is
    ``(P_fn_args, scale_fn)`` (the residual's data and its force scale, functions of `args`),
    `budget` ``(rtol, max_steps)``.

    Krylov backend: Newton–Krylov on the residual left-preconditioned by the Navier pair
    blocks `pre` (the exact inverse of the flat linearised operator), so each Newton step
    and the implicit adjoint are matrix-free GMRES solves whose iteration count does not
    grow with the grid; the preconditioner is part of the residual, so the transposed
    solve of the adjoint is preconditioned too. Dense backend: Newton with an LU of the
    assembled Jacobian (the small-grid reference).
    """
    (P_fn_args, scale_fn), (rtol, max_steps) = residual_of, budget

    def fn(y, a):
        a, pre_ = a
        w, lam = y
        P_fn, mask, wb, tfn, *cfn = P_fn_args(a)
        res, gauge, _, _ = _collocation_residual(grid, P_fn, (w, lam), (mask, wb, tfn, cfn[0] if cfn else None),
                                                 free, scale_fn(a))
        if pre_ is None:
            return res, gauge
        return pre_.apply(res, gauge)

    if solver.is_dense():
        newton = DampedNewton(rtol, rtol, lx.LU())
        return optx.root_find(fn, newton, y0, (args, None), max_steps=max_steps, throw=False)
    dtype = y0[0].dtype
    # Newton steps and the adjoint: GMRES to the roundoff floor of the collocation operator
    # (see FloorGMRES; its tolerances are relative to max|b|). Newton steps are inexact
    # (1e-8: the outer iteration still converges to the floor), adjoints tight.
    accept = tolerance("disk_adjoint_accept", dtype)
    newton_tol = tolerance("disk_newton_step_rtol", dtype)
    lin = FloorGMRES(rtol=newton_tol, restart=solver.restart, max_steps=solver.max_restarts,
                     accept=_NEWTON_STEP_ACCEPT)
    adj_tol = solver.resolved_rtol(dtype)
    adj = FloorGMRES(rtol=adj_tol, atol=adj_tol, restart=solver.restart, max_steps=solver.max_restarts,
                     accept=accept)
    newton = DampedNewton(rtol, rtol, lin)
    adjoint = optx.ImplicitAdjoint(linear_solver=adj)
    pre = lax.stop_gradient(pre)
    return optx.root_find(fn, newton, y0, (args, pre), max_steps=max_steps, throw=False, adjoint=adjoint)


_FALLBACK_RESTART = 60


def _preconditioner(grid, cbar, free, B_ref, p_ref, dtype, cable=None, radius=1.0):
    """Navier pair blocks at a flat uniform state; a non-uniform clamping mask is replaced
    by its mean weight `cbar` (the preconditioner is then approximate and GMRES absorbs the
    difference in the boundary rows). A rim cable (:class:`RimCable`) enters with its mean
    line tension and bending stiffness, linearised at a circle of `radius` (the start's mean
    rim radius: the bending stiffness ``K m⁴/R³`` changes fast with it)."""
    if cable is None:
        return NavierPreconditioner.build(grid, B_ref, p_ref, 0.0 if free else cbar, free, dtype)
    cable = _as_cable(cable)
    if cable.bending is None:
        return NavierPreconditioner.build(grid, B_ref, p_ref, 0.0 if free else cbar, free, dtype, cable.mean_tension())
    return NavierPreconditioner.build(grid, B_ref, p_ref, 0.0 if free else cbar, free, dtype,
                                      rim_response=cable_pair_response(grid, cable.mean_tension(),
                                                                       cable.mean_bending(), dtype, radius))


def _mean_clamp(mask) -> float:
    return float(np.mean(np.asarray(mask, float)))


@eqx.filter_jit
def _initial_guess(grid, mat, solver, gamma_bar=0.0, bending_bar=0.0):
    """The isothermal reference scaled so that the mean pressure balances the mean tension
    (and a rim cable's mean Γ and K: on a uniform disk of radius R,
    ``R P(n/R²) = p0 + Γ - K/(2R²)``)."""
    mat, gamma_bar, bending_bar = mat.stop_gradient(), lax.stop_gradient(gamma_bar), lax.stop_gradient(bending_bar)
    g, density, eos, p0 = mat.g, mat.density, mat.eos, mat.p0
    z, u, _, _ = _natural_jit(grid, g, solver)
    zm = DiskMap(grid, z)
    zz, zzb = zm.wirtinger()
    Jz = jnp.abs(zz) ** 2 - jnp.abs(zzb) ** 2
    lam_bar = grid.mean(jnp.exp(u))
    n_bar = grid.mean(density / Jz)

    s = pressure_balance_scale(eos, n_bar, lam_bar + gamma_bar / p0, p0, g.dtype, bending_bar)
    return lax.stop_gradient(s * z)


class _RimData(eqx.Module):
    """A resolved rim condition as the jitted core takes it: the clamping `mask` and positions
    `wb`, the load (`tparams`: a dead load per node, or σ̄ of a follower load), a rim cable
    `gamma` (a :class:`RimCable`, or None), and the static facts: `follower`, `free` (nothing clamped), `cbar` (the
    mean clamping weight), `descend` (the energy-descent kind, "" for none)."""

    mask: Array
    wb: Array
    tparams: Array
    gamma: RimCable | None
    follower: bool = eqx.field(static=True)
    free: bool = eqx.field(static=True)
    cbar: float = eqx.field(static=True)
    descend: str = eqx.field(static=True)


def _diagnose(grid, data, static, w, lam):
    """The solve's residuals at ``(w, λ)`` under `data` ``(material, wb, load, cable)``: ``F``, the
    tension scale, the truncation, the collocated residual and the boundary residual."""
    (mat_, wb_, tp_, gam_), (mask, follower, free) = data, static
    cfn_ = None if gam_ is None else (lambda w_b: cable_force(grid, w_b, gam_))
    F = grid.jacobian(w)
    scale = jnp.max(jnp.abs(mat_.tension_piola(F)))
    _, _, div, rb = _collocation_residual(
        grid, mat_.piola, (w, lam), (mask, wb_, lambda F_: _load(grid, follower, tp_, F_), cfn_), free, mat_.p0)
    res_coll = jnp.max(jnp.abs((div - grid.nyquist(div))[1:])) / scale  # what the collocation solves
    # what it does not solve: the θ-Nyquist part of Div P on the interior rings, and Div P
    # at the rim nodes (where the boundary condition stands instead); small when resolved
    trunc = jnp.maximum(jnp.max(jnp.abs(grid.nyquist(div)[1:])), jnp.max(jnp.abs(div[0]))) / scale
    bres = jnp.max(jnp.abs(rb)) / scale
    return F, scale, trunc, res_coll, bres


def _integrated_residual(grid, P_args, args, y, free, flat):
    """``max|P₀⁻¹ R(w, λ)| / max|w|``: the flat Navier inverse `flat` on the whole collocation
    residual, a floor near eps on every grid (docs/theory.md "The disk's residual floor")."""
    P_fn, mask, wb, tfn, *cfn = P_args(args)
    res, gauge, _, _ = _collocation_residual(grid, P_fn, y, (mask, wb, tfn, cfn[0] if cfn else None), free,
                                             args[0].p0)
    dw, _ = flat.apply(res, gauge)
    return jnp.max(jnp.abs(dw)) / jnp.max(jnp.abs(y[0]))


def _traced_bending_solve(grid, solvers_of, y0, data, max_steps, solvers, descend):
    """The "cond" mode of the core with a bending cable: every branch on stopped data, then one
    differentiable Newton solve from its end, so that the implicit adjoint is compiled once,
    outside the conditionals (a converged first solve costs the final one a single step).
    After a failed first Newton solve: the bending continuation
    (:func:`~activesolid_jax._rims.cable.traced_bending_ladder`), then the energy descent from the
    reference when it does not reach the full K (conservative rims). `solvers_of` is ``(solve,
    pre_of)`` of the core, `solvers` ``(first, wide)``."""
    (solve, pre_of), (solver, solver2) = solvers_of, solvers
    data_s = (data[0].stop_gradient(), _stop(data[1]), _stop(data[2]), _stop(data[3]))
    y1, ok1, steps1 = solve(_stop(y0), solver, data_s)

    def recover():
        def rung(s, y):
            gam_s = scale_bending(data_s[3], s)
            return solve(y, solver2, (*data_s[:3], gam_s), pre_of(gam_s))

        start, reached, lsteps = traced_bending_ladder(rung, _stop(y0))
        n = steps1 + jnp.asarray(lsteps, steps1.dtype)
        if not descend:
            return start, n, jnp.zeros_like(n)

        def descent():
            w_d, dsteps = _energy_descent(grid, data_s[0], _stop(y0[0]), 50 * max_steps, descend, data_s[2],
                                          data_s[3])
            return (w_d, y0[1]), n, jnp.asarray(dsteps, n.dtype)

        return lax.cond(reached, lambda: (start, n, jnp.zeros_like(n)), descent)

    start, n1, descent_steps = lax.cond(ok1, lambda: (y1, steps1, jnp.zeros_like(steps1)), recover)
    y, ok, steps2 = solve(lax.stop_gradient(start), solver2)
    return y, ok, n1 + jnp.asarray(steps2, n1.dtype), descent_steps


@eqx.filter_jit
def _disk_equilibrium_core(grid, mat, rim: _RimData, w0, solver, stability, budget, mode="cond"):
    """The jitted solve: `stability` ``(B_eff, n̄)``, `budget` ``(rtol, max_steps,
    resolution_tol, tol_scale)``."""
    (B_eff, nbar), (rtol, max_steps, resolution_tol, tol_scale), dtype = stability, budget, mat.g.dtype
    mask, wb, follower, tparams, free, gamma = rim.mask, rim.wb, rim.follower, rim.tparams, rim.free, rim.gamma
    descend = rim.descend
    p_ref = lax.stop_gradient(mat.eos(nbar))
    B_ref = lax.stop_gradient(jnp.maximum(B_eff, 0.51 if free else 1e-3) * mat.p0 / p_ref)
    radius = None if gamma is None else lax.stop_gradient(jnp.mean(jnp.abs(grid.partial_theta(w0[:1])[0])))
    # the flat Navier inverse: the Krylov solves' preconditioner, and on every backend the
    # integration preconditioning of the reported `integrated_residual`
    flat = _preconditioner(grid, rim.cbar, free, B_ref, p_ref, dtype, gamma, radius)
    pre = None if solver.is_dense() else flat

    def P_args(a):
        mat_, wb_, tp_, gam_ = a
        cfn = None if gam_ is None else (lambda w_b: cable_force(grid, w_b, gam_))
        return mat_.piola, mask, wb_, (lambda F: _load(grid, follower, tp_, F)), cfn

    args = (mat, wb, tparams, gamma)
    y0 = (_vec(w0), jnp.zeros(3, dtype))
    # acceptance: 1e-9 (1e-4 in float32), or the roundoff floor of the collocated residual,
    # which grows like eps·n_r⁴ (second derivatives with 1/r² at the innermost ring
    # r ≈ π/(4 n_r)): measured 1.9e-10 at 32×64, 2.9e-9 at 64×128
    eps = float(jnp.finfo(dtype).eps)
    tol = max(tolerance("disk_force_tol", dtype), 10 * eps * grid.n_r**4) * tol_scale

    def diagnose(w, lam, data=None):
        return _diagnose(grid, args if data is None else data, (mask, follower, free), w, lam)

    def solve(y_start, solver_, data=None, pre_=pre):
        data = args if data is None else data
        sol = _newton_solve(grid, (P_args, lambda a: a[0].p0), y_start, data, free, (rtol, max_steps), solver_, pre_)
        F, _, _, res_coll, bres = diagnose(*lax.stop_gradient(sol.value), data)
        ok = ((sol.result == optx.RESULTS.successful) & jnp.all(det2(F) > 0) & (res_coll <= tol) & (bres <= tol))
        return sol.value, ok, sol.stats["num_steps"]

    # Newton from the isothermal reference; if it fails (conservative rims), descend the energy,
    # then Newton again with Krylov subspaces of at least _FALLBACK_RESTART (at max|μ| 0.9
    # the flat Navier preconditioner leaves GMRES(10) stagnating above the Newton-step
    # acceptance). `mode` as in the torus core: "cond" (traced callers), "newton", "fallback".
    solver2 = solver if solver.is_dense() else KrylovCollocation(
        solver.rtol, max(solver.restart, _FALLBACK_RESTART), solver.max_restarts)

    def fallback(steps1):
        start, dsteps = _energy_descent(grid, mat.stop_gradient(), _stop(y0[0]), 50 * max_steps, descend,
                                        _stop(tparams), None if gamma is None else _stop(gamma))
        y2, ok2, steps2 = solve((lax.stop_gradient(start), y0[1]), solver2)
        return y2, ok2, steps1 + steps2, jnp.asarray(dsteps, steps2.dtype)

    def pre_of(gam_s):  # the preconditioner of a rung of the bending continuation
        return None if solver.is_dense() else _preconditioner(grid, rim.cbar, free, B_ref, p_ref, dtype, gam_s, radius)

    if descend and mode == "fallback":
        y, ok_newton, steps, descent_steps = fallback(0)
    elif gamma is not None and gamma.bending is not None and mode == "cond":
        y, ok_newton, steps, descent_steps = _traced_bending_solve(grid, (solve, pre_of), y0, args, max_steps,
                                                                   (solver, solver2), descend)
    else:
        y1, ok1, steps1 = solve(y0, solver)
        none = (y1, ok1, steps1, jnp.zeros_like(steps1))
        if descend and mode == "cond":
            y, ok_newton, steps, descent_steps = lax.cond(ok1, lambda: none, lambda: fallback(steps1))
        else:
            y, ok_newton, steps, descent_steps = none
    w, lam = y
    F, scale, trunc, res_coll, bres = diagnose(w, lam)
    res_int = _integrated_residual(grid, P_args, args, lax.stop_gradient(y), free, flat)
    J = det2(F)
    sigma, p, sig_tot, n_phys = mat.stresses(F)
    lam_rel = jnp.max(jnp.abs(lam)) / scale
    ok = (ok_newton & jnp.all(J > 0) & (lax.stop_gradient(res_coll) <= tol) & (lax.stop_gradient(bres) <= tol))
    result = optx.RESULTS.where(ok, optx.RESULTS.successful, optx.RESULTS.nonlinear_divergence)
    wmap = DiskMap(grid, w[..., 0] + 1j * w[..., 1])
    out = DiskEquilibriumSolution(wmap, sigma, p, sig_tot, n_phys, res_coll, result, steps, descent_steps,
                                  jnp.maximum(spectral_tail(grid, wmap.values), lam_rel), resolution_tol, tol,
                                  bres, lam, trunc, integrated_residual=res_int)
    return out, ok, lam_rel, tol


def disk_equilibrium(
    grid: DiskGrid,
    g,
    material: Material,
    options: DiskOptions | None = None,
    controls: SolveControls = SolveControls(),
    initial=None,
) -> DiskEquilibriumSolution:
    """Nonlinear force balance of a disk tissue. See :func:`equilibrium`.

    `material`: the :class:`Material`; `controls`: the solver keywords (:class:`SolveControls`);
    `initial`: a start map (default the isothermal reference). `options` (:class:`DiskOptions`):
    `boundary`, `solver` (:class:`KrylovCollocation`, default, or :class:`DenseCollocation`),
    `refine`, `max_grid`.
    `g` and ``material.density`` may be callables of the complex labels ξ (evaluated on the grid).

    `refine=True` (eager calls): solve, and while the result is converged but not resolved,
    solve again on the doubled grid from the interpolated coarse solution, until it is
    resolved, the next grid would exceed `max_grid`, the estimate stops falling (less than
    a factor 2 per doubling), or the diagnosis says that refinement cannot converge (a
    creased free rim, a loss of ellipticity; a crease verdict without a self-overlapping rim
    is confirmed on the next doubling, where the estimate must have fallen by less than 10×).
    A grid on which Newton does not converge is followed by the next one, solved from its own
    isothermal start. Arrays are interpolated spectrally onto the finer grids (callables are
    evaluated there). The returned solution lives on the last
    grid (``solution.w.grid``); ``solution.refinement`` lists each step as
    ``(n_r, n_theta, resolution, converged)`` and ``solution.refinement_stop`` says why it
    stopped ("resolved", "not converged", "cannot converge", "stalled" or "grid limit").
    """
    options = DiskOptions() if options is None else options
    if options.refine:
        return _refine_disk(grid, g, material, options, controls, initial)
    boundary, solver = options.boundary, options.solver
    rtol, max_steps, fallback = controls.rtol, controls.max_steps, controls.fallback
    if callable(g):
        g = g(grid.xi)
    if callable(material.density):
        material = dataclasses.replace(material, density=material.density(grid.xi))
    solver = check_disk_solver(solver)
    mat = material.at(grid, g)
    g, density = mat.g, mat.density
    dtype = g.dtype
    bc = _resolve_boundary(boundary)
    data = bc.resolve(grid, dtype)
    mask, wb, tfn = data.weight, data.position, data.load
    gamma = data.cable  # its rim stiffness (Γ m², K m⁴) is in the Navier preconditioner (navier_blocks)
    free = not bool(np.any(np.asarray(mask) > 0))
    if free and not bc.follower:
        _check_balanced_traction(grid, tfn(None))
    nbar = grid.mean(density)
    B_eff = mat.stability(nbar, free, "with a free (or traction) boundary, clamp part of the rim instead")
    if rtol is None:
        rtol = tolerance("disk_newton_rtol", dtype)  # Newton step size; acceptance is the residual check
    resolution_tol = controls.resolution(dtype)
    # the load enters the jitted core as data: a dead load array, or σ̄ for a follower load
    follower = bc.follower
    tparams = jnp.asarray(bc.stress, dtype) if follower else tfn(None)
    kind = bc.descent_kind() if bc.descent_kind() in _CONSERVATIVE else ""
    rim = _RimData(jnp.asarray(mask), wb, tparams, gamma, follower, free, _mean_clamp(mask), kind)
    w0 = _start_map(grid, mat, solver, rim, initial)

    def core(mode, rim_=rim, w0_=w0, solver_=solver):
        return _disk_equilibrium_core(grid, mat, rim_, w0_, solver_, (B_eff, nbar),
                                      (rtol, max_steps, float(resolution_tol), _bending_tol_scale(grid, gamma, mat.p0)),
                                      mode)

    if all_concrete(mat, rim, w0):
        out, ok, lam_rel, tol = core("newton")
        if not bool(ok) and gamma is not None and gamma.bending is not None and fallback is not False:
            cont_solver = solver if solver.is_dense() else KrylovCollocation(
                solver.rtol, max(solver.restart, _FALLBACK_RESTART), solver.max_restarts)
            out, ok, lam_rel, tol = _bending_continuation(
                lambda mode, *a: core(mode, *a, solver_=cont_solver), rim, out, ok, lam_rel, tol)
        if not bool(ok) and kind and fallback is not False:
            first_steps = out.num_steps
            out, ok, lam_rel, tol = core("fallback")
            out = eqx.tree_at(lambda o: o.num_steps, out, out.num_steps + first_steps)
    else:
        out, ok, lam_rel, tol = core("cond" if fallback else "newton")
    return _verdict(grid, mat, (out, ok, tol), (rim, bc.loaded), controls, resolution_tol)


def _start_map(grid, mat, solver, rim, initial):
    """The start of the Newton solve: `initial` (checked), or the isothermal reference scaled
    to mean pressure balance with its clamped part moved onto the prescribed rim positions."""
    if initial is not None:
        w0 = jnp.asarray(initial.values if isinstance(initial, DiskMap) else initial)
        w0 = w0.astype(jnp.result_type(mat.g.dtype, 1j))
        grid.check_field(w0, "initial")
        return w0
    w0 = _initial_guess(grid, mat, solver, *_cable_means(rim.gamma))
    w0 = _check_reference(w0, jnp.all(jnp.isfinite(w0)))
    if not rim.free:  # move the clamped part of the guess onto its prescribed positions
        from ._beltrami import harmonic_extension

        wbc = rim.wb[:, 0] + 1j * rim.wb[:, 1]
        w0 = w0 + harmonic_extension(grid, rim.mask * (wbc - w0[0]))
    return w0


def _verdict(grid, mat, solved, rim_of, controls, resolution_tol):
    """The solve's diagnosis, its error (`controls.throw`) and its resolution report.
    `solved` is ``(solution, ok, tolerance)``, `rim_of` ``(_RimData, loaded)``. A failed
    solve is diagnosed on its last iterate: a rim that crossed itself (a crease into itself)
    has no equilibrium in this model, and no grid or step count will find one."""
    (out, ok, tol), (rim, loaded) = solved, rim_of
    g, gamma, free = mat.g, rim.gamma, rim.free
    if is_concrete(ok) and is_concrete(out.w.values) and not bool(ok) and bool(jnp.all(jnp.isfinite(out.w.values))):
        try:
            failed = diagnose_disk(grid, g, mat, out, gamma, free, loaded, converged=False)
        except (np.linalg.LinAlgError, ValueError, FloatingPointError):  # a folded iterate's moduli can be NaN
            failed = None
        out = dataclasses.replace(out, diagnosis=failed)
    if controls.throw:
        creased = out.diagnosis is not None and out.diagnosis.creased
        msg = ("equilibrium: Newton force balance on the disk did not converge (residual above "
               f"{tol:.0e}, or det Dw <= 0: the configuration folds); "
               + (out.diagnosis.message() if creased else "raise `max_steps`, refine the grid or check the "
                  "boundary data"))
        out = check_converged(out, ok, msg, lambda: f"residual={float(out.residual):.3e}, boundary="
                              f"{float(out.boundary_residual):.3e}, steps={int(out.num_steps)}")
    # on a free rim the multipliers are truncation (the net Div P that the grid leaves; the
    # loads were checked balanced above): they are part of `resolution`, never an error
    if is_concrete(ok) and is_concrete(out.resolution) and bool(ok) and float(out.resolution) > resolution_tol:
        out = dataclasses.replace(out, diagnosis=diagnose_disk(grid, g, mat, out, gamma, free, loaded))
    report_resolution("equilibrium", grid, ok, out.resolution, resolution_tol, controls.require_resolved,
                      out.diagnosis)
    return out


def _refine_disk(grid, g, material, options, controls, initial):
    """`refine=True` of :func:`disk_equilibrium` (its docstring)."""
    import warnings

    from .._core.resolution import ResolutionWarning

    if not all_concrete(*(x for x in (g, material.density) if not callable(x))):
        raise TypeError("`refine=True` needs concrete inputs (an eager call, not under jit/grad/vmap)")
    bc = _resolve_boundary(options.boundary)
    for name in ("traction", "position", "clamped", "line_tension"):
        v = getattr(bc, name, None)
        if v is not None and not callable(v) and np.ndim(v) >= 1:
            raise ValueError(f"`refine=True`: give the boundary's `{name}` as a number or a callable of θ, so "
                             "that it can be evaluated on the finer grids (got an array of one grid's nodes)")
    require, throw, max_grid = controls.require_resolved, controls.throw, options.max_grid
    one_grid = dataclasses.replace(options, boundary=bc, refine=False)
    quiet = dataclasses.replace(controls, require_resolved=False, throw=False)
    steps, current, g_cur, d_cur, init = [], grid, g, material.density, initial
    tol = controls.resolution_tol
    creased_before = False

    def next_grid(fine, start):
        """The inputs on the doubled grid `fine` (callables evaluated, arrays interpolated)."""
        return (g if callable(g) else interpolate_field(current, fine, g_cur),
                d_cur if callable(d_cur) else interpolate_field(current, fine, d_cur), start, fine)

    while True:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ResolutionWarning)
            sol = disk_equilibrium(current, g_cur, dataclasses.replace(material, density=d_cur), one_grid, quiet,
                                   init)
        res = float(sol.resolution)
        # a crease verdict from the margin or the curvature alone (no self-overlap) is
        # confirmed on the next doubling: it stops there if that grid says so too and the
        # estimate fell by less than 10× (on the plane-wave benchmark such verdicts on
        # 32×64 were wrong in 3 of 7 cases: those solutions then converged spectrally)
        confirmed = bool(steps) and creased_before and res > 0.1 * steps[-1][2]
        creased_before = sol.diagnosis is not None and sol.diagnosis.creased
        steps.append((current.n_r, current.n_theta, res, bool(sol.converged)))
        last = 2 * current.n_r > max_grid[0] or 2 * current.n_theta > max_grid[1]
        fine = None if last else DiskGrid(2 * current.n_r, 2 * current.n_theta)
        if not bool(sol.converged):
            stop = "not converged"
            d = sol.diagnosis
            if d is not None and d.creased and (current.n_r >= CREASE_CALIBRATED_N_R or confirmed or last):
                stop = "cannot converge"  # the last iterate's rim crosses itself: no equilibrium to refine
            elif fine is not None:  # a grid too coarse for the pattern can fail: try the next, from its own start
                g_cur, d_cur, init, current = next_grid(fine, None)
                continue
        elif bool(sol.resolved):
            stop = "resolved"
        elif sol.diagnosis is not None and sol.diagnosis.refinement_cannot_converge and (
                not sol.diagnosis.creased or bool(sol.diagnosis.self_overlap) or confirmed):
            stop = "cannot converge"
        elif len(steps) > 1 and steps[-2][3] and res > 0.5 * steps[-2][2]:
            stop = "stalled"
        elif last:
            stop = "grid limit"
        else:
            g_cur, d_cur, init, current = next_grid(fine, sol.w.interpolate(fine.xi.ravel()).reshape(fine.shape))
            continue
        break
    sol = dataclasses.replace(sol, refinement=tuple(steps), refinement_stop=stop)
    if throw and not bool(sol.converged):
        d = sol.diagnosis
        seq = ", ".join(f"{nr}×{nt}" for nr, nt, _, _ in steps)
        why = (d.message() if d is not None and d.creased else "raise `max_steps` or check the boundary data")
        check_converged(sol, False, f"equilibrium (refine=True): Newton force balance on the disk did not "
                        f"converge on the grids {seq}; {why}",
                        lambda: f"residual={float(sol.residual):.3e}, steps={int(sol.num_steps)}")
    rtol_ = default_resolution_tol(sol.residual.dtype) if tol is None else float(tol)
    report_resolution("equilibrium", current, sol.converged, sol.resolution, rtol_, require, sol.diagnosis)
    return sol


def _load(grid, follower, tp, F):
    """Nominal boundary load: `tp` itself (dead load) or ``J σ̄ F⁻ᵀ N`` for σ̄ = `tp` (follower)."""
    if not follower:
        return tp
    N = jnp.stack([jnp.cos(grid.theta), jnp.sin(grid.theta)], -1).astype(F.dtype)
    return det2(F)[:, None] * jnp.einsum("ab,kcb,kc->ka", tp, inv2(F), N)


# ---------------------------------------------------------------- linear theory
