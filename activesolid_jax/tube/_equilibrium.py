"""Nonlinear force balance on the tube (paper eqs. stress-metric-relation,
pressure_constitutive, div_sigma_tot), by spectral collocation, with a condition per rim
(:mod:`activesolid_jax.tube._rims`).

Unknowns: the periodic part ``h`` of ``w = (P/C) ξ1 + h`` (real pairs ``(n_s, n_theta, 2)``),
the period ``P``, real (that fixes the rotation gauge), and two multipliers ``λ`` of the
translation modes. Rows:

- the force balance ``Div P + λ = 0`` at the interior nodes, its θ-Nyquist component replaced
  by the condition that the Nyquist component of ``h`` vanish (first derivatives do not see
  it; as on the disk);
- the rim rows ``c (w - w_b) p0 + (1 - c)(P·N - t) = 0`` on both rims (``N = ∓e2``);
- the period: ``∫ P_11 dξ = 0`` without a clamp (no hoop force around the tube; the energy is
  stationary in ``P``), ``P = P_b`` with one (the ring's circumference);
- the translation gauge ``mean h = 0`` without a clamp, ``λ = 0`` with one (a clamp fixes the
  translations; the rows keep one shape).

Two backends (``TubeOptions.solver``): ``"krylov"`` (the default), Newton–Krylov on the
residual left-preconditioned by the exact inverse of the flat linearised (Navier) operator,
one ``(2 n_s) × (2 n_s)`` block per Fourier mode (bordered by the period and the gauge for
the mean mode), so each Newton step and the implicit adjoint are matrix-free GMRES solves;
``"dense"``, Newton with an LU of the assembled Jacobian (the small-grid reference). Both are
globalised by a backtracking line search (``DampedNewton``). If Newton from the isothermal
start fails and the rim loads derive from a potential (free, dead-load, clamped; not a
blended clamp), the quadrature energy is minimised by L-BFGS and Newton restarts from its
minimiser (as on the disk), with 4 × `max_steps` Newton steps. An eager solve also restarts a
failed Newton from its last iterate with the preconditioner linearised there (:func:`_refresh`)
before the descent. Gradients come from ``optimistix.ImplicitAdjoint``: one transposed solve at
the root.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx
from jax import lax

from .._errors import ConvergenceError, check_converged
from .._core.geometry import det2
from .._core.krylov import FloorGMRES
from .._core.newton import _NEWTON_STEP_ACCEPT, DampedNewton, _check_reference, _stop
from .._core.resolution import default_resolution_tol, report_resolution, spectral_tail
from .._core.stress import Material, first_piola, pressure_balance_scale
from .._core.tolerances import SolveControls
from ._options import TubeOptions
from .._core.tolerances import tolerance
from .._core.validate import all_concrete, is_concrete
from ._beltrami import tube_isothermal, tube_natural_start
from ._grid import TubeGrid, TubeMap
from ._rims import Free, check_distinct_rings, resolve_rims
from .._rims.cable import bending_ladder, periodic_rim_energy, scale_bending
from ._solutions import TubeEquilibriumSolution


class _RimData(eqx.Module):
    """The two rims' data as the core uses them (:func:`resolve_rims`)."""

    c: jnp.ndarray  # (2, n_theta) clamped weights
    offset: jnp.ndarray  # (2, n_theta, 2)
    traction: jnp.ndarray  # (2, n_theta, 2)
    period: jnp.ndarray  # the ring's period (0 when unanchored)
    anchored: bool = eqx.field(static=True)
    conservative: bool = eqx.field(static=True)  # the energy-descent fallback applies
    cables: tuple = (None, None)  # the rims' cables (RimCable or None)


def _rim_data(grid, rims, dtype, distinct=False) -> _RimData:
    c, offset, traction, period, cables = resolve_rims(grid, rims, dtype)
    if distinct:  # the force balance: two rings at one axial position are refused (check_distinct_rings)
        check_distinct_rings(grid, c, offset)
    conservative = bool(np.all((c == 0) | (c == 1)))
    return _RimData(jnp.asarray(c, dtype), offset, traction, jnp.asarray(0.0 if period is None else period, dtype),
                    period is not None, conservative, cables)


def _cable_energy(grid, rim, h_rims, p):
    """The rims' cable energy ``Σ_r ∮ (Γ + ½Kκ²) ds`` of the rim curves
    ``w = (P/C) ξ1 + h`` (`h_rims` ``(2, n_theta, 2)``; docs/theory.md "The bending cable")."""
    e = jnp.zeros((), h_rims.dtype)
    for r in (0, 1):
        cab = rim.cables[r]
        if cab is not None:
            z = h_rims[r, :, 0] + 1j * h_rims[r, :, 1]
            e = e + periodic_rim_energy(cab, z, grid.circumference, p / grid.circumference)
    return e


def _has_cable(rim) -> bool:
    return any(c is not None for c in rim.cables)


def _deformation(grid, h, p):
    F = grid.jacobian(h)
    return F.at[..., 0, 0].add(p / grid.circumference)


def _residual(grid, mat, rim, h, p, lam):
    F = _deformation(grid, h, p)
    P = mat.piola(F)
    div = grid.tensor_divergence(P)
    if not rim.anchored:
        div = div + lam  # the translation modes' multipliers (zero at a balanced solution)
    interior = div - grid.nyquist(div) + mat.p0 * grid.nyquist(h)
    PN = jnp.stack([-P[0, :, :, 1], P[-1, :, :, 1]])  # P·N on the rims, N = ∓e2
    if _has_cable(rim):  # P·N = -δE_cable/δw per unit Lagrangian length; the period row gains C ∂E_cable/∂P
        dEh, dEp = jax.grad(lambda hr, p_: _cable_energy(grid, rim, hr, p_), argnums=(0, 1))(h[jnp.array([0, -1])], p)
        PN = PN + dEh * (grid.n_theta / grid.circumference)
    sawtooth = (grid.xi[0].real / grid.circumference)[:, None] * jnp.array([1.0, 0.0], h.dtype)
    clamp = mat.p0 * (h[jnp.array([0, -1])] + (p - rim.period) * sawtooth - rim.offset)
    c = rim.c[..., None]
    rb = c * clamp + (1 - c) * (PN - rim.traction)
    res = interior.at[0].set(rb[0]).at[-1].set(rb[1])
    if rim.anchored:
        period = mat.p0 * (p - rim.period) / grid.circumference
        gauge = lam
    else:
        period = grid.integrate(P[..., 0, 0]) / grid.area
        if _has_cable(rim):
            period = period + grid.circumference * dEp / grid.area
        gauge = mat.p0 * grid.mean(h)
    return res, period, gauge, div, rb


# ------------------------------------------------------------------ the Navier preconditioner
class _Navier(eqx.Module):
    """The exact inverse of the collocation operator linearised at a uniform state (the mean
    deformation gradient, metric and density of the start), per Fourier mode: ``blocks``
    ``(n_theta, 2 n_s, 2 n_s)`` and the bordered mean-mode block ``(2 n_s + 3)²``."""

    blocks: jnp.ndarray
    mean_block: jnp.ndarray

    def apply(self, grid, res, period, gauge):
        n = grid.n_s
        rh = jnp.fft.fft(res, axis=1)  # (n_s, n_theta, 2)
        rh = jnp.transpose(rh, (1, 0, 2)).reshape(grid.n_theta, 2 * n)
        xh = jnp.einsum("mij,mj->mi", self.blocks, rh)
        r0 = jnp.concatenate([rh[0], jnp.stack([period, gauge[0], gauge[1]]).astype(rh.dtype)])
        x0 = self.mean_block @ r0
        xh = xh.at[0].set(x0[:2 * n])
        h = jnp.real(jnp.fft.ifft(jnp.transpose(xh.reshape(grid.n_theta, n, 2), (1, 0, 2)), axis=1))
        return h, jnp.real(x0[2 * n]), jnp.real(x0[2 * n + 1:])


def _material_navier(grid: TubeGrid, mat: Material, rim: _RimData, F) -> _Navier:
    """:func:`_navier` of `mat` linearised at the deformation gradients `F` (the start), its
    incremental moduli averaged over each ring."""
    def moduli(F_, g_, n_):
        return jax.jacfwd(lambda X: first_piola(X, g_, n_, mat.eos, mat.p0))(F_)

    dens = jnp.broadcast_to(mat.density, grid.shape)
    A = jax.vmap(jax.vmap(moduli))(F, mat.g, dens)  # (n_s, n_theta, 2, 2, 2, 2)
    speed = jnp.mean(jnp.linalg.norm(F[jnp.array([0, -1]), :, :, 0], axis=-1), axis=1)  # |∂1 w| on each rim
    return _navier(grid, jnp.mean(A, axis=1), mat.p0, rim, speed)


def _navier(grid: TubeGrid, A, p0, rim: _RimData, speed=None) -> _Navier:
    """Build :class:`_Navier` from the incremental moduli ``A[s, i, a, j, b]`` of a state that
    varies along the axis only (ring means; no gradient flows through it): the linearised
    operator ``∂_a(A_iajb(ξ2) ∂_b u_j)`` is then exact per Fourier mode. A rim cable adds its
    stiffness at a straight rim of stretch `speed` ``s = |∂1 w|`` (per rim) to the rim rows:
    ``(Γ k²/s + K k⁴/s³)`` on the normal component (docs/theory.md "The bending cable")."""
    A = lax.stop_gradient(A)
    dtype = A.dtype
    n, C = grid.n_s, grid.circumference
    t = grid._t
    Ds = jnp.asarray(t["Ds"], dtype)
    Ds2 = jnp.asarray(t["Ds2"], dtype)
    dA = jnp.einsum("pq,q...->p...", Ds, A)  # ∂2 A along the axis
    eye = jnp.eye(n, dtype=dtype)
    k = jnp.asarray(t["k"], dtype)
    nyq = jnp.asarray(np.abs(t["m"]) == grid.n_theta // 2)
    ik = jnp.where(nyq, 0.0, 1j * k)  # first derivatives do not see the Nyquist mode
    # interior: A ∂a∂b u + (∂2 A_i2jb) ∂b u, with ∂1 -> ik, ∂2 -> Ds; blocks [m, p, i, q, j]
    L = (jnp.einsum("pij,m,pq->mpiqj", A[:, :, 0, :, 0], ik**2, eye)
         + jnp.einsum("pij,m,pq->mpiqj", A[:, :, 0, :, 1] + A[:, :, 1, :, 0], ik, Ds)
         + jnp.einsum("pij,pq->piqj", A[:, :, 1, :, 1], Ds2)[None]
         + jnp.einsum("pij,m,pq->mpiqj", dA[:, :, 1, :, 0], ik, eye)
         + jnp.einsum("pij,pq->piqj", dA[:, :, 1, :, 1], Ds)[None])
    L = jnp.where(nyq[:, None, None, None, None], p0 * jnp.einsum("pq,ij->piqj", eye, jnp.eye(2, dtype=dtype)),
                  L)
    # rim rows: c̄ p0 I + (1 - c̄)(± A_i2jb ∂b)
    cbar = jnp.mean(rim.c, axis=1)
    rows = []
    for r, (j, sign) in enumerate(((0, -1.0), (n - 1, 1.0))):
        e_j = eye[j]
        tr = sign * (jnp.einsum("ij,m,q->miqj", A[j, :, 1, :, 0], ik, e_j)
                     + jnp.einsum("ij,q->iqj", A[j, :, 1, :, 1], Ds[j])[None])
        cl = p0 * jnp.einsum("q,ij->iqj", e_j, jnp.eye(2, dtype=dtype))[None]
        cab = rim.cables[r]
        if cab is not None:
            s_r = jnp.asarray(1.0, dtype) if speed is None else lax.stop_gradient(speed[r])
            k2 = jnp.where(nyq, 0.0, k**2)
            stiff = cab.mean_tension() * k2 / s_r + cab.mean_bending() * k2**2 / s_r**3  # per mode
            tr = tr + jnp.einsum("m,q,ij->miqj", stiff, e_j, jnp.diag(jnp.asarray([0.0, 1.0], dtype)))
        rows.append(cbar[r] * cl + (1 - cbar[r]) * tr)
    L = L.astype(rows[0].dtype).at[:, 0].set(rows[0]).at[:, n - 1].set(rows[1])
    M = L.reshape(grid.n_theta, 2 * n, 2 * n)
    # the mean mode, bordered by (P, λ) and (period, gauge); FFT normalisation: a constant
    # field c has mode-0 coefficient n_theta c
    nt = grid.n_theta
    ws = jnp.asarray(t["ws"], dtype)
    wq = ws * (C / nt) / grid.area  # ∫ · / area on the mode-0 coefficient
    B = jnp.zeros((2 * n + 3, 2 * n + 3), M.dtype).at[:2 * n, :2 * n].set(M[0])
    # P: F11 += P/C, a constant (nt in the mode-0 coefficient): the interior rows see
    # ∂2 A_i2 11 P / C, the rim rows ± A_i2 11 P / C
    dP = (dA[:, :, 1, 0, 0] * nt / C).astype(M.dtype)
    for r, (j, sign) in enumerate(((0, -1.0), (n - 1, 1.0))):
        dP = dP.at[j].set((1 - cbar[r]) * sign * A[j, :, 1, 0, 0] * nt / C)
    B = B.at[:2 * n, 2 * n].set(dP.reshape(-1))
    if rim.anchored:
        B = B.at[2 * n, 2 * n].set(p0 / C)
        B = B.at[2 * n + 1:, 2 * n + 1:].set(jnp.eye(2, dtype=M.dtype))
    else:
        lam = jnp.zeros((n, 2, 2), M.dtype).at[1:-1, 0, 0].set(nt).at[1:-1, 1, 1].set(nt)
        B = B.at[:2 * n, 2 * n + 1:].set(lam.reshape(2 * n, 2))
        # period row: ∫ (A_11jb ∂b h_j) / area + ∫ A_1111 / (C area) P (∂1 integrates to zero)
        per = jnp.einsum("p,pq,pj->qj", wq, Ds, A[:, 0, 0, :, 1])
        B = B.at[2 * n, :2 * n].set(per.reshape(-1))
        B = B.at[2 * n, 2 * n].set(jnp.sum(ws * A[:, 0, 0, 0, 0]) / grid.area)
        gau = p0 * jnp.einsum("p,ij->pji", wq, jnp.eye(2, dtype=dtype)).reshape(2 * n, 2)
        B = B.at[2 * n + 1:, :2 * n].set(gau.T)
    return _Navier(jnp.linalg.inv(M), jnp.linalg.inv(B))


# ------------------------------------------------------------------ the energy-descent fallback
def _dirichlet_sqrt_inverse(grid: TubeGrid, dtype):
    """``K_m^{-1/2}`` per Fourier mode of the flat quadrature Dirichlet energy
    ``(C/n_θ)(Dsᵀ W Ds + (k_m² + 1/H²) W)`` (the variables of the descent), built inside the
    caller's jit from the small tables (a baked-in constant is slow to compile)."""
    t = grid._t
    Ds = jnp.asarray(t["Ds"], dtype)
    ws = jnp.asarray(t["ws"], dtype)
    k2 = jnp.asarray(t["k"] ** 2, dtype)
    base = Ds.T @ (ws[:, None] * Ds)
    K = (grid.circumference / grid.n_theta) * (base[None] + (k2 + 1 / grid.length**2)[:, None, None] * jnp.diag(ws))
    lam, Q = jnp.linalg.eigh(0.5 * (K + jnp.swapaxes(K, -1, -2)))
    return jnp.einsum("mij,mj,mkj->mik", Q, 1 / jnp.sqrt(lam), Q)


def _energy_descent(grid, mat, rim, h0, p0_, max_steps):
    """Minimise the quadrature energy ``Σ weights W(Dw) - Σ_rims ∮ t·h dξ1`` by L-BFGS, clamped
    nodes held (the correction is multiplied by ``1 - c`` on the rims), the period fixed
    when a rim is clamped; configurations that fold have infinite energy. Its minimiser
    differs from the collocation solution by the truncation error, and Newton converges from
    there. No gradient flows through it (the caller stops it)."""
    dtype = h0.dtype
    wts = grid.weights.astype(dtype)
    Kh = _dirichlet_sqrt_inverse(grid, dtype)
    hold = jnp.ones(grid.n_s, dtype)[:, None, None] * jnp.ones((1, grid.n_theta, 1), dtype)
    hold = hold.at[0].set(1 - rim.c[0][:, None]).at[-1].set(1 - rim.c[1][:, None])
    pscale = grid.circumference / np.sqrt(grid.area)
    dl = grid.circumference / grid.n_theta

    def unpack(v):
        vh, vp = v
        dh = jnp.real(jnp.fft.ifft(jnp.einsum("mij,jmc->imc", Kh, jnp.fft.fft(vh, axis=1)), axis=1))
        p = p0_ if rim.anchored else p0_ + pscale * vp
        return h0 + hold * dh, p

    def energy(v, _):
        h, p = unpack(v)
        F = _deformation(grid, h, p)
        J = det2(F)
        Fs = jnp.where((J > 0)[..., None, None], F, jnp.eye(2, dtype=F.dtype))
        E = jnp.sum(wts * mat.energy_density(Fs)) - dl * jnp.sum((1 - rim.c[..., None]) * rim.traction
                                                                   * h[jnp.array([0, -1])])
        if _has_cable(rim):
            E = E + _cable_energy(grid, rim, h[jnp.array([0, -1])], p)
        return jnp.where(jnp.all(J > 0), E, jnp.inf)

    tol = tolerance("descent_tol", dtype)
    v0 = (jnp.zeros_like(h0), jnp.zeros((), dtype))
    sol = optx.minimise(energy, optx.LBFGS(rtol=tol, atol=tol), v0, max_steps=max_steps, throw=False)
    h, p = unpack(sol.value)
    return h, p, sol.stats["num_steps"]


# ------------------------------------------------------------------ the core
_FALLBACK_NEWTON = 4  # Newton steps after the energy descent, in units of `max_steps`

def _newton(grid, mat, rim, y0, rtol, max_steps, dense, pre):
    def fn(y, args):
        m, r, pre_ = args
        res, period, gauge, _, _ = _residual(grid, m, r, *y)
        if pre_ is None:
            return res, period, gauge
        return pre_.apply(grid, res, period, gauge)

    if dense:
        newton = DampedNewton(rtol, rtol, lx.LU())
        return optx.root_find(fn, newton, y0, (mat, rim, None), max_steps=max_steps, throw=False)
    dtype = y0[0].dtype
    lin = FloorGMRES(rtol=tolerance("disk_newton_step_rtol", dtype), restart=20, max_steps=50,
                     accept=_NEWTON_STEP_ACCEPT)
    adj_tol = tolerance("disk_krylov_rtol", dtype)
    adj = FloorGMRES(rtol=adj_tol, atol=adj_tol, restart=20, max_steps=50,
                     accept=tolerance("disk_adjoint_accept", dtype))
    return optx.root_find(fn, DampedNewton(rtol, rtol, lin), y0, (mat, rim, lax.stop_gradient(pre)),
                          max_steps=max_steps, throw=False, adjoint=optx.ImplicitAdjoint(linear_solver=adj))


@eqx.filter_jit
def _core(grid, mat, rim, start, budget, mode):
    """The jitted solve: `start` ``(h0, p)``, `budget` ``(rtol, max_steps, dense, tol_scale)``."""
    h0, p_start = start
    rtol, max_steps, dense, tol_scale = budget
    dtype = mat.g.dtype
    eps = float(jnp.finfo(dtype).eps)
    tol = max(tolerance("disk_force_tol", dtype), 10 * eps * grid.n_s**4) * tol_scale
    k = 2 * jnp.pi / grid.circumference

    def diagnose(h, p, lam):
        F = _deformation(grid, h, p)
        scale = jnp.max(jnp.abs(mat.tension_piola(F)))
        _, period, _, div, rb = _residual(grid, mat, rim, h, p, lam)
        res = jnp.max(jnp.abs((div - grid.nyquist(div))[1:-1])) / (k * scale)
        bres = jnp.max(jnp.abs(rb)) / scale
        return F, res, bres, jnp.abs(period) / scale

    y0 = (h0, p_start, jnp.zeros(2, dtype))

    def precondition(h, p):
        return None if dense else _material_navier(grid, mat.stop_gradient(), rim,
                                                   lax.stop_gradient(_deformation(grid, h, p)))

    def solve(y_start, steps=max_steps):
        pre = precondition(*lax.stop_gradient(y_start[:2]))  # linearised at the start of this solve
        sol = _newton(grid, mat, rim, y_start, rtol, steps, dense, pre)
        num = sol.stats["num_steps"]
        if mode == "cond" and not dense and not _has_cable(rim):
            # traced callers differentiate the root: its implicit adjoint is one transposed
            # Krylov solve preconditioned by `pre`, and the start's linearisation can leave that
            # GMRES stalled above its acceptance far from the start (the adjoint then raises).
            # Re-anchor at the root: a Newton from it with the preconditioner linearised there
            # (it stops at once) carries the adjoint instead. Not with a rim cable: there the
            # root's linearised straight-rim stiffness left the adjoint stalled on a random tube
            # (tests/test_bending_rim.py) where the start's did not.
            root = lax.stop_gradient(sol.value)
            sol2 = _newton(grid, mat, rim, root, rtol, 3, dense, precondition(*root[:2]))
            sol = eqx.tree_at(lambda s_: s_.value, sol, sol2.value)
            num = num + sol2.stats["num_steps"]
        F, res, bres, pres = diagnose(*lax.stop_gradient(sol.value))
        # a Newton that stops at the roundoff floor (its last Krylov solve cannot reduce a
        # residual already under the tolerance, which optimistix reports as divergence) has
        # converged: the independent residual test decides (with a bending cable the floor
        # is higher and this is the common end; see _bending_tol_scale)
        at_floor = _has_bending(rim) & (res <= 0.1 * tol) & (bres <= 0.1 * tol) & (pres <= 0.1 * tol)
        ok = (((sol.result == optx.RESULTS.successful) | at_floor) & jnp.all(det2(F) > 0) & (res <= tol)
              & (bres <= tol))
        return sol.value, ok, num

    def fallback(steps1):
        h, p, dsteps = _energy_descent(grid, mat.stop_gradient(), _stop(rim), _stop(h0), _stop(p_start),
                                       50 * max_steps)
        # from the descent's minimiser the damped Newton can need many short steps (strongly
        # anisotropic metrics: 70-90 at max|μ| 0.8 on 32×64), so it gets _FALLBACK_NEWTON × max_steps
        y2, ok2, steps2 = solve((lax.stop_gradient(h), lax.stop_gradient(p), y0[2]), _FALLBACK_NEWTON * max_steps)
        return y2, ok2, steps1 + steps2, jnp.asarray(dsteps, steps2.dtype)

    if rim.conservative and mode == "fallback":
        y, ok, steps, dsteps = fallback(0)
    else:
        y1, ok1, steps1 = solve(y0)
        none = (y1, ok1, steps1, jnp.zeros_like(steps1))
        if rim.conservative and mode == "cond":
            y, ok, steps, dsteps = lax.cond(ok1, lambda: none, lambda: fallback(steps1))
        else:
            y, ok, steps, dsteps = none
    h, p, lam = y
    F, res, bres, _ = diagnose(h, p, lam)
    ok = ok & jnp.all(det2(F) > 0) & (lax.stop_gradient(res) <= tol) & (lax.stop_gradient(bres) <= tol)
    sigma, pr, sig_tot, n_phys = mat.stresses(F)
    wmap = TubeMap(grid, (p + 0j).astype(jnp.result_type(dtype, 1j)), h[..., 0] + 1j * h[..., 1])
    scale = jnp.max(jnp.abs(mat.tension_piola(F)))
    resolution = jnp.maximum(spectral_tail(grid, wmap.periodic, jnp.max(jnp.abs(wmap.values - jnp.mean(wmap.values)))),
                             jnp.max(jnp.abs(lam)) / (k * scale))
    result = optx.RESULTS.where(ok, optx.RESULTS.successful, optx.RESULTS.nonlinear_divergence)
    out = TubeEquilibriumSolution(wmap, sigma, pr, sig_tot, n_phys, res, result, steps, dsteps, resolution,
                                  default_resolution_tol(dtype), tol, bres, lam)
    return out, ok


def _start(grid, mat, rim, initial):
    """The start: the isothermal reference scaled to mean pressure balance, its clamped rims
    blended onto their rings (linear in ξ2), or the map `initial`."""
    dtype = mat.g.dtype
    if initial is not None:
        if not isinstance(initial, TubeMap):
            raise TypeError(f"equilibrium: `initial` on the tube must be a TubeMap, got {type(initial).__name__}")
        h0 = initial.periodic
        p = jnp.real(initial.period).astype(dtype)
    else:
        z = tube_isothermal(grid, lax.stop_gradient(mat.g), throw=False).map
        if not rim.anchored:  # rims not held: the map with a uniform conformal factor along each rim,
            # unless the grid does not resolve it (it folds): then the canonical map
            zn = tube_natural_start(grid, lax.stop_gradient(mat.g), z)
            a, b = zn.wirtinger()
            good = jnp.all(jnp.abs(a) ** 2 - jnp.abs(b) ** 2 > 0) & jnp.all(jnp.isfinite(zn.periodic))
            z = jax.tree_util.tree_map(lambda n_, c_: jnp.where(good, n_, c_), zn, z)
        zz, zzb = z.wirtinger()
        Jz = jnp.abs(zz) ** 2 - jnp.abs(zzb) ** 2
        lam_bar = grid.mean(det2(mat.g) ** 0.25 / jnp.sqrt(Jz))
        s = pressure_balance_scale(mat.eos, grid.mean(mat.density / Jz), lam_bar, mat.p0, dtype)
        h0 = s * (z.periodic - grid.mean(z.periodic))
        p = s * jnp.real(z.period)
    h0 = jnp.stack([h0.real, h0.imag], -1).astype(dtype)
    if rim.anchored:  # the ring's period (the start stretched around to it), the clamped rims blended on
        h0 = h0.at[..., 0].multiply(rim.period / p)
        p = rim.period
        frac = (grid.s / grid.length)[:, None, None]
        c = rim.c[..., None]
        # first the translation that best meets the clamps (c-weighted), then the blend
        h0 = h0 + jnp.sum(c * (rim.offset - h0[jnp.array([0, -1])]), axis=(0, 1)) / jnp.sum(c)
        h0 = h0 + (1 - frac) * c[0] * (rim.offset[0] - h0[0]) + frac * c[1] * (rim.offset[1] - h0[-1])
    return _check_reference(h0, jnp.all(jnp.isfinite(h0))), p


def _ring_start(grid, rim: _RimData, dtype):
    """The start between two rings: ``h`` linear in ``ξ2`` from rim 0's clamped positions to rim
    1's, the ring's period (for ``Clamped(C)`` and ``Clamped(C, 1j H)``, the identity ``w = ξ``)."""
    frac = (grid.s / grid.length).astype(dtype)[:, None, None]
    h = (1 - frac) * rim.offset[0][None] + frac * rim.offset[1][None]
    return lax.stop_gradient(h.astype(dtype)), lax.stop_gradient(jnp.asarray(rim.period, dtype))


_NEWTON_RESTARTS = 3  # eager Newton restarts from a failed Newton's last iterate (:func:`_refresh`)


def _has_bending(rim) -> bool:
    return any(c is not None and c.bending is not None for c in rim.cables)


def _bending_tol_scale(grid, rim, p0) -> float:
    """The roundoff floor's growth with a bending cable, ``1 + K k_max²/p0`` with
    ``k_max = (n_θ/2)(2π/C)`` the shortest rim wave (as on the disk), rounded up to a power of
    two; 1 without bending or when K is traced."""
    ks = [c.bending for c in rim.cables if c is not None and c.bending is not None]
    if not ks or not all(is_concrete(k) for k in ks) or not is_concrete(p0):
        return 1.0
    kmax = (grid.n_theta / 2) * (2 * np.pi / grid.circumference)
    x = max(float(np.max(np.asarray(k))) for k in ks) * kmax**2 / float(p0)
    return float(2.0 ** np.ceil(np.log2(1.0 + x)))


def _tube_bending_continuation(core, rim, out, ok, h0, p0_):
    """The tube's bending continuation (:func:`~activesolid_jax._rims.cable.bending_ladder`), each
    step a Newton solve (with its restarts) from the last; the first from the start."""
    def solve(scale, start):
        rim_s = eqx.tree_at(lambda r: r.cables, rim, tuple(scale_bending(c, scale) for c in rim.cables))
        h_s, p_s = (h0, p0_) if start is None else start
        o, k = _refresh(lambda mode, h, p: core(mode, h, p, rim_s), *core("newton", h_s, p_s, rim_s))
        w = o.w
        nxt = (jnp.stack([w.periodic.real, w.periodic.imag], -1).astype(h0.dtype), jnp.real(w.period).astype(h0.dtype))
        return (o, k), bool(k), nxt

    def solve_bare():
        rim_0 = eqx.tree_at(lambda r: r.cables, rim, tuple(scale_bending(c, 0.0) for c in rim.cables))
        o, k = _refresh(lambda mode, h, p: core(mode, h, p, rim_0), *core("newton", h0, p0_, rim_0))
        if not bool(k) and rim.conservative:
            o, k = _refresh(lambda mode, h, p: core(mode, h, p, rim_0), *core("fallback", h0, p0_, rim_0))
        w = o.w
        nxt = (jnp.stack([w.periodic.real, w.periodic.imag], -1).astype(h0.dtype), jnp.real(w.period).astype(h0.dtype))
        return (o, k), bool(k), nxt

    res, reached = bending_ladder(solve, solve_bare)
    return res if reached else (out, ok)


def _refresh(core, out, ok):
    """Restart a failed eager Newton from its last iterate, with the preconditioner linearised
    there, while that lowers the residual (at most `_NEWTON_RESTARTS` times).

    The Navier preconditioner is the exact inverse of the operator linearised at the start of
    a Newton solve. Far from the start it can be a poor one: GMRES then stalls at a relative
    residual above its acceptance, and the Newton stops short of a root that a fresh
    linearisation finds in a few steps (an axial ramp ``μ = 0.3 s`` on 32×64: stopped at
    residual 1e-2; restarted, converged in 4 steps). Each restart reuses the compiled
    Newton core; the last iterate must be finite and unfolded."""
    for _ in range(_NEWTON_RESTARTS):
        if bool(ok):
            break
        w = out.w
        if not (bool(jnp.all(jnp.isfinite(w.periodic))) and float(jnp.min(det2(w.jacobian()))) > 0):
            break
        dtype = out.stress.dtype
        h = jnp.stack([w.periodic.real, w.periodic.imag], -1).astype(dtype)
        new, new_ok = core("newton", h, jnp.real(w.period).astype(dtype))
        new = eqx.tree_at(lambda o: o.num_steps, new, new.num_steps + out.num_steps)
        if not (bool(new_ok) or float(new.residual) < float(out.residual)):
            break
        out, ok = new, new_ok
    return out, ok


def tube_equilibrium(grid: TubeGrid, g, material: Material, options: TubeOptions | None = None,
                     controls: SolveControls = SolveControls(), initial=None) -> TubeEquilibriumSolution:
    """Force balance of the tube (module docs) with the rim conditions ``options.rims`` (a
    pair; default both free) and its `solver` (``"dense"`` or Krylov), from the isothermal
    reference scaled to mean pressure balance (or `initial`); `material` the
    :class:`Material`, `controls` the solver keywords. See :func:`equilibrium`."""
    options = TubeOptions() if options is None else options
    rims, dense = options.rims, options.solver == "dense"
    rtol, max_steps, throw, fallback = controls.rtol, controls.max_steps, controls.throw, controls.fallback
    mat = material.at(grid, g)
    dtype = mat.g.dtype
    rim = _rim_data(grid, (Free(), Free()) if rims is None else rims, dtype, distinct=True)
    nbar = grid.mean(mat.density)
    mat.stability(nbar, not rim.anchored, "with no rim clamped")
    if rtol is None:
        rtol = tolerance("disk_newton_rtol", dtype)
    ringed = initial is None and all_concrete(rim) and bool(np.all(np.asarray(rim.c) == 1))
    try:
        h0, p = _start(grid, mat, rim, initial)
    except ConvergenceError:  # the isothermal reference folds on this grid
        if not ringed:
            raise
        h0, p = _ring_start(grid, rim, dtype)  # two rings: their interpolation needs no reference
        ringed = False  # (it is the only start)
    h0, p = lax.stop_gradient(h0), lax.stop_gradient(jnp.asarray(p, dtype))

    tol_scale = _bending_tol_scale(grid, rim, mat.p0)

    def core(mode, h_start=h0, p_start=p, rim_=rim):
        return _core(grid, mat, rim_, (h_start, p_start), (rtol, max_steps, bool(dense), tol_scale), mode)

    if all_concrete(mat, rim, h0):
        # the starts in turn: the given one or the isothermal reference; with both rims held by
        # rings also the straight interpolation between the rings, which never folds (the
        # isothermal reference blended onto the rings can fold for a strongly anisotropic
        # tissue; docs/theory.md §3.5). Newton from each, then the descent from each.
        starts = [(h0, p)] + ([_ring_start(grid, rim, dtype)] if ringed else [])
        modes = ["newton"] + (["fallback"] if rim.conservative and fallback is not False else [])
        spent = 0
        for mode in modes:
            for h_s, p_s in starts:
                out, ok = core(mode, h_s, p_s)
                out = eqx.tree_at(lambda o: o.num_steps, out, out.num_steps + spent)
                out, ok = _refresh(core, out, ok)
                spent = out.num_steps
                if bool(ok):
                    break
            if not bool(ok) and mode == "newton" and _has_bending(rim):
                out, ok = _tube_bending_continuation(core, rim, out, ok, h0, p)
            if bool(ok):
                break
    else:
        out, ok = core("cond" if fallback is not False and rim.conservative else "newton")
    rim_pair = (Free(), Free()) if rims is None else tuple(rims)
    tol = controls.resolution(dtype)
    if all_concrete(ok, out.w.periodic):
        import dataclasses

        # a failed solve is diagnosed on its last iterate (a rim that crossed itself has no
        # equilibrium in this model), an unresolved one on its solution (a creased free rim)
        diagnosis = None
        if not bool(ok) and bool(jnp.all(jnp.isfinite(out.w.periodic))):
            diagnosis = _diagnose(grid, mat, rim_pair, out, converged=False)
        elif bool(ok) and float(out.resolution) > tol:
            diagnosis = _diagnose(grid, mat, rim_pair, out, converged=True)
        out = dataclasses.replace(out, diagnosis=diagnosis)
    if throw:
        creased = out.diagnosis is not None and out.diagnosis.creased
        msg = (f"equilibrium: Newton force balance on the tube did not converge (residual above {out.residual_tol:.0e},"
               " or det Dw <= 0: the configuration folds); "
               + (out.diagnosis.message() if creased else "raise `max_steps`, refine the grid or check the rim data"))
        out = check_converged(out, ok, msg, lambda: f"residual={float(out.residual):.3e}, "
                              f"rims={float(out.boundary_residual):.3e}, steps={int(out.num_steps)}")
    report_resolution("equilibrium", grid, ok, out.resolution, tol, controls.require_resolved, out.diagnosis)
    return out


def _diagnose(grid, mat, rims, out, converged):
    from ._diagnosis import diagnose_tube

    try:
        return diagnose_tube(grid, mat, rims, out, converged=converged)
    except (np.linalg.LinAlgError, ValueError, FloatingPointError):  # a folded iterate's moduli can be NaN
        return None
