"""Nonlinear force balance on the torus (paper eq. div_sigma_tot).

Force balance ``∂α σ^tot_αβ = 0`` is stationarity of the energy (docs/theory.md §3.2)

    E[w] = ∫ [ W_t(Dw; g) + W_p(det Dw) ] dξ,

with ``W_t = p0 sqrt(det g) ‖Dw g^{-1/2}‖_*`` and ``∂W_p/∂J = -P(n_ξ/J)``. The
unknowns are the periodic displacement ``u`` and, with free periods, the
macroscopic deformation gradient ``F̄`` (kept symmetric: that fixes the rotation
gauge; the mean of ``u`` is fixed to zero, the translation gauge). The discrete
gradient of E is ``-dA · div_ξ P`` at the nodes, so the Newton residual *is* the
spectral force residual.

We solve ``M⁻¹ ∇E = 0`` by Newton–Krylov (``optimistix.Newton`` with
``lineax.GMRES``), where ``M`` is the exact Hessian at the flat, stress-free state
(shear modulus ``p0/2``, bulk modulus ``(B - 1/2) p0``), diagonal in Fourier
space. Gradients with respect to ``g``, ``density`` and the EOS parameters come
from ``optimistix.ImplicitAdjoint``: one adjoint linear solve.
"""

from __future__ import annotations

import dataclasses
import equinox as eqx
import jax.numpy as jnp
import lineax as lx
import optimistix as optx
from jax import lax
from jaxtyping import Array, Float

from .._errors import ConvergenceError  # noqa: F401  (re-exported)
from ._beltrami import torus_isothermal
from .._core.geometry import det2
from ._grid import PeriodicGrid
from ._grid import PeriodicMap
from .._core.krylov import FloorGMRES
from .._core.solutions import EquilibriumSolution
from .._core.newton import _NEWTON_STEP_ACCEPT, DampedNewton, _check_reference, _stop
from .._core.stress import Material, pressure_balance_scale
from .._core.tolerances import SolveControls
from ._options import TorusOptions
from .._core.resolution import default_resolution_tol, report_resolution, spectral_tail
from .._core.validate import _fail, all_concrete
from .._errors import check_converged
from .._core.tolerances import tolerance





class TorusEquilibriumSolution(EquilibriumSolution):
    """The force balance on the torus (:func:`equilibrium`): the fields of
    :class:`EquilibriumSolution` and `mean_stress`, the area-averaged total Cauchy stress over
    the physical cell (zero with free periods; the homogenised stress when
    ``TorusOptions.macro_deformation`` imposes F̄). ``w.affine_matrix`` is F̄."""

    w: PeriodicMap
    stress: Array
    pressure: Array
    total_stress: Array
    density: Array
    residual: Array
    result: optx.RESULTS
    num_steps: Array
    descent_steps: Array
    resolution: Array
    resolution_tol: float = eqx.field(static=True)
    residual_tol: float = eqx.field(static=True)
    mean_stress: Array


def _sym(s):
    return jnp.array([[s[0], s[1]], [s[1], s[2]]])


def _affine_hessian_inverse(p_ref, B_ref, area):
    # Hessian of area · p0 [-(a d - b²) + B (a + d)²/2] in (a, b, d) = (F11-1, F12, F22-1)
    H = p_ref * area * jnp.array([[B_ref, 0.0, B_ref - 1.0], [0.0, 2.0, 0.0], [B_ref - 1.0, 0.0, B_ref]])
    return jnp.linalg.inv(H)


def _precondition_u(grid: PeriodicGrid, r: Array, u: Array, p_ref, B_ref) -> Array:
    """Apply the inverse flat Navier operator to a nodal force vector.

    Modes the energy does not see (the mean, the translation gauge, and the
    Nyquist modes, which spectral derivatives zero) are mapped to the identity on
    ``u`` instead, so the preconditioned residual pins them to zero and the Newton
    Jacobian stays non-singular.
    """
    k1, k2 = grid.wavenumbers
    kk = k1**2 + k2**2
    zero = kk == 0
    kk_s = jnp.where(zero, 1.0, kk)
    rh = grid.fft(r)
    uh = grid.fft(u)
    kr = (k1 * rh[..., 0] + k2 * rh[..., 1]) / kk_s  # (k·r̂)/|k|²
    long1, long2 = k1 * kr, k2 * kr
    tr1, tr2 = rh[..., 0] - long1, rh[..., 1] - long2
    scale = 1.0 / (p_ref * grid.cell_area * kk_s)
    x1 = jnp.where(zero, uh[..., 0], scale * (2.0 * tr1 + long1 / B_ref))
    x2 = jnp.where(zero, uh[..., 1], scale * (2.0 * tr2 + long2 / B_ref))
    return jnp.real(grid.ifft(jnp.stack([x1, x2], -1)))


def _precondition_half(grid: PeriodicGrid, v: Array, p_ref, B_ref) -> Array:
    """``M^{-1/2} v``: the symmetric square root of :func:`_precondition_u` on the modes the
    energy sees (zero on the others). The energy descent works in ``v = M^{1/2} u``, where
    the Hessian at the flat state is the identity."""
    k1, k2 = grid.wavenumbers
    kk = k1**2 + k2**2
    zero = kk == 0
    kk_s = jnp.where(zero, 1.0, kk)
    vh = grid.fft(v)
    kr = (k1 * vh[..., 0] + k2 * vh[..., 1]) / kk_s
    long1, long2 = k1 * kr, k2 * kr
    tr1, tr2 = vh[..., 0] - long1, vh[..., 1] - long2
    scale = jnp.sqrt(1.0 / (p_ref * grid.cell_area * kk_s))
    r2, rb = jnp.sqrt(2.0), 1.0 / jnp.sqrt(B_ref)
    x1 = jnp.where(zero, 0.0, scale * (r2 * tr1 + rb * long1))
    x2 = jnp.where(zero, 0.0, scale * (r2 * tr2 + rb * long2))
    return jnp.real(grid.ifft(jnp.stack([x1, x2], -1)))


def _energy_descent(grid, mat, Fm, y0, p_ref, B_ref, HFinv, max_steps):
    """Minimise the discrete energy ``E = Σ (W_t + W_p) dA`` (module docs) by L-BFGS in the
    preconditioned variables ``v = M^{1/2}(u - u₀)`` (and ``L⁻¹(s - s₀)`` for the affine part,
    ``HFinv = L Lᵀ``), from ``y0``; configurations that fold (``det F ≤ 0``) have infinite energy.

    The fallback start of the Newton solve: on strongly anisotropic metrics the Hessian at the
    isothermal reference is indefinite (measured: 55 negative eigenvalues at 32², max|μ| 0.6),
    so Newton's direction is not a descent direction of E and the iteration stalls, while a
    descent method on E goes downhill into the basin of the minimum, where Newton converges
    quadratically. No gradient flows through it (the caller stops it)."""
    free = Fm is None
    dA = grid.cell_area
    u_start = y0[0] if free else y0
    L = jnp.linalg.cholesky(HFinv)

    def unpack(x):
        if free:
            v, t = x
            return u_start + _precondition_half(grid, v, p_ref, B_ref), _sym(y0[1] + L @ t)
        return u_start + _precondition_half(grid, x, p_ref, B_ref), Fm

    def energy(x, _):
        u, Fbar = unpack(x)
        F = _deformation(grid, u, Fbar)
        J = det2(F)
        folded = ~jnp.all(J > 0)
        Fs = jnp.where((J > 0)[..., None, None], F, jnp.eye(2, dtype=F.dtype))
        return jnp.where(folded, jnp.inf, jnp.sum(mat.energy_density(Fs)) * dA)

    x0 = (jnp.zeros_like(u_start), jnp.zeros(3, u_start.dtype)) if free else jnp.zeros_like(u_start)
    tol = tolerance("descent_tol", u_start.dtype)
    sol = optx.minimise(energy, optx.LBFGS(rtol=tol, atol=tol), x0, max_steps=max_steps, throw=False)
    u, Fbar = unpack(sol.value)
    y = (u, jnp.array([Fbar[0, 0], Fbar[0, 1], Fbar[1, 1]])) if free else u
    return y, sol.stats["num_steps"]


def _deformation(grid, u, Fbar):
    return Fbar + grid.jacobian(u)


def _piola_field(grid, u, Fbar, mat):
    return mat.piola(_deformation(grid, u, Fbar))


@eqx.filter_jit
def _initial_guess(grid, mat, Fm):
    """The isothermal reference ``z``, scaled to mean pressure balance (free periods)
    or mapped onto the imposed macroscopic deformation ``Fm``. No gradient flows
    through it: the solution does not depend on the starting point."""
    mat = mat.stop_gradient()
    g, density, eos, p0 = mat.g, mat.density, mat.eos, mat.p0
    dtype = g.dtype
    z = torus_isothermal(grid, g, throw=False).map
    zz, zzb = z.wirtinger()
    Jz = jnp.abs(zz) ** 2 - jnp.abs(zzb) ** 2
    lam = det2(g) ** 0.25 / jnp.sqrt(Jz)  # the conformal factor (paper eq. g-isothermal)
    Az = jnp.real(z.affine_matrix)
    hz = jnp.stack([z.periodic.real, z.periodic.imag], -1)
    if Fm is None:
        lam_bar, n_bar = jnp.mean(lam), jnp.mean(density / Jz)

        s = pressure_balance_scale(eos, n_bar, lam_bar, p0, dtype)
        F0, u0 = s * Az, s * hz
    else:
        F0 = Fm
        u0 = jnp.einsum("ab,...b->...a", Fm @ jnp.linalg.inv(Az), hz)
    u0 = u0 - jnp.mean(u0, axis=(0, 1))
    return lax.stop_gradient(F0), lax.stop_gradient(u0)


@eqx.filter_jit
def _equilibrium_core(grid, mat, Fm, start, B_eff, nbar, budget, mode="cond"):
    """The jitted solve: `start` ``(F0, u0)``, `budget` ``(rtol, max_steps, gmres_restart)``."""
    F0, u0 = start
    rtol, max_steps, gmres_restart = budget
    free = Fm is None
    dtype = mat.g.dtype
    p_ref = lax.stop_gradient(mat.eos(nbar))
    B_ref = lax.stop_gradient(jnp.maximum(B_eff, 0.51 if free else 1e-3) * mat.p0 / p_ref)
    area = grid.length**2
    HFinv = _affine_hessian_inverse(p_ref, B_ref, area)
    dA = grid.cell_area

    def residual(y, args):
        mat_, Fm_ = args
        if free:
            u, s_ = y
            Fbar = _sym(s_)
        else:
            u = y
            Fbar = Fm_
        P = _piola_field(grid, u, Fbar, mat_)
        force = -dA * grid.tensor_divergence(P)  # = ∂E/∂u
        ru = _precondition_u(grid, force, u, p_ref, B_ref)
        if not free:
            return ru
        Ptot = jnp.sum(P, axis=(0, 1)) * dA
        gs = jnp.array([Ptot[0, 0], Ptot[0, 1] + Ptot[1, 0], Ptot[1, 1]])
        return ru, HFinv @ gs

    y0 = (u0, jnp.array([F0[0, 0], 0.5 * (F0[0, 1] + F0[1, 0]), F0[1, 1]])) if free else u0
    args = (mat, None if free else Fm)
    newton, adjoint = _newton_and_adjoint(grid, dtype, rtol, gmres_restart)
    res_tol = force_tolerance(grid, dtype)
    kmin = 2 * jnp.pi / grid.length

    def unpack(y):
        return (y[0], _sym(y[1])) if free else (y, Fm)

    def force_residual(u, Fbar):
        F = _deformation(grid, u, Fbar)
        res = jnp.max(jnp.abs(grid.tensor_divergence(mat.piola(F)))) / (kmin * jnp.max(jnp.abs(mat.tension_piola(F))))
        return res, jnp.all(det2(F) > 0)

    def solve(y_start):
        sol = optx.root_find(residual, newton, y_start, args, max_steps=max_steps, throw=False, adjoint=adjoint)
        res, unfolded = force_residual(*unpack(lax.stop_gradient(sol.value)))
        ok = (sol.result == optx.RESULTS.successful) & unfolded & (res <= res_tol)
        return sol.value, ok, sol.stats["num_steps"]

    # Newton from the isothermal reference; if it fails, descend the energy first (the
    # globalisation of the robust-solves issue) and run Newton again from there. `mode`
    # (static): "cond" does both under lax.cond (traced callers); "newton" only the first
    # attempt and "fallback" only the second (eager callers, so that the fallback is compiled
    # only when a solve needs it).
    def fallback(steps1):
        start, descent_steps = _energy_descent(grid, mat.stop_gradient(), *_stop((Fm, y0)), p_ref, B_ref, HFinv,
                                               50 * max_steps)
        y2, ok2, steps2 = solve(lax.stop_gradient(start))
        return y2, ok2, steps1 + steps2, jnp.asarray(descent_steps, steps2.dtype)

    if mode == "fallback":
        y, ok_newton, steps, descent_steps = fallback(0)
    else:
        y1, ok1, steps1 = solve(y0)
        none = (y1, ok1, steps1, jnp.zeros_like(steps1))
        if mode == "newton":
            y, ok_newton, steps, descent_steps = none
        else:
            y, ok_newton, steps, descent_steps = lax.cond(ok1, lambda: none, lambda: fallback(steps1))
    u, Fbar = unpack(y)
    res, _ = force_residual(u, Fbar)
    return _torus_solution(grid, mat, (u, Fbar), (ok_newton, res, res_tol), (steps, descent_steps))


def force_tolerance(grid, dtype) -> float:
    """The acceptance of the torus force balance on its relative force residual
    ``max|Div P| / (k_min max|P_t|)``: ``torus_force_tol`` (1e-9 in float64, 1e-4 in float32)
    or the roundoff floor of the spectral residual, ``10 eps (n/2)²`` (a second derivative of
    the map: an error ``eps |u|`` in the unknowns is amplified by up to ``(n/2)²`` relative
    to ``k_min``), whichever is larger. The floor decides in float32 from 32² on (3.1e-4 at
    32², 1.2e-3 at 64², where the residual stalls at 1.6e-4); in float64 it stays below 1e-9
    up to about 1300²."""
    eps = float(jnp.finfo(dtype).eps)
    return max(tolerance("torus_force_tol", dtype), 10 * eps * (grid.n // 2) ** 2)


def _newton_and_adjoint(grid, dtype, rtol, gmres_restart):
    """The torus solve's globalised (line-searched) inexact Newton, whose GMRES per step aims
    at a relative residual of 1e-7 (relative to max|R|, FloorGMRES) and is used if it reached
    1e-2; and its implicit adjoint, which solves with the transposed Jacobian of the
    *preconditioned* residual, matrix-free by GMRES (optimistix's default would materialise
    the dense Jacobian and LU-factor it: 45x the forward solve at n = 64, 8.6 GB at n = 128)."""
    lin_rtol = tolerance("torus_newton_step_rtol", dtype)
    newton = DampedNewton(rtol, rtol, FloorGMRES(rtol=lin_rtol, restart=gmres_restart, max_steps=50,
                                                 accept=_NEWTON_STEP_ACCEPT))
    adj_rtol = tolerance("torus_adjoint_rtol", dtype)
    adjoint = optx.ImplicitAdjoint(
        linear_solver=lx.GMRES(rtol=adj_rtol, atol=adj_rtol * grid.length, restart=gmres_restart,
                               max_steps=50 * gmres_restart)
    )
    return newton, adjoint


def _torus_solution(grid, mat, root, verdict, counts) -> tuple[TorusEquilibriumSolution, Array]:
    """The solution at the root ``(u, F̄)`` with its stresses, mean stress and resolution;
    `verdict` ``(Newton ok, force residual, its tolerance)``, `counts` ``(Newton steps, descent
    steps)``. Returns ``(solution, ok)``."""
    (u, Fbar), (ok_newton, res, res_tol) = root, verdict
    F = _deformation(grid, u, Fbar)
    J = det2(F)
    sigma, p, sig_tot, n_phys = mat.stresses(F)
    # mean Cauchy stress over the physical cell: (1/|Ω|) ∫ σ_tot J dξ
    mean_stress = jnp.sum(sig_tot * J[..., None, None], axis=(0, 1)) / jnp.sum(J)
    ok = ok_newton & jnp.all(J > 0) & (lax.stop_gradient(res) <= res_tol)
    result = optx.RESULTS.where(ok, optx.RESULTS.successful, optx.RESULTS.nonlinear_divergence)
    w = PeriodicMap.from_displacement(grid, Fbar, u)
    resolution = spectral_tail(grid, u[..., 0] + 1j * u[..., 1], jnp.max(jnp.abs(w.values - jnp.mean(w.values))))
    sol = TorusEquilibriumSolution(w, sigma, p, sig_tot, n_phys, res, result, *counts, resolution,
                                   default_resolution_tol(mat.g.dtype), res_tol, mean_stress)
    return sol, ok


def torus_equilibrium(
    grid: PeriodicGrid,
    g: Float[Array, "n n 2 2"],
    material: Material,
    options: TorusOptions | None = None,
    controls: SolveControls = SolveControls(),
) -> TorusEquilibriumSolution:
    """Force balance on the torus (the implementation behind :func:`equilibrium`):
    Newton–Krylov on the energy of docs/theory.md §3.2 with the energy-descent fallback.
    `material` is the :class:`Material`, `options` the :class:`TorusOptions`
    (`macro_deformation`, `gmres_restart`) and `controls` the solver keywords."""
    options = TorusOptions() if options is None else options
    macro_deformation = options.macro_deformation
    rtol, max_steps, throw, fallback = controls.rtol, controls.max_steps, controls.throw, controls.fallback
    gmres_restart = options.gmres_restart
    gmres_restart = 40 if gmres_restart is None else int(gmres_restart)
    mat = material.at(grid, g)
    dtype = mat.g.dtype
    nbar = jnp.mean(mat.density)
    free = macro_deformation is None
    B_eff = mat.stability(nbar, free, "with free periods; impose `options.macro_deformation` to fix the area instead")
    if not free:
        Fm = jnp.asarray(macro_deformation, dtype)
        if Fm.shape != (2, 2):
            raise ValueError(f"`options.macro_deformation` must have shape (2, 2), got {Fm.shape}")
        Fm = _fail(Fm, ~jnp.all(jnp.isfinite(Fm)) | ~(det2(Fm) > 0), "`options.macro_deformation` must be finite with det > 0")
    if rtol is None:
        rtol = tolerance("torus_newton_rtol", dtype)
    resolution_tol = controls.resolution(dtype)

    F0, u0 = _initial_guess(grid, mat, None if free else Fm)
    u0 = _check_reference(u0, jnp.all(jnp.isfinite(F0)) & jnp.all(jnp.isfinite(u0)))

    def core(mode):
        return _equilibrium_core(grid, mat, None if free else Fm, (F0, u0), B_eff, nbar,
                                 (rtol, max_steps, gmres_restart), mode)

    if all_concrete(mat, None if free else Fm):
        sol, ok = core("newton")
        if not bool(ok) and fallback is not False:
            first_steps = sol.num_steps
            sol, ok = core("fallback")
            sol = eqx.tree_at(lambda o: o.num_steps, sol, sol.num_steps + first_steps)
    else:
        sol, ok = core("cond" if fallback else "newton")
    if throw:
        msg = ("equilibrium: Newton–Krylov force balance did not converge (force residual above "
               f"{sol.residual_tol:.0e}, or det Dw <= 0: the configuration folds); raise `max_steps` or check the "
               "inputs")
        sol = check_converged(sol, ok, msg, lambda: f"residual={float(sol.residual):.3e}, steps={int(sol.num_steps)}, "
                              f"descent steps={int(sol.descent_steps)}")
    if resolution_tol != sol.resolution_tol:
        sol = dataclasses.replace(sol, resolution_tol=resolution_tol)
    report_resolution("equilibrium", grid, ok, sol.resolution, resolution_tol, controls.require_resolved)
    return sol
