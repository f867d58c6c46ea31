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

import abc
import dataclasses
from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx
from jax import lax
from jaxtyping import Array, Float

from .._errors import ConvergenceError  # noqa: F401
from ._grid import DiskGrid, DiskMap
from ._beltrami import _integrate_gradient, _mu_analytic_completion, _natural_jit, _value_at_origin
from ._modes import (AbstractDiskSolver, FloorGMRES, KrylovCollocation, NavierPreconditioner, airy_solve, check_disk_solver,
                          gradient_energy_sqrt_inverse_apply)
from .._core.geometry import det2, inv2
from .._core.newton import _NEWTON_STEP_ACCEPT, DampedNewton
from .._core.newton import _check_reference, _stop
from .._core.solutions import EquilibriumSolution, LinearSolution
from .._core.stress import airy_stress
from .._core.stress import (Material, first_piola, linear_stress_from_gradient, pressure_balance_scale, resolve_eos,
                      stress_from_jacobian)
from .._core.resolution import default_resolution_tol, interpolate_field, report_resolution, spectral_tail
from .._rims.diagnosis import CREASE_CALIBRATED_N_R, diagnose_disk
from .._core.validate import _fail, all_concrete, check_scalar_field, is_concrete
from .._errors import check_converged
from .._rims.cable import RimCable, bending_ladder, periodic_rim_energy, scale_bending
from .._rims.conditions import AbstractRim, Clamped, Free, Mixed, StressTraction, Traction  # noqa: F401
from ._rims import _boundary_field  # noqa: F401  (registers the disk's rim resolvers)

AbstractBoundary = AbstractRim  # the disk's name for the family's base class
from .._core.tolerances import tolerance


# ------------------------------------------------------------ boundary conditions
def _rim_theta_derivative(grid, f):
    """``∂_θ`` of a complex sample on the rim nodes (the grid's Fourier derivative)."""
    return grid.partial_theta(f[None, :])[0]


def _as_cable(cable) -> RimCable:
    return cable if isinstance(cable, RimCable) else RimCable(cable, None)


def _rim_energy_of(grid, cable: RimCable):
    """``w_b ↦ ∮ (Γ + ½Kκ²) ds`` (`w_b` the rim positions ``(n_theta, 2)``;
    :func:`~activesolid_jax._rims.cable.periodic_rim_energy`)."""
    def energy(w_b):
        return periodic_rim_energy(cable, w_b[:, 0] + 1j * w_b[:, 1], 2 * np.pi)
    return energy


def cable_force(grid, w_b, cable):
    """The force of a rim cable per unit Lagrangian arc length, ``-δE_rim/δw`` for the rim
    energy ``∮ (Γ + ½Kκ²) ds`` (docs/theory.md "The bending cable"; `cable` a
    :class:`~activesolid_jax._rims.cable.RimCable`, or an array ``Γ (n_theta,)`` for a line tension
    alone). `w_b` the rim positions ``(n_theta, 2)``; returns ``(n_theta, 2)``. For a line
    tension it is ``∂_θ(Γ t̂)``, ``t̂ = ∂_θ w / |∂_θ w|``; on a circle of radius R with uniform
    ``Γ, K`` it is ``-(Γ - K/(2R²)) N``: the Laplace pressure of the cable, with bending
    acting as a negative line tension. With bending, the force is minus the gradient of the
    trapezoidal rim energy over the node weight ``2π/n_θ`` (the discrete variation)."""
    cable = _as_cable(cable)
    if cable.bending is None:
        z = w_b[:, 0] + 1j * w_b[:, 1]
        zt = _rim_theta_derivative(grid, z)
        t = zt / jnp.abs(zt)
        f = _rim_theta_derivative(grid, cable.tension * t)
        return jnp.stack([f.real, f.imag], -1).astype(w_b.dtype)
    bend = RimCable(None, cable.bending)
    f = -(grid.n_theta / (2 * np.pi)) * jax.grad(_rim_energy_of(grid, bend))(w_b)
    return f if cable.tension is None else f + cable_force(grid, w_b, cable.tension)


def cable_energy(grid, w_b, cable):
    """``∮ (Γ + ½Kκ²) ds`` of the rim `w_b` (trapezoidal rule, spectrally exact for smooth rims)."""
    return _rim_energy_of(grid, _as_cable(cable))(w_b)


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


# --------------------------------------------------------------- solution types
class DiskEquilibriumSolution(EquilibriumSolution):
    """The force balance on the disk (:func:`equilibrium`): the fields of
    :class:`EquilibriumSolution` (`residual` at the interior nodes, without the θ-Nyquist
    component that the collocation replaces) and

    - `boundary_residual`: the max error of the rim condition in the same units (clamped rows
      in units of length × stress scale);
    - `multipliers`: the gauge multipliers (zero for balanced loads; on a free rim a net force
      that only truncation creates, part of `resolution`);
    - `truncation`: the part of ``Div P`` that the collocation does not solve (its θ-Nyquist
      component and the force balance at the rim nodes, where the rim condition stands
      instead; relative like `residual`: a truncation indicator, small when the grid resolves
      the solution);
    - `diagnosis`: a :class:`RimDiagnosis` of the rim and the interior (what limits the
      resolution; docs/theory.md "The free rim"), computed when a converged solve is not
      resolved or a solve failed, else None;
    - `refinement`, `refinement_stop` (``DiskOptions(refine=True)``): the grid sequence with
      each step's ``(n_r, n_theta, resolution, converged)``, and why it stopped; else None.

    ``w.boundary()`` is the tissue's rim.
    """

    w: DiskMap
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
    boundary_residual: Array
    multipliers: Array
    truncation: Array
    diagnosis: object = None
    refinement: tuple | None = eqx.field(static=True, default=None)
    refinement_stop: str | None = eqx.field(static=True, default=None)


class DiskLinearSolution(LinearSolution):
    """The linearised response on the disk (:func:`linear_equilibrium`): the fields of
    :class:`LinearSolution` and `conformal` (the conformal part ``ν`` of the
    conformal–isogonal decomposition, complex), `residual` and `result` of the collocated
    solve."""

    displacement: Array
    total_stress: Array
    airy: Array
    resolution: Array
    resolution_tol: float = eqx.field(static=True)
    conformal: Array
    residual: Array
    result: optx.RESULTS

    @property
    def converged(self) -> Array:
        """The collocated linear solve succeeded."""
        return self.result == optx.RESULTS.successful


def _vec(c):
    return jnp.stack([jnp.real(c), jnp.imag(c)], -1)


def _rigid_modes(grid: DiskGrid, dtype):
    xi = grid.xi
    one = jnp.ones(grid.shape, dtype)
    zero = jnp.zeros(grid.shape, dtype)
    t1 = jnp.stack([one, zero], -1)
    t2 = jnp.stack([zero, one], -1)
    rot = jnp.stack([-xi.imag, xi.real], -1).astype(dtype)
    return t1, t2, rot


def _collocation_residual(grid, P_fn, w, lam, mask, wb, traction_fn, free, scale, cable_fn=None):
    """Interior ``Div P`` (+ rigid-mode multipliers), boundary rows, gauge rows.

    The θ-Nyquist checkerboard ``(-1)^k`` is invisible to first derivatives, so on
    the interior rings its component of the force balance is replaced by the
    condition that the checkerboard component of ``w`` vanish there (spectrally
    small for a resolved solution). The boundary rows are imposed in full;
    ``cable_fn(w_b)`` (optional) is the rim cable's force, added to the load.
    """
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


def _newton_solve(grid, P_fn_args, y0, args, free, rtol, max_steps, scale_fn, solver, pre=None):
    """Newton on the collocation residual, globalised by a backtracking line search on
    ``½‖R‖²`` (:class:`~activesolid_jax._core.newton.DampedNewton`).

    Krylov backend: Newton–Krylov on the residual left-preconditioned by the Navier pair
    blocks `pre` (the exact inverse of the flat linearised operator), so each Newton step
    and the implicit adjoint are matrix-free GMRES solves whose iteration count does not
    grow with the grid; the preconditioner is part of the residual, so the transposed
    solve of the adjoint is preconditioned too. Dense backend: Newton with an LU of the
    assembled Jacobian (the small-grid reference).
    """
    def fn(y, a):
        a, pre_ = a
        w, lam = y
        P_fn, mask, wb, tfn, *cfn = P_fn_args(a)
        res, gauge, _, _ = _collocation_residual(grid, P_fn, w, lam, mask, wb, tfn, free, scale_fn(a),
                                                 cfn[0] if cfn else None)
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


#: rims whose load derives from a potential, so that the force balance minimises an energy
#: (the energy-descent fallback applies): "dead" (Free, Traction), "clamped" (Clamped),
#: "follower" (StressTraction with an isotropic σ̄ = s I, potential ``s ∫ J``)
_CONSERVATIVE = ("dead", "clamped", "follower")


_CLAMP_SPRING = 4.0


def _energy_descent(grid, mat, w0, max_steps, kind="dead", load=None, gamma=None):
    """Minimise the quadrature energy of the disk (docs/theory.md §3.2, as on the torus),

        E(w) = Σ weights (W_t + W_p)(Dw) - (load potential),

    by L-BFGS in the variables ``v = A^{1/2}(w - w0)``, ``A`` the per-mode quadrature
    Dirichlet energy (:func:`gradient_energy_sqrt_inverse_apply`); configurations that fold
    have infinite energy. The load potential by `kind`: "dead" ``∮ t·w dθ`` (trapezoidal,
    `load` the nominal traction ``(n_theta, 2)``; zero for a free rim), "follower"
    ``s Σ weights det Dw`` (`load` ``σ̄ = s I``: ``δ ∫ J = ∮ cof(F) N·δw``), "clamped" none,
    with the correction multiplied by ``1 - r²`` so that the rim keeps ``w0 = w_b``. The
    fallback start of the Newton solve: its minimiser differs from the collocation solution
    by the truncation error, and Newton converges from there. A rim cable `gamma` adds its
    energy ``∮ Γ |∂_θ w| dθ``. No gradient flows through it (the caller stops it)."""
    wts = grid.weights.astype(w0.dtype)
    def unpack(v):
        return w0 + gradient_energy_sqrt_inverse_apply(grid, v)

    def energy(v, _):
        w = unpack(v)
        F = grid.jacobian(w)
        J = det2(F)
        Fs = jnp.where((J > 0)[..., None, None], F, jnp.eye(2, dtype=F.dtype))
        E = jnp.sum(wts * mat.energy_density(Fs))
        if kind == "dead":
            E = E - (2 * np.pi / grid.n_theta) * jnp.sum(load * w[0])
        elif kind == "follower":
            E = E - load[0, 0] * jnp.sum(wts * J)
        elif kind == "clamped":  # a stiff spring to the prescribed rim w_b = w0[0]; Newton then imposes it exactly
            E = E + _CLAMP_SPRING * mat.p0 * grid.n_r * (np.pi / grid.n_theta) * jnp.sum((w[0] - w0[0]) ** 2)
        if gamma is not None:
            E = E + cable_energy(grid, w[0], gamma)
        return jnp.where(jnp.all(J > 0), E, jnp.inf)

    tol = tolerance("descent_tol", w0.dtype)
    sol = optx.minimise(energy, optx.LBFGS(rtol=tol, atol=tol), jnp.zeros_like(w0), max_steps=max_steps,
                        throw=False)
    return unpack(sol.value), sol.stats["num_steps"]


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


def cable_pair_response(grid, tension, bending, dtype, radius=1.0):
    """``(α, β)`` per Fourier mode of the rim force of a uniform cable (`tension` Γ, `bending`
    K) linearised at the circle of `radius` (default: the unit circle): ``Û e^{imθ} ↦ α_m Û e^{imθ} + β_m conj(Û) e^{i(2-m)θ}``
    (the form every rotation-invariant real-linear rim operator takes; `navier_blocks`).
    Measured on the discrete force itself (two forward products per mode), so the grid's
    shortest waves and the self-paired modes are exact: the preconditioner stays the exact
    inverse of the flat operator with a cable."""
    n = grid.n_theta
    cab = RimCable(jnp.full(n, tension, dtype), jnp.full(n, bending, dtype))
    x0 = (radius * _vec(grid.xi[0])).astype(dtype)
    th = jnp.asarray(grid.theta, dtype)
    ms = jnp.arange(n)
    e = jnp.exp(1j * ms[:, None] * th[None, :])  # (n, n): mode m at the nodes
    tangents = jnp.concatenate([_vec(e), _vec(1j * e)]).astype(dtype)  # Û = 1 and Û = i
    lin = jax.vmap(lambda d: jax.jvp(lambda v: cable_force(grid, v, cab), (x0,), (d,))[1])(tangents)
    L = jnp.fft.fft(lin[..., 0] + 1j * lin[..., 1], axis=-1) / n
    L1, Li = L[:n], L[n:]
    partner = (2 - np.arange(n)) % n
    alpha = jnp.real(0.5 * (L1[ms, ms] - 1j * Li[ms, ms]))
    beta = jnp.real(0.5 * (L1[ms, partner] + 1j * Li[ms, partner]))
    return alpha, beta


def _cable_means(cable):
    """A rim cable's mean line tension ``Γ`` and bending stiffness ``K`` (0 without one)."""
    if cable is None:
        return 0.0, 0.0
    cable = _as_cable(cable)
    return cable.mean_tension(), cable.mean_bending()


def _mean_clamp(mask) -> float:
    return float(np.mean(np.asarray(mask, float)))


@eqx.filter_jit
def _initial_guess(grid, mat, solver, gamma_bar=0.0, bending_bar=0.0):
    """The isothermal reference scaled so that the mean pressure balances the mean tension
    (and a rim cable's mean Γ and K: on a uniform disk of radius R,
    ``R P(n/R²) = p0 + Γ - K/(2R²)``)."""
    mat, gamma_bar, bending_bar = mat.stop_gradient(), lax.stop_gradient(gamma_bar), lax.stop_gradient(bending_bar)
    g, density, eos, p0 = mat.g, mat.density, mat.eos, mat.p0
    z, u, _ = _natural_jit(grid, g, solver)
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


@eqx.filter_jit
def _disk_equilibrium_core(grid, mat, rim: _RimData, w0, rtol, max_steps, solver, B_eff, nbar, resolution_tol=1e-6,
                           mode="cond", tol_scale=1.0):
    dtype = mat.g.dtype
    mask, wb, follower, tparams, free, gamma = rim.mask, rim.wb, rim.follower, rim.tparams, rim.free, rim.gamma
    descend = rim.descend
    pre = None
    if not solver.is_dense():
        p_ref = lax.stop_gradient(mat.eos(nbar))
        B_ref = lax.stop_gradient(jnp.maximum(B_eff, 0.51 if free else 1e-3) * mat.p0 / p_ref)
        radius = None if gamma is None else lax.stop_gradient(jnp.mean(jnp.abs(grid.partial_theta(w0[:1])[0])))
        pre = _preconditioner(grid, rim.cbar, free, B_ref, p_ref, dtype, gamma, radius)

    def P_args(a):
        mat_, wb_, tp_, gam_ = a
        cfn = None if gam_ is None else (lambda w_b: cable_force(grid, w_b, gam_))
        return mat_.piola, mask, wb_, (lambda F: _load(grid, follower, tp_, F)), cfn

    args = (mat, wb, tparams, gamma)
    cable_fn = None if gamma is None else (lambda w_b: cable_force(grid, w_b, gamma))
    y0 = (_vec(w0), jnp.zeros(3, dtype))
    # acceptance: 1e-9 (1e-4 in float32), or the roundoff floor of the collocated residual,
    # which grows like eps·n_r⁴ (second derivatives with 1/r² at the innermost ring
    # r ≈ π/(4 n_r)): measured 1.9e-10 at 32×64, 2.9e-9 at 64×128
    eps = float(jnp.finfo(dtype).eps)
    tol = max(tolerance("disk_force_tol", dtype), 10 * eps * grid.n_r**4) * tol_scale

    def diagnose(w, lam):
        F = grid.jacobian(w)
        scale = jnp.max(jnp.abs(mat.tension_piola(F)))
        _, _, div, rb = _collocation_residual(grid, mat.piola, w, lam, mask, wb,
                                              lambda F_: _load(grid, follower, tparams, F_), free, mat.p0, cable_fn)
        res_coll = jnp.max(jnp.abs((div - grid.nyquist(div))[1:])) / scale  # what the collocation solves
        # what it does not solve: the θ-Nyquist part of Div P on the interior rings, and Div P
        # at the rim nodes (where the boundary condition stands instead); small when resolved
        trunc = jnp.maximum(jnp.max(jnp.abs(grid.nyquist(div)[1:])), jnp.max(jnp.abs(div[0]))) / scale
        bres = jnp.max(jnp.abs(rb)) / scale
        return F, scale, trunc, res_coll, bres

    def solve(y_start, solver_):
        sol = _newton_solve(grid, P_args, y_start, args, free, rtol, max_steps, lambda a: a[0].p0, solver_, pre)
        F, _, _, res_coll, bres = diagnose(*lax.stop_gradient(sol.value))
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

    if descend and mode == "fallback":
        y, ok_newton, steps, descent_steps = fallback(0)
    else:
        y1, ok1, steps1 = solve(y0, solver)
        none = (y1, ok1, steps1, jnp.zeros_like(steps1))
        if descend and mode == "cond":
            y, ok_newton, steps, descent_steps = lax.cond(ok1, lambda: none, lambda: fallback(steps1))
        else:
            y, ok_newton, steps, descent_steps = none
    w, lam = y
    F, scale, trunc, res_coll, bres = diagnose(w, lam)
    J = det2(F)
    sigma, p, sig_tot, n_phys = mat.stresses(F)
    lam_rel = jnp.max(jnp.abs(lam)) / scale
    ok = (ok_newton & jnp.all(J > 0) & (lax.stop_gradient(res_coll) <= tol) & (lax.stop_gradient(bres) <= tol))
    result = optx.RESULTS.where(ok, optx.RESULTS.successful, optx.RESULTS.nonlinear_divergence)
    wmap = DiskMap(grid, w[..., 0] + 1j * w[..., 1])
    out = DiskEquilibriumSolution(wmap, sigma, p, sig_tot, n_phys, res_coll, result, steps, descent_steps,
                                  jnp.maximum(spectral_tail(grid, wmap.values), lam_rel), resolution_tol, tol,
                                  bres, lam, trunc)
    return out, ok, lam_rel, tol


def _bending_tol_scale(grid, cable, p0) -> float:
    """The factor by which a bending cable raises the roundoff floor of the collocated
    residual: ``1 + K (n_θ/2)² / p0``, the ratio of the rim's bending stiffness ``K m⁴`` to
    the bulk's ``p0 m²`` at the grid's shortest rim wave, by which the condition number of
    the system grows (measured at 32×64: Newton stalls at 1e-8 with K = 0.016, over the bare
    floor 2.3e-9). Rounded up to a power of two, so that a continuation in K reuses one
    compiled solve; 1 when K is traced (the strict floor)."""
    if cable is None or cable.bending is None or not is_concrete(cable.bending) or not is_concrete(p0):
        return 1.0
    k = float(np.max(np.asarray(cable.bending))) * (grid.n_theta / 2) ** 2 / float(p0)
    return float(2.0 ** np.ceil(np.log2(1.0 + k)))


def _bending_continuation(core, rim, out, ok, lam_rel, tol):
    """Follow the equilibrium in the bending stiffness when Newton from the isothermal start
    fails with a bending cable (:func:`~activesolid_jax._rims.cable.bending_ladder`: ``K → sK``,
    each a Newton solve from the last on the same compiled core). Near a rim point of high
    curvature a small K already moves the rim far (K = 0.001 moved a 16×32 rim by 2% of its
    radius), beyond the basin of Newton's method from the bare start; each step of the
    ladder stays inside it. Returns the first solve's results when the ladder does not
    reach K."""
    steps = [out.num_steps]

    def solve(scale, start):
        rim_s = eqx.tree_at(lambda r: r.gamma, rim, scale_bending(rim.gamma, scale))
        res = core("newton", rim_s) if start is None else core("newton", rim_s, start)
        steps[0] = steps[0] + res[0].num_steps
        return res, bool(res[1]), res[0].w.values

    def solve_bare():
        rim_0 = eqx.tree_at(lambda r: r.gamma, rim, scale_bending(rim.gamma, 0.0))
        res = core("newton", rim_0)
        if not bool(res[1]) and rim.descend:
            res = core("fallback", rim_0)
        steps[0] = steps[0] + res[0].num_steps
        return res, bool(res[1]), res[0].w.values

    res, reached = bending_ladder(solve, solve_bare)
    if not reached:
        return out, ok, lam_rel, tol
    o, k, lr, t = res
    return eqx.tree_at(lambda x: x.num_steps, o, steps[0]), k, lr, t


def disk_equilibrium(
    grid: DiskGrid,
    g,
    *,
    density=1.0,
    bulk_modulus=None,
    p0=1.0,
    eos: Callable | None = None,
    boundary: AbstractBoundary | str = "free",
    initial=None,
    rtol: float | None = None,
    max_steps: int = 50,
    throw: bool = True,
    solver: AbstractDiskSolver | None = None,
    resolution_tol: float | None = None,
    require_resolved: bool = False,
    fallback: bool | None = None,
    refine: bool = False,
    max_grid: tuple[int, int] = (128, 256),
) -> DiskEquilibriumSolution:
    """Nonlinear force balance of a disk tissue. See :func:`equilibrium`.

    `solver`: :class:`KrylovCollocation` (default; Newton–Krylov preconditioned by the
    per-mode Navier blocks) or :class:`DenseCollocation` (Newton with dense LU).
    `g` and `density` may be callables of the complex labels ξ (evaluated on the grid).

    `refine=True` (eager calls): solve, and while the result is converged but not resolved,
    solve again on the doubled grid from the interpolated coarse solution, until it is
    resolved, the next grid would exceed `max_grid`, the estimate stops falling (less than
    a factor 2 per doubling), or the diagnosis says that refinement cannot converge (a
    creased free rim, a loss of ellipticity; a crease verdict without a self-overlapping rim
    is confirmed on the next doubling, where the estimate must have fallen by less than 10×).
    A grid on which Newton does not converge is
    followed by the next one, solved from its own isothermal start. Array inputs are interpolated spectrally onto
    the finer grids (callables are evaluated there). The returned solution lives on the last
    grid (``solution.w.grid``); ``solution.refinement`` lists each step as
    ``(n_r, n_theta, resolution, converged)`` and ``solution.refinement_stop`` says why it
    stopped ("resolved", "not converged", "cannot converge", "stalled" or "grid limit").
    """
    if refine:
        return _refine_disk(grid, g, dict(density=density, bulk_modulus=bulk_modulus, p0=p0, eos=eos,
                                          boundary=boundary, rtol=rtol, max_steps=max_steps, throw=throw,
                                          solver=solver, resolution_tol=resolution_tol,
                                          require_resolved=require_resolved, fallback=fallback),
                            initial, max_grid)
    if callable(g):
        g = g(grid.xi)
    if callable(density):
        density = density(grid.xi)
    solver = check_disk_solver(solver)
    mat = Material.from_arguments(grid, g, density, bulk_modulus, p0, eos)
    g, density, eos, p0 = mat.g, mat.density, mat.eos, mat.p0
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
    if resolution_tol is None:
        resolution_tol = default_resolution_tol(dtype)
    if initial is None:
        w0 = _initial_guess(grid, mat, solver, *_cable_means(gamma))
        w0 = _check_reference(w0, jnp.all(jnp.isfinite(w0)))
        if not free:  # move the clamped part of the guess onto its prescribed positions
            from ._beltrami import harmonic_extension

            wbc = wb[:, 0] + 1j * wb[:, 1]
            w0 = w0 + harmonic_extension(grid, jnp.asarray(mask) * (wbc - w0[0]))
    else:
        w0 = jnp.asarray(initial.values if isinstance(initial, DiskMap) else initial).astype(jnp.result_type(dtype, 1j))
        grid.check_field(w0, "initial")
    # the load enters the jitted core as data: a dead load array, or σ̄ for a follower load
    follower = bc.follower
    tparams = jnp.asarray(bc.stress, dtype) if follower else tfn(None)
    kind = bc.descent_kind() if bc.descent_kind() in _CONSERVATIVE else ""
    rim = _RimData(jnp.asarray(mask), wb, tparams, gamma, follower, free, _mean_clamp(mask), kind)

    def core(mode, rim_=rim, w0_=w0, solver_=solver):
        return _disk_equilibrium_core(grid, mat, rim_, w0_, rtol, max_steps, solver_, B_eff, nbar,
                                      float(resolution_tol), mode, _bending_tol_scale(grid, gamma, mat.p0))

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
    loaded = bc.loaded
    # a failed solve is diagnosed on its last iterate: a rim that crossed itself (a crease
    # into itself) has no equilibrium in this model, and no grid or step count will find one
    if is_concrete(ok) and is_concrete(out.w.values) and not bool(ok) and bool(jnp.all(jnp.isfinite(out.w.values))):
        try:
            failed = diagnose_disk(grid, g, density, eos, p0, out, gamma, free, loaded, converged=False)
        except (np.linalg.LinAlgError, ValueError, FloatingPointError):  # a folded iterate's moduli can be NaN
            failed = None
        out = dataclasses.replace(out, diagnosis=failed)
    if throw:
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
        out = dataclasses.replace(out, diagnosis=diagnose_disk(grid, g, density, eos, p0, out, gamma, free, loaded))
    report_resolution("equilibrium", grid, ok, out.resolution, resolution_tol, require_resolved, out.diagnosis)
    return out


def _refine_disk(grid, g, kwargs, initial, max_grid):
    """`refine=True` of :func:`disk_equilibrium` (its docstring)."""
    import warnings

    from .._core.resolution import ResolutionWarning

    if not all_concrete(*(x for x in (g, kwargs["density"]) if not callable(x))):
        raise TypeError("`refine=True` needs concrete inputs (an eager call, not under jit/grad/vmap)")
    bc = _resolve_boundary(kwargs.pop("boundary"))
    for name in ("traction", "position", "clamped", "line_tension"):
        v = getattr(bc, name, None)
        if v is not None and not callable(v) and np.ndim(v) >= 1:
            raise ValueError(f"`refine=True`: give the boundary's `{name}` as a number or a callable of θ, so "
                             "that it can be evaluated on the finer grids (got an array of one grid's nodes)")
    require = kwargs.pop("require_resolved")
    throw = kwargs.pop("throw")
    steps, current, g_cur, d_cur, init = [], grid, g, kwargs.pop("density"), initial
    tol = kwargs["resolution_tol"]
    creased_before = False

    def next_grid(fine, start):
        """The inputs on the doubled grid `fine` (callables evaluated, arrays interpolated)."""
        return (g if callable(g) else interpolate_field(current, fine, g_cur),
                d_cur if callable(d_cur) else interpolate_field(current, fine, d_cur), start, fine)

    while True:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ResolutionWarning)
            sol = disk_equilibrium(current, g_cur, density=d_cur, boundary=bc, initial=init,
                                   require_resolved=False, throw=False, **kwargs)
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


def _check_balanced_traction(grid, t):
    """A dead load on a free disk must have zero net force ``∮ t dθ`` and zero torque
    ``∮ ξ × t dθ`` on the reference rim ``ξ = e^{iθ}`` (the equilibrium's gauge fixes the
    rotation relative to ξ); checked on the input data before the solve."""
    if not is_concrete(t):
        return
    t = np.asarray(t, float)
    th = np.asarray(grid.theta)
    ds = 2 * np.pi / th.size
    force = np.sum(t, 0) * ds
    torque = np.sum(np.cos(th) * t[:, 1] - np.sin(th) * t[:, 0]) * ds
    scale = max(np.sum(np.abs(t)) * ds, np.finfo(float).tiny)
    if np.max(np.abs(force)) > 1e-8 * scale or abs(torque) > 1e-8 * scale:
        raise ValueError(f"`boundary`: the applied traction is not balanced: net force ({force[0]:.3g}, "
                         f"{force[1]:.3g}) and torque {torque:.3g} on the reference rim (relative to ∮|t| dθ = "
                         f"{scale:.3g}); a free disk needs ∮ t dθ = 0 and ∮ ξ × t dθ = 0")


def _tracking_preconditioner(grid, density, *, bulk_modulus, p0, boundary, dtype):
    """The per-mode Navier blocks that :func:`_tracking_rate` uses, built once per run (the
    mean density, hence the reference bulk modulus, is conserved by the dynamics)."""
    p0 = jnp.asarray(p0, dtype)
    eos = resolve_eos(None, bulk_modulus, p0)
    bc = _resolve_boundary(boundary_at(boundary, jnp.zeros((), dtype)))
    data = bc.resolve(grid, dtype)
    mask = data.weight
    free = not bool(np.any(np.asarray(mask) > 0))
    nbar = lax.stop_gradient(grid.mean(density))
    p_ref = lax.stop_gradient(eos(nbar))
    B_eff = lax.stop_gradient(jax.grad(lambda n: eos(n) / p0)(nbar))
    B_ref = jnp.maximum(B_eff, 0.51 if free else 1e-3) * lax.stop_gradient(p0) / p_ref
    return lax.stop_gradient(_preconditioner(grid, _mean_clamp(mask), free, B_ref, p_ref, dtype, data.cable))


def _tracking_rate(grid, g, density, y, dg, ddensity, *, bulk_modulus, p0, boundary, relax, pre, t=None):
    """Rate ``ẏ`` of a force-balanced state ``y = (w, multipliers)`` as ``g`` and the density move:
    the time derivative of the force balance (paper eq. div_sigma_tot with its boundary
    conditions) along the adiabatic dynamics.

    The adiabatic dynamics keep ``w`` in the ODE state and integrate the tangent of the
    force balance instead of re-solving it at every evaluation: with ``R(y; g, n)`` the
    collocation residual of :func:`disk_equilibrium` left-preconditioned by `pre`
    (:func:`_tracking_preconditioner`),

        ``∂_y R · ẏ = -∂_g R · ġ - ∂_n R · ṅ - ∂_t R - relax · R``,

    one matrix-free GMRES solve (the Newton–Krylov operator of the equilibrium). The last
    term (Baumgarte stabilisation, rate `relax`) pulls ``y`` back onto ``R = 0`` should
    the integration drift from it; on the exact solution it vanishes. ``∂_t R`` is the
    explicit time dependence of a time-dependent `boundary` (a callable ``t ↦ boundary`` of
    :func:`boundary_at`, e.g. a rim line tension ``Γ(θ, t)``), evaluated at time `t`.
    Returns ``(ẏ, ok)``.
    """
    dtype = g.dtype
    p0 = jnp.asarray(p0, dtype)
    eos = resolve_eos(None, bulk_modulus, p0)
    t = jnp.zeros((), dtype) if t is None else jnp.asarray(t, dtype)
    pre = lax.stop_gradient(pre)

    def data(t_):
        """The boundary's data at time `t_`: mask, clamped positions, load, cable."""
        bc = _resolve_boundary(boundary_at(boundary, t_))
        d = bc.resolve(grid, dtype)
        follower = bc.follower
        tparams = jnp.asarray(bc.stress, dtype) if follower else d.load(None)
        return d.weight, d.position, follower, tparams, d.cable

    mask, wb, follower, tparams, gamma = data(t)
    free = not bool(np.any(np.asarray(mask) > 0))
    cable_fn = None if gamma is None else (lambda w_b: cable_force(grid, w_b, gamma))

    def fn(y_, g_, d_, t_):
        w, lam = y_
        _, wb_, _, tp_, gam_ = data(t_) if callable(boundary) else (mask, wb, follower, tparams, gamma)
        cfn = None if gam_ is None else (lambda w_b: cable_force(grid, w_b, gam_))
        res, gauge, _, _ = _collocation_residual(grid, lambda F: first_piola(F, g_, d_, eos, p0), w, lam, mask, wb_,
                                                 lambda F: _load(grid, follower, tp_, F), free, p0, cfn)
        return pre.apply(res, gauge)

    r, rdot = jax.jvp(lambda g_, d_, t_: fn(y, g_, d_, t_), (g, density, t), (dg, ddensity, jnp.ones_like(t)))
    # The Jacobian ∂_y R, matrix-free through the pointwise tangent stiffness C = ∂P/∂F
    # (and the load's ∂t/∂F on the rim): the residual is linear in P and t, so ∂_y R is the
    # same collocation residual with P ↦ C : δF and t ↦ (∂t/∂F) : δF. A product costs two
    # derivative evaluations and two small contractions (about a third of a jvp's cost).
    F = grid.jacobian(y[0])
    C = _pointwise_tangent(lambda F_: first_piola(F_, g, density, eos, p0), F)
    Ct = _pointwise_tangent(lambda F_: _load(grid, follower, tparams, F_), F[0])
    zero_b = jnp.zeros_like(wb)
    dcable = None if gamma is None else (lambda dwb: jax.jvp(cable_fn, (y[0][0],), (dwb,))[1])

    def lin(dy):
        dw, dlam = dy
        res, gauge, _, _ = _collocation_residual(
            grid, lambda dF: jnp.einsum("...abcd,...cd->...ab", C, dF), dw, dlam, mask, zero_b,
            lambda dF: jnp.einsum("...acd,...cd->...a", Ct, dF), free, p0, dcable)
        return pre.apply(res, gauge)

    op = lx.FunctionLinearOperator(lin, jax.eval_shape(lambda: y))
    b = jax.tree_util.tree_map(lambda u, v: -(u + relax * v), rdot, r)
    tol = tolerance("disk_tracking_tol", dtype)
    sol = lx.linear_solve(op, b, FloorGMRES(rtol=tol, restart=20, max_steps=25, accept=10 * tol), throw=False)
    return sol.value, sol.result == lx.RESULTS.successful


def _pointwise_tangent(f, F):
    """``∂f/∂F`` of a pointwise function of the 2×2 field `F` (each node's output depends
    on that node's ``F`` only): ``out[..., *o, c, d] = ∂f(F)[..., *o] / ∂F[..., c, d]``, by
    four forward-mode products."""
    cols = []
    for c in range(2):
        for d in range(2):
            dF = jnp.zeros_like(F).at[..., c, d].set(1.0)
            cols.append(jax.jvp(f, (F,), (dF,))[1])
    out = jnp.stack(cols, -1)
    return out.reshape(out.shape[:-1] + (2, 2))


def _fields_from_w(grid, g, density, bulk_modulus, p0, w):
    """Cauchy stress, pressure, total stress and physical density of the configuration
    ``w`` (complex node positions), as :func:`disk_equilibrium` reports them."""
    dtype = g.dtype
    p0 = jnp.asarray(p0, dtype)
    eos = resolve_eos(None, bulk_modulus, p0)
    F = grid.jacobian(_vec(w))
    sigma = stress_from_jacobian(F, g, p0)
    n_phys = density / det2(F)
    p = eos(n_phys)
    return F, sigma, p, sigma - p[..., None, None] * jnp.eye(2, dtype=dtype), n_phys


def _reference_load(grid, data, dtype):
    """The rim load of the linear theory: the nominal traction at ``F = I`` (a follower load's
    current normal is the Lagrangian one) plus a rim cable's force on the reference rim
    ``ξ = e^{iθ}`` (to first order the cable is a dead load there: ``-(Γ - K/2) N`` for a
    uniform cable)."""
    eye = jnp.broadcast_to(jnp.eye(2, dtype=dtype), (grid.n_theta, 2, 2))
    t = data.load(eye)
    if data.cable is not None:
        t = t + cable_force(grid, _vec(grid.xi[0]).astype(dtype), data.cable)
    return t


def _load(grid, follower, tp, F):
    """Nominal boundary load: `tp` itself (dead load) or ``J σ̄ F⁻ᵀ N`` for σ̄ = `tp` (follower)."""
    if not follower:
        return tp
    N = jnp.stack([jnp.cos(grid.theta), jnp.sin(grid.theta)], -1).astype(F.dtype)
    return det2(F)[:, None] * jnp.einsum("ab,kcb,kc->ka", tp, inv2(F), N)


# ---------------------------------------------------------------- linear theory


def linear_stress(grid: DiskGrid, u, log_lambda, delta_n, bulk_modulus, p0=1.0):
    """Linearised total stress ``p0 [½(∇u + ∇uᵀ - ∇·u I) + ((B - ½)∇·u - Bδn + log λ) I]``.

    Paper eq. effective_hooke with the corrected sign of ``δn`` (see ``_linear``); its
    divergence is the corrected Navier operator ``(p0/2)[Δu + (2B-1)∇∇·u - 2∇(Bδn - log λ)]``.
    """
    H = grid.jacobian(u)
    return _linear_stress_from_grad(H, log_lambda, delta_n, bulk_modulus, p0)


_linear_stress_from_grad = linear_stress_from_gradient


@eqx.filter_jit
def _linear_core(grid, ll, dn, B, p0, mask, wb, tdata, free, solver, cbar):
    dtype = ll.dtype
    pre = None if solver.is_dense() else _preconditioner(grid, cbar, free, lax.stop_gradient(B),
                                                         lax.stop_gradient(p0), dtype)

    def P_args(a):
        ll_, dn_, B_, p0_, wb_, t_ = a
        return (lambda H: _linear_stress_from_grad(H - jnp.eye(2, dtype=dtype), ll_, dn_, B_, p0_)), mask, wb_, \
            (lambda F: t_)

    # unknown w = ξ + u, so F - I = ∇u and clamped rows read ξ + u = w_b
    xi = grid.xi
    args = (ll, dn, B, p0, wb, tdata)
    y0 = (_vec(xi).astype(dtype), jnp.zeros(3, dtype))
    sol = _newton_solve(grid, P_args, y0, args, free, tolerance("disk_linear_rtol", dtype), 6,
                        lambda a: a[3], solver, pre)
    w, lam = sol.value
    u = w - _vec(xi).astype(dtype)
    sig = linear_stress(grid, u, ll, dn, B, p0)
    div = grid.tensor_divergence(sig)
    res = jnp.max(jnp.abs(div[1:])) / jnp.maximum(jnp.max(jnp.abs(sig)), jnp.finfo(dtype).tiny)
    return u, sig, res, sol.result


def linear_disk_equilibrium(grid: DiskGrid, log_lambda, delta_n, bulk_modulus, *, p0=1.0,
                            boundary: AbstractBoundary | str = "free",
                            solver: AbstractDiskSolver | None = None, resolution_tol: float | None = None,
                            require_resolved: bool = False) -> DiskLinearSolution:
    """Linearised equilibrium on the disk: the Navier form (corrected eq. navier)

        ``Δu + (2B-1)∇(∇·u) = 2∇(Bδn - log λ_g)``

    with the boundary conditions of :func:`equilibrium` (tractions of the linear stress
    :func:`linear_stress`; clamped rows ``u = w_b - ξ``). Sources are functions of the
    reference coordinates, taken equal to ξ (the linear theory's ``z ≈ ξ``). The Airy
    function is the isogonal potential of ``u`` (:func:`conformal_isogonal_decomposition`),
    so ``σ^tot = p0(∂α∂βθ - Δθ δαβ)`` up to a uniform isotropic stress.
    """
    solver = check_disk_solver(solver)
    ll = check_scalar_field(grid, log_lambda, "log_lambda")
    dtype = ll.dtype
    dn = check_scalar_field(grid, jnp.asarray(delta_n, dtype), "delta_n")
    B = jnp.asarray(bulk_modulus, dtype)
    bc = _resolve_boundary(boundary)
    data = bc.resolve(grid, dtype)
    mask, wb = data.weight, data.position
    free = not bool(np.any(np.asarray(mask) > 0))
    B = _fail(B, ~(B > (0.5 if free else 0.0)), "`bulk_modulus` must be > 1/2 for a free or traction boundary "
              "(> 0 with clamping)")
    tdata = _reference_load(grid, data, dtype)
    u, sig, res, result = _linear_core(grid, ll, dn, B, jnp.asarray(p0, dtype), mask, wb, tdata, free, solver,
                                       _mean_clamp(mask))
    theta, nu, _ = conformal_isogonal_decomposition(grid, u, solver=solver)
    tol = default_resolution_tol(dtype) if resolution_tol is None else float(resolution_tol)
    uc = u[..., 0] + 1j * u[..., 1]
    sol = DiskLinearSolution(u, sig, theta, spectral_tail(grid, uc, jnp.max(jnp.abs(uc - jnp.mean(uc)))), tol,
                             nu, res, result)
    report_resolution("linear_equilibrium", grid, sol.converged, sol.resolution, tol, require_resolved)
    return sol


def conformal_isogonal_decomposition(grid: DiskGrid, u: Float[Array, "n_r n_theta 2"], *,
                                     solver: AbstractDiskSolver | None = None):
    """Split a displacement ``u = ∇θ + ν`` with ``ν`` conformal (paper appendix
    "The isogonal-conformal decomposition").

    In complex notation ``u = 2∂̄θ + ν(z)`` with ``ν`` analytic, so ``Im ∂u = Im ν'`` and
    ``Re ∂u = Δθ/2 + Re ν'``. The solvability condition is that ``Im ∂u`` (half the
    vorticity, with a sign) is harmonic. We complete ``ν'`` from its imaginary part
    (harmonic conjugate, the same algebraic step as the isothermal solver, with
    ``μ = 0``), integrate ``ν``, then ``θ`` from ``∇θ = u - ν``.

    **Gauge:** ``ν(0) = 0`` and ``Re ν'(0) = 0`` (a uniform dilation ``c z = ∇(c|z|²/2)``
    belongs to both parts; we put it in θ); θ has zero mean.

    **Returns** ``(theta, nu, defect)``, `defect` the relative residual of ``u - ∇θ - ν``
    (large when the solvability condition fails).
    """
    solver = check_disk_solver(solver)
    grid.check_field(u, "u", (2,))
    uc = u[..., 0] + 1j * u[..., 1]
    im_dp = jnp.imag(grid.d(uc))
    zero = jnp.zeros(grid.shape, jnp.result_type(uc))
    # i ν' has real part -Im ν'; complete its imaginary part (= Re ν')
    re_nup, _ = _mu_analytic_completion(grid, zero, -im_dp, zero, solver)
    re_nup = re_nup - jnp.real(_value_at_origin(grid, re_nup))
    nup = re_nup + 1j * im_dp
    nu, _ = _integrate_gradient(grid, nup, 1j * nup, solver)
    nu = nu - _value_at_origin(grid, nu)
    rest = uc - nu
    theta, _ = _integrate_gradient(grid, jnp.real(rest), jnp.imag(rest), solver)
    defect = jnp.max(jnp.abs(_vec(rest) - grid.gradient(theta))) / jnp.maximum(jnp.max(jnp.abs(u)), 1e-300)
    return theta, nu, defect


def airy_stress_disk(grid: DiskGrid, theta, p0=1.0):
    """``σ^tot = p0 (∂α∂βθ - Δθ δαβ)``: the same function as :func:`airy_stress`, which takes
    either grid (kept as an alias)."""
    return airy_stress(grid, theta, p0)


def _antiderivative(f):
    """Periodic antiderivative in θ of a zero-mean periodic sample (spectral); the mean of f is dropped."""
    n = f.shape[0]
    fh = jnp.fft.fft(f)
    k = np.fft.fftfreq(n, 1.0 / n)
    inv = np.zeros(n, complex)
    keep = (k != 0) & (np.abs(k) != n // 2)
    inv[keep] = 1.0 / (1j * k[keep])
    return jnp.real(jnp.fft.ifft(fh * inv))


@eqx.filter_jit
def _airy_core(grid, src, theta_b, dtheta_b, solver):
    """``Δ²θ = src`` with ``θ`` and ``∂_rθ`` on the rim, as the coupled pair ``Δθ = ψ``,
    ``Δψ = src``: both Dirichlet and Neumann data go on θ's boundary rows (one set in
    each equation), ψ's boundary values are unknowns (influence-matrix formulation)."""
    dtype = src.dtype
    th = grid.theta
    c, s = jnp.cos(th).astype(dtype), jnp.sin(th).astype(dtype)

    def op(x):
        u, psi = x
        un, pn = grid.nyquist(u), grid.nyquist(psi)
        u, psi = u - un, psi - pn
        r1 = (grid.laplacian(u) - psi).at[0].set(u[0])
        r2 = grid.laplacian(psi).at[0].set(c * grid.partial(u, 0)[0] + s * grid.partial(u, 1)[0])
        return r1 - grid.nyquist(r1) + un, r2 - grid.nyquist(r2) + pn

    b1 = jnp.zeros(grid.shape, dtype).at[0].set(theta_b)
    b2 = src.at[0].set(dtheta_b)
    b1, b2 = b1 - grid.nyquist(b1), b2 - grid.nyquist(b2)
    if not solver.is_dense():  # exact per-mode solve of the same collocation system
        return airy_solve(grid, b1, b2)[0], lx.RESULTS.successful
    struct = (jax.ShapeDtypeStruct(grid.shape, dtype),) * 2
    sol = lx.linear_solve(lx.FunctionLinearOperator(op, struct), (b1, b2), lx.LU(), throw=False)
    return sol.value[0], sol.result


def airy_disk(grid: DiskGrid, log_lambda, delta_n, bulk_modulus, *, p0=1.0,
              boundary: AbstractBoundary | str = "free", solver: AbstractDiskSolver | None = None):
    """Solve the Airy form directly: ``Δ²θ = Δδn - Δ log λ_g / B`` (corrected eq. Airy_linear)
    on the disk with a free or traction boundary; returns ``(theta, total_stress)``.

    Boundary data: with ``σ^tot = p0(∂α∂βθ - Δθ δαβ)`` the traction ``t = σ·n`` on the unit
    circle integrates to ``∇θ = -(1/p0) ∫ (-t2, t1) dθ`` along the boundary (the classical
    Airy boundary integral; the loads must be balanced), which gives the Dirichlet data ``θ``
    and the Neumann data ``∂_nθ``. The biharmonic is solved as ``Δθ = ψ``, ``Δψ = src`` with
    both boundary conditions on θ (ψ's rim values are unknowns). Clamped boundaries do
    not close on θ alone (the conformal part enters); use :func:`linear_disk_equilibrium`,
    whose `airy` field is the isogonal potential of the Navier solution, for those.
    """
    ll = check_scalar_field(grid, log_lambda, "log_lambda")
    dtype = ll.dtype
    dn = check_scalar_field(grid, jnp.asarray(delta_n, dtype), "delta_n")
    B = jnp.asarray(bulk_modulus, dtype)
    p0 = jnp.asarray(p0, dtype)
    bc = _resolve_boundary(boundary)
    th = grid.theta
    N = jnp.stack([jnp.cos(th), jnp.sin(th)], -1).astype(dtype)
    if not bc.clamps:
        t = _reference_load(grid, bc.resolve(grid, dtype), dtype)
    else:
        raise ValueError("`boundary`: the Airy form takes Free(), Traction or StressTraction; for clamped "
                         "or mixed boundaries use linear_disk_equilibrium (its `airy` field)")
    # standard Airy φ = -p0 θ: ∇φ(s) = ∫ (-t2, t1) ds
    net = jnp.sum(t, axis=0) * (2 * np.pi / grid.n_theta)
    t = _fail(t, jnp.max(jnp.abs(net)) > 1e-8 * (1 + jnp.max(jnp.abs(t))), "`boundary`: tractions are not balanced")
    gphi = jnp.stack([_antiderivative(-t[:, 1]), _antiderivative(t[:, 0])], -1)
    tangent = jnp.stack([-N[:, 1], N[:, 0]], -1)
    phi_b = _antiderivative(jnp.sum(gphi * tangent, -1))
    dphi_b = jnp.sum(gphi * N, -1)
    src = grid.laplacian(dn) - grid.laplacian(ll) / B
    theta, _ = _airy_core(grid, src, -phi_b / p0, -dphi_b / p0, check_disk_solver(solver))
    return theta, airy_stress_disk(grid, theta, p0)
