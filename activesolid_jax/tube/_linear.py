"""Linearised equilibrium on the tube (paper Sect. "Linearized theory", with the corrections
of docs/theory.md §2): the Navier form

    Δu + (2B - 1) ∇(∇·u) = 2 ∇(B δn - log λ_g)

for ``w = ξ + u``, ``u = (δP/C) ξ1 e1 + periodic``, with the rim conditions of the force
balance (:mod:`activesolid_jax.tube._rims`) read with the linear stress

    σ^tot = p0 [½(∇u + ∇uᵀ - ∇·u I) + ((B - ½) ∇·u - B δn + log λ) I]

(tractions ``σ^tot·N = t``, clamped rows ``ξ + u = w_b``) and the period row ``∫ σ_11 = 0``
without a clamp. It is the force-balance collocation of :mod:`._equilibrium` with this
stress: exactly linear, so Newton converges in one step (the preconditioned Krylov or the
dense backend). The Airy function returned is the periodic part of ``θ`` with
``σ^tot = p0 (∂α∂β θ - Δθ δαβ)``: the non-periodic part ``τ ξ1 ξ2 - σ̄_22 ξ1²/2`` (a uniform
twist ``σ_12 = p0 τ`` and the mean axial stress ``σ̄_22``) is not represented.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx
from jax import lax

from .._core.resolution import default_resolution_tol, report_resolution, spectral_tail
from .._core.solutions import LinearSolution
from .._core.stress import linear_stress_from_gradient
from .._core.tolerances import tolerance
from .._core.validate import _fail, check_scalar_field
from ._equilibrium import _deformation, _navier, _newton, _residual, _rim_data
from ._grid import TubeGrid
from ._rims import Free


class TubeLinearSolution(LinearSolution):
    """The linear response on the tube (:func:`linear_equilibrium`): the fields of
    :class:`LinearSolution`, the relative collocation `residual`, the `period` of ``ξ + u``
    and the Newton `result`. `displacement` is ``u = w - ξ``, the hoop stretch
    ``((period - C)/C) ξ1 e1`` included (so it is not periodic unless the period is ``C``);
    with no rim clamped its mean is zero."""

    displacement: jnp.ndarray
    total_stress: jnp.ndarray
    airy: jnp.ndarray
    resolution: jnp.ndarray
    resolution_tol: float = eqx.field(static=True)
    residual: jnp.ndarray
    period: jnp.ndarray
    result: optx.RESULTS

    @property
    def converged(self):
        return self.result == optx.RESULTS.successful


class _LinearMaterial(eqx.Module):
    """The linear stress as the force-balance residual's material (``piola(F)`` at ``F = I + ∇u``)."""

    log_lambda: jnp.ndarray
    delta_n: jnp.ndarray
    B: jnp.ndarray
    p0: jnp.ndarray

    def piola(self, F):
        return linear_stress_from_gradient(F - jnp.eye(2, dtype=F.dtype), self.log_lambda, self.delta_n, self.B,
                                           self.p0)


def airy_periodic(grid: TubeGrid, sigma, p0):
    """The periodic part of the Airy function of a balanced stress (module docs): the
    ξ1-modes from ``σ_22 = -p0 ∂1²θ``, the ring means from ``σ̄_11 = -p0 θ̄''`` with
    ``θ̄ = θ̄' = 0`` on rim 0."""
    t = grid._t
    k = jnp.asarray(t["k"])
    s22 = jnp.fft.fft(sigma[..., 1, 1], axis=1)
    th = jnp.where(k == 0, 0.0, s22 / (p0 * jnp.where(k == 0, 1.0, k**2)))
    theta = jnp.real(jnp.fft.ifft(th, axis=1))
    s11 = jnp.mean(sigma[..., 0, 0], axis=1)
    D = jnp.asarray(t["Ds"], sigma.dtype)
    n = grid.n_s
    e0 = jnp.eye(n, dtype=sigma.dtype)[:1]
    lhs = jnp.concatenate([D @ D, e0, e0 @ D], 0)
    rhs = jnp.concatenate([-s11 / p0, jnp.zeros(2, sigma.dtype)])
    tbar = jnp.linalg.lstsq(lhs, rhs)[0]
    return theta + tbar[:, None]


@eqx.filter_jit
def _linear_core(grid, lin, rim, dense):
    dtype = lin.log_lambda.dtype
    xi = grid.xi
    y0 = (jnp.stack([jnp.zeros(grid.shape, dtype), xi.imag.astype(dtype)], -1), jnp.asarray(grid.circumference, dtype),
          jnp.zeros(2, dtype))
    zero = jnp.zeros((), dtype)
    A = jax.jacfwd(lambda F: linear_stress_from_gradient(F - jnp.eye(2, dtype=dtype), zero, zero, lin.B, lin.p0))(
        jnp.eye(2, dtype=dtype))  # the (uniform) moduli of the linear stress
    pre = None if dense else _navier(grid, jnp.broadcast_to(A, (grid.n_s,) + A.shape), lin.p0, rim)
    pre = None if pre is None else lax.stop_gradient(pre)
    sol = _newton(grid, lin, rim, y0, tolerance("disk_newton_rtol", dtype), 6, dense, pre)
    h, p, lam = sol.value
    F = _deformation(grid, h, p)
    sig = lin.piola(F)
    _, _, _, div, rb = _residual(grid, lin, rim, h, p, lam)
    scale = jnp.maximum(jnp.max(jnp.abs(sig)), jnp.finfo(dtype).tiny)
    res = jnp.maximum(jnp.max(jnp.abs((div - grid.nyquist(div))[1:-1])), jnp.max(jnp.abs(rb))) / scale
    # u = w - ξ = ((p - C)/C) ξ1 e1 + h - i ξ2
    disp = h.at[..., 1].add(-xi.imag.astype(dtype)).at[..., 0].add(((p - grid.circumference) / grid.circumference)
                                                                   * xi.real.astype(dtype))
    if not rim.anchored:
        disp = disp - grid.mean(disp)
    return disp, sig, res, p, sol.result


def tube_linear_equilibrium(grid: TubeGrid, log_lambda, delta_n, bulk_modulus, p0=1.0, *, options=None,
                            resolution_tol=None, require_resolved: bool = False):
    """Linearised equilibrium of the tube (module docs), with the rims and the solver of
    `options` (:class:`TubeOptions`). See :func:`linear_equilibrium`."""
    rims, dense = (None, False) if options is None else (options.rims, options.solver == "dense")
    ll = check_scalar_field(grid, jnp.asarray(log_lambda), "log_lambda")
    dtype = ll.dtype
    dn = check_scalar_field(grid, jnp.asarray(delta_n, dtype), "delta_n")
    rim = _rim_data(grid, (Free(), Free()) if rims is None else rims, dtype)
    B = jnp.asarray(bulk_modulus, dtype)
    B = _fail(B, ~(B > (0.0 if rim.anchored else 0.5)), "`bulk_modulus` must be > 1/2 with no rim clamped (> 0 with "
              "a clamp)")
    p0 = jnp.asarray(p0, dtype)
    p0 = _fail(p0, ~(p0 > 0), "`p0` must be positive")
    disp, sig, res, period, result = _linear_core(grid, _LinearMaterial(ll, dn, B, p0), rim, bool(dense))
    tol_res = max(tolerance("disk_force_tol", dtype), 10 * float(jnp.finfo(dtype).eps) * grid.n_s**4)
    result = optx.RESULTS.where((result == optx.RESULTS.successful) & (res <= tol_res), optx.RESULTS.successful,
                                optx.RESULTS.nonlinear_divergence)
    uc = disp[..., 0] + 1j * disp[..., 1]
    uc_per = uc - ((period - grid.circumference) / grid.circumference) * grid.xi.real
    tol = float(default_resolution_tol(dtype) if resolution_tol is None else resolution_tol)
    sol = TubeLinearSolution(disp, sig, airy_periodic(grid, sig, p0),
                             spectral_tail(grid, uc_per, jnp.max(jnp.abs(uc_per - jnp.mean(uc_per)))), tol, res,
                             period, result)
    report_resolution("linear_equilibrium", grid, sol.converged, sol.resolution, tol, require_resolved)
    return sol
