"""The linear theory on the disk (docs/theory.md §3.4): the effective elasticity of a small tension
perturbation with its rim condition (Navier), the Airy stress function, and the
conformal-isogonal decomposition of a displacement.
"""

from __future__ import annotations


import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
from jax import lax
from jaxtyping import Array, Float

from .._errors import ConvergenceError  # noqa: F401
from ._grid import DiskGrid
from ._beltrami import _integrate_gradient, _mu_analytic_completion, _value_at_origin
from ._modes import (_vec, AbstractDiskSolver, airy_solve, check_disk_solver)
from .._core.stress import airy_stress
from .._core.stress import (linear_stress_from_gradient)
from .._core.resolution import default_resolution_tol, report_resolution, spectral_tail
from .._core.validate import _fail, check_scalar_field
from .._rims.conditions import AbstractRim, Clamped, Free, Mixed, StressTraction, Traction  # noqa: F401
from ._rims import _boundary_field  # noqa: F401  (registers the disk's rim resolvers)

from .._core.tolerances import tolerance
from ._cable_force import cable_force
from ._solutions import DiskLinearSolution
from ._options import DiskOptions
from ._equilibrium import AbstractBoundary, _mean_clamp, _newton_solve, _preconditioner, _resolve_boundary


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


def linear_stress(grid: DiskGrid, u, log_lambda, delta_n, bulk_modulus, p0=1.0):
    """Linearised total stress ``p0 [½(∇u + ∇uᵀ - ∇·u I) + ((B - ½)∇·u - Bδn + log λ) I]``.

    Paper eq. effective_hooke with the corrected sign of ``δn`` (see ``_linear``); its
    divergence is the corrected Navier operator ``(p0/2)[Δu + (2B-1)∇∇·u - 2∇(Bδn - log λ)]``.
    """
    H = grid.jacobian(u)
    return _linear_stress_from_grad(H, log_lambda, delta_n, bulk_modulus, p0)


_linear_stress_from_grad = linear_stress_from_gradient


@eqx.filter_jit
def _linear_core(grid, sources, rim, solver):
    """The jitted linear solve: `sources` ``(log λ_g, δn, B, p0)``, `rim` ``(mask, clamped
    positions, load, free, mean clamp)``."""
    (ll, dn, B, p0), (mask, wb, tdata, free, cbar) = sources, rim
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
    sol = _newton_solve(grid, (P_args, lambda a: a[3]), y0, args, free, (tolerance("disk_linear_rtol", dtype), 6),
                        solver, pre)
    w, lam = sol.value
    u = w - _vec(xi).astype(dtype)
    sig = linear_stress(grid, u, ll, dn, B, p0)
    div = grid.tensor_divergence(sig)
    res = jnp.max(jnp.abs(div[1:])) / jnp.maximum(jnp.max(jnp.abs(sig)), jnp.finfo(dtype).tiny)
    return u, sig, res, sol.result


def linear_disk_equilibrium(grid: DiskGrid, log_lambda, delta_n, bulk_modulus, *, p0=1.0,
                            options: DiskOptions | None = None, resolution_tol: float | None = None,
                            require_resolved: bool = False) -> DiskLinearSolution:
    """Linearised equilibrium on the disk: the Navier form (corrected eq. navier)

        ``Δu + (2B-1)∇(∇·u) = 2∇(Bδn - log λ_g)``

    with the boundary conditions of :func:`equilibrium` (tractions of the linear stress
    :func:`linear_stress`; clamped rows ``u = w_b - ξ``). Sources are functions of the
    reference coordinates, taken equal to ξ (the linear theory's ``z ≈ ξ``). The Airy
    function is the isogonal potential of ``u`` (:func:`conformal_isogonal_decomposition`),
    so ``σ^tot = p0(∂α∂βθ - Δθ δαβ)`` up to a uniform isotropic stress. `options`: the
    :class:`DiskOptions` (its `boundary` and `solver`).
    """
    options = DiskOptions() if options is None else options
    boundary, solver = options.boundary, check_disk_solver(options.solver)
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
    u, sig, res, result = _linear_core(grid, (ll, dn, B, jnp.asarray(p0, dtype)),
                                       (mask, wb, tdata, free, _mean_clamp(mask)), solver)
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
