"""Isothermal coordinates and the quasiconformal flow on the disk (paper eqs.
beltrami_g, natural_bcs, beltrami_flow_Eulerian, Greens_complex; appendix
"Integrating the quasiconformal flow via Green's functions").

**Natural boundary conditions (default).** We follow docs/theory.md §3.1. With
``u = log λ_g`` the metric ``e^{-2u} g`` is flat, which is the linear Dirichlet
problem

    Δ_g u = -K_g  in the disk,     u = 0 on the boundary          (natural_bcs)

(``Δ_g`` the Laplace–Beltrami operator in ξ, ``K_g`` the Brioschi curvature).
Then ``|∂_ξ z| = (Tr √g / 2) e^{-u}`` and ``L = log ∂_ξ z = ρ + iφ`` obeys
``∂̄L - μ∂L = ∂μ``. For a real unknown ``φ`` this equation is *algebraic* in
``∂φ``: with ``q = -i(∂μ - ∂̄ρ + μ∂ρ)``, ``∂φ = (q̄ + μ̄ q)/(1 - |μ|²)``. Both
``φ`` and finally ``z`` (from ``∂z = e^L``, ``∂̄z = μ e^L``) are recovered by
integrating a gradient field (a flat Dirichlet problem with the rim values from the
tangential component, docs/theory.md §3.1). The flat solves are exact per-Fourier-mode
solves (``_disk_modes``, one diagonalisation per parity); the ``Δ_g``
Dirichlet problem is solved by GMRES preconditioned by the flat per-mode Dirichlet
solve (:class:`KrylovCollocation`, the default), or, with
``solver=DenseCollocation()``, every system by a dense LU (the small-grid
reference). Gradients are implicit: one transposed solve each, never an unrolled
iteration.

**Gauge.** ``z`` is unique up to a rigid motion; we fix ``z(0) = 0`` and
``arg ∂_ξ z(0) = 0``. There is no scaling freedom: natural BCs fix the size of
the physical domain ``Ω = z(D)``, whose boundary curve is ``map.boundary()``.

**Disk normalisation.** ``ẑ = h ∘ z`` with ``h : Ω → D`` the Riemann map,
``h(0) = 0``, ``h'(0) > 0``. We write ``h(z) = z e^{G(z)}`` with ``G`` analytic,
so ``Re G`` is harmonic with ``Re G = -log|z|`` on ``∂Ω``. Harmonicity in ``z`` is
``Δ_g``-harmonicity in ξ (conformal invariance), so this is the same Dirichlet
operator; ``Im G`` follows from the same algebraic step. The conformal map back
from the disk to the natural domain is evaluated with the appendix's tools: the
boundary scale factor ``λ_{ẑ|z}``, the Poisson kernel, the boundary curvature and
Cauchy's integral (:class:`DiskNormalization`).

**Flow form.** The adiabatic flow ``ż`` for a tension rate ``m`` (mixed tensor
``g⁻¹∂_t g``, given in the current isothermal frame) is the derivative of the
isothermal map along ``∂_t g = g m``. We compute it as the exact linearisation
(a JVP through the solves above), which solves

    ∂̄_z ż = m_zz / 4 in Ω,      Re ∂_z ż = m_zz̄ / 4 on ∂Ω,

the second condition being the time derivative of ``λ_g|∂Ω = 1``. The paper's
eq. beltrami_flow_Eulerian prints ``Re[∂̄_z ż] = m_zz̄`` for it; ``∂̄_z ż`` is fixed
in the bulk by the first equation, and differentiating ``λ_g = 1`` gives the
``∂_z``, ``1/4`` form (a correction of the paper's form, tested; docs/theory.md §2).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
from jax import lax
from jaxtyping import Array, Complex, Float

from ._grid import DiskGrid, DiskMap
from .._core.geometry import beltrami_coefficient, det2, gaussian_curvature, inv2, tensor_from_complex
from ._modes import AbstractDiskSolver, FloorGMRES, KrylovCollocation, check_disk_solver, dirichlet_solve
from .._core.domain import as_map
from .._core.validate import check_metric
from .._errors import ConvergenceError, check_converged  # noqa: F401
from .._core.solutions import BeltramiSolution
from .._core.tolerances import collocation_floor

_KRYLOV = KrylovCollocation()


# ----------------------------------------------------------------- linear solves
def _laplace_beltrami_dirichlet(grid: DiskGrid, g, rhs_int, bc, solver: AbstractDiskSolver = _KRYLOV):
    """Solve ``∂_a(√det g g^{ab} ∂_b u) = rhs_int`` inside, ``u = bc`` on the boundary ring.

    Krylov backend: GMRES on the operator left-preconditioned by the flat per-mode
    Dirichlet solve (scaled by the mean of ``tr(√det g g⁻¹)/2``); the preconditioner is
    part of the operator, so the transposed (adjoint) solve is preconditioned too.
    """
    A = jnp.sqrt(det2(g))[..., None, None] * inv2(g)

    def op(u):
        un = grid.nyquist(u)
        v = u - un
        gu = grid.gradient(v)
        flux = jnp.einsum("...ab,...b->...a", A, gu)
        out = grid.divergence(flux).at[0].set(v[0])
        return out - grid.nyquist(out) + un

    b = rhs_int.at[0].set(bc)
    b = b - grid.nyquist(b)
    struct = jax.ShapeDtypeStruct(grid.shape, rhs_int.dtype)
    if solver.is_dense():
        sol = lx.linear_solve(lx.FunctionLinearOperator(op, struct), b, lx.LU(), throw=False)
        return sol.value, sol.result, jnp.asarray(1)
    c = lax.stop_gradient(jnp.mean(0.5 * (A[..., 0, 0] + A[..., 1, 1])))
    row_scale = jnp.ones(grid.n_r, rhs_int.dtype).at[1:].set(1.0 / c)[:, None]

    def pre(v):
        return dirichlet_solve(grid, v * row_scale)

    rt = solver.resolved_rtol(rhs_int.dtype)
    lin = FloorGMRES(rtol=rt, atol=rt, restart=solver.restart, max_steps=solver.max_restarts,
                     accept=collocation_floor("disk_integrate_accept", rhs_int.dtype, grid.n_r))
    sol = lx.linear_solve(lx.FunctionLinearOperator(lambda u: pre(op(u)), struct), pre(b), lin, throw=False)
    return sol.value, sol.result, sol.stats["num_steps"]


def _rim_antiderivative(grid: DiskGrid, vt):
    """``F(θ)`` on the rim with ``∂_θ F = vt`` and zero mean (Fourier; the Nyquist mode is 0)."""
    k = jnp.asarray(grid._t["kd"][: grid.n_theta // 2 + 1], vt.dtype)
    fh = jnp.fft.rfft(vt) / jnp.where(k == 0, 1.0, 1j * k)
    return jnp.fft.irfft(jnp.where(k == 0, 0.0, fh), n=grid.n_theta)


def _integrate_gradient(grid: DiskGrid, v1, v2, solver: AbstractDiskSolver = _KRYLOV):
    """Find ``f`` with ``∇f = (v1, v2)`` and quadrature mean zero.

    Rows: ``Δf = ∂1v1 + ∂2v2`` inside and, on the rim, the value ``f = F`` with
    ``∂_θ F = v·e_θ`` (the rim antiderivative of the tangential component, exact in
    Fourier), a flat Dirichlet problem; then the mean is removed. For a gradient field this
    is the same ``f`` as the Neumann problem (``∂_r f = v·e_r`` on the rim), but it uses no
    derivative row on the rim: the Chebyshev derivative there carries ``eps·n_r²`` roundoff,
    which set a relative scale error of 2e-10 on the 256×512 map (docs/theory.md §3.1,
    "Numerics").
    Real fields; complex fields are handled as two real solves.
    """
    if jnp.iscomplexobj(v1) or jnp.iscomplexobj(v2):
        fr = _integrate_gradient(grid, jnp.real(v1), jnp.real(v2), solver)
        fi = _integrate_gradient(grid, jnp.imag(v1), jnp.imag(v2), solver)
        return (fr[0] + 1j * fi[0], lx.RESULTS.where(fr[1] == lx.RESULTS.successful, fi[1], fr[1]))
    th = grid.theta
    c, s = jnp.cos(th).astype(v1.dtype), jnp.sin(th).astype(v1.dtype)
    w = grid.weights.astype(v1.dtype)
    rhs = grid.partial(v1, 0) + grid.partial(v2, 1)
    rhs = rhs.at[0].set(_rim_antiderivative(grid, c * v2[0] - s * v1[0]))
    rhs = rhs - grid.nyquist(rhs)
    if solver.is_dense():
        struct = jax.ShapeDtypeStruct(grid.shape, v1.dtype)
        sol = lx.linear_solve(lx.FunctionLinearOperator(lambda u: _flat_dirichlet(grid, u), struct), rhs, lx.LU(),
                              throw=False)
        f, result = sol.value, sol.result
    else:  # exact per-mode solve of the same collocation system
        f, result = dirichlet_solve(grid, rhs), lx.RESULTS.successful
    return f - jnp.sum(w * f) / jnp.sum(w), result


def _flat_dirichlet(grid: DiskGrid, u):
    """The flat Dirichlet collocation operator: ``Δu`` inside, ``u`` on the rim, Nyquist pinned."""
    un = grid.nyquist(u)
    v = u - un
    out = grid.laplacian(v).at[0].set(v[0])
    return out - grid.nyquist(out) + un


def _value_at_origin(grid: DiskGrid, f):
    return grid.interpolate(f, jnp.zeros((1,), dtype=jnp.result_type(f, 1j)))[0]


def _mu_analytic_completion(grid: DiskGrid, mu, re_part, rhs, solver: AbstractDiskSolver = _KRYLOV):
    """Real ``φ`` with ``(∂̄ - μ∂)(re_part + iφ) = rhs``: ``∂φ`` is algebraic, then integrate."""
    Q = rhs - grid.dbar(re_part) + mu * grid.d(re_part)
    q = -1j * Q
    c = (jnp.conj(q) + jnp.conj(mu) * q) / (1 - jnp.abs(mu) ** 2)  # ∂φ
    return _integrate_gradient(grid, 2 * jnp.real(c), -2 * jnp.imag(c), solver)


def _worst(*results):
    out = results[0]
    for r in results[1:]:
        out = lx.RESULTS.where(out == lx.RESULTS.successful, r, out)
    return out


def _natural_core(grid: DiskGrid, g, solver: AbstractDiskSolver = _KRYLOV):
    mu = beltrami_coefficient(g).astype(jnp.result_type(g.dtype, 1j))
    trs = jnp.sqrt(g[..., 0, 0] + g[..., 1, 1] + 2 * jnp.sqrt(det2(g))) / 2  # Tr √g / 2
    K = gaussian_curvature(grid, g)
    sq = jnp.sqrt(det2(g))
    u, r1, steps = _laplace_beltrami_dirichlet(grid, g, -K * sq, jnp.zeros(grid.n_theta, g.dtype), solver)
    rho = jnp.log(trs) - u
    phi, r2 = _mu_analytic_completion(grid, mu, rho, grid.d(mu), solver)
    phi = phi - jnp.real(_value_at_origin(grid, phi))
    dz = jnp.exp(rho + 1j * phi)
    dzb = mu * dz
    z, r3 = _integrate_gradient(grid, dz + dzb, 1j * (dz - dzb), solver)
    z = z - _value_at_origin(grid, z)
    return z, u, _worst(r1, r2, r3), steps


def _disk_core(grid: DiskGrid, g, z, solver: AbstractDiskSolver = _KRYLOV):
    mu = beltrami_coefficient(g).astype(jnp.result_type(g.dtype, 1j))
    reG, r1, steps = _laplace_beltrami_dirichlet(grid, g, jnp.zeros(grid.shape, g.dtype), -jnp.log(jnp.abs(z[0])), solver)
    imG, r2 = _mu_analytic_completion(grid, mu, reG, jnp.zeros_like(mu), solver)
    imG = imG - jnp.real(_value_at_origin(grid, imG))
    zhat = z * jnp.exp(reG + 1j * imG)
    return zhat, _worst(r1, r2), steps


def _diagnostics(grid, g, zvals):
    zm = DiskMap(grid, zvals)
    zz, zzb = zm.wirtinger()
    mu = beltrami_coefficient(g)
    res = jnp.max(jnp.abs(zzb - mu * zz)) / jnp.max(jnp.abs(zz))
    jz = jnp.abs(zz) ** 2 - jnp.abs(zzb) ** 2
    lam = det2(g) ** 0.25 / jnp.sqrt(jnp.abs(jz))
    return zm, res, lam, jz


def _finish(grid, g, zvals, result, throw, name, tol, steps):
    zm, res, lam, jz = _diagnostics(grid, g, zvals)
    ok = (result == lx.RESULTS.successful) & (res <= tol) & jnp.all(jz > 0) & jnp.all(jnp.isfinite(zvals))
    result = lx.RESULTS.where(ok, lx.RESULTS.successful, lx.RESULTS.singular)
    sol = BeltramiSolution(zm, result, jnp.asarray(steps), res)
    if throw:
        msg = (f"{name}: the disk isothermal map failed (Beltrami residual above {tol:.0e}, a singular "
               "collocation system, or a folded map); refine the grid or check that g is smooth")
        sol = check_converged(sol, ok, msg, lambda: f"residual={float(res):.3e}")
    return sol


#: default ``residual_tol`` of the disk isothermal map (both dtypes)
MAP_RESIDUAL_TOL = 1e-1


def _tol(dtype):
    """Gross-failure threshold on the relative Beltrami residual ``|∂̄z - μ∂z|/|∂z|``.

    The residual is measured with spectral derivatives, so it carries the truncation
    error of the grid as well as solver failures (folds, singular systems give O(1)).
    It only separates "the solve failed" from "the solve worked": ``converged`` means the
    collocation systems were solved, the map does not fold, and this residual is below
    1e-1. Whether the grid *resolves* the map is the separate verdict
    ``BeltramiSolution.resolved`` (the spectral-tail estimate against ``resolution_tol``),
    the same policy as on the torus; resolved problems reach residuals of 1e-9 to 1e-12.
    """
    del dtype
    return MAP_RESIDUAL_TOL


@eqx.filter_jit
def _natural_jit(grid, g, solver: AbstractDiskSolver = _KRYLOV):
    return _natural_core(grid, g, solver)


@eqx.filter_jit
def _disk_jit(grid, g, solver: AbstractDiskSolver = _KRYLOV):
    z, _, r1, s1 = _natural_core(grid, g, solver)
    zhat, r2, s2 = _disk_core(grid, g, z, solver)
    return z, zhat, _worst(r1, r2), s1 + s2


def disk_isothermal_coordinates(
    grid: DiskGrid, g: Float[Array, "n_r n_theta 2 2"], *, normalization: str = "natural", throw: bool = True,
    residual_tol: float | None = None, solver: AbstractDiskSolver | None = None,
):
    """g-isothermal coordinates on the disk. See :func:`isothermal_coordinates`."""
    solver = check_disk_solver(solver)
    g = check_metric(grid, jnp.asarray(g), "g")
    tol = _tol(g.dtype) if residual_tol is None else float(residual_tol)
    if normalization == "natural":
        z, _, result, steps = _natural_jit(grid, g, solver)
        return _finish(grid, g, z, result, throw, "isothermal_coordinates", tol, steps)
    if normalization == "disk":
        z, zhat, result, steps = _disk_jit(grid, g, solver)
        return _finish(grid, g, zhat, result, throw, "isothermal_coordinates", tol, steps)
    raise ValueError(f"`normalization` must be 'natural' or 'disk', got {normalization!r}")


def log_conformal_factor(grid: DiskGrid, g) -> Float[Array, "n_r n_theta"]:
    """``log λ_g`` for natural BCs: the solution of ``Δ_g u = -K_g``, ``u|∂D = 0`` (docs/theory.md §3.1)."""
    g = check_metric(grid, jnp.asarray(g), "g")
    return _natural_jit(grid, g)[1]


# --------------------------------------------------------------- normalisation
class DiskNormalization(eqx.Module):
    """The disk-normalised isothermal map ``ẑ`` and the conformal map ``ẑ ↦ z`` back to the
    natural domain (paper appendix "Integrating the quasiconformal flow via Green's functions").

    **Fields:** `zhat` (:class:`DiskMap` onto the unit disk, ``ẑ(0) = 0``, rotation fixed
    by ``h'(0) > 0`` for ``h : z ↦ ẑ``), `z` (the natural map), `result`.

    **Conventions (corrected from the paper).** With ``λ = |∂_ẑ z|`` on ``∂D``:
    the Poisson kernel is ``P(ẑ, ẑ') = Re[(ẑ' + ẑ)/(ẑ' - ẑ)]`` (the paper's
    ``(ẑ + ẑ')/(ẑ - ẑ')`` has the opposite sign), and the curvature of the image
    of the unit circle is ``κ = λ⁻¹ (1 + ∂_n log λ)`` (the paper's
    ``λ⁻¹ + ∂_n λ⁻¹`` flips the sign of the second term).
    """

    zhat: DiskMap
    z: DiskMap
    result: lx.RESULTS

    @property
    def grid(self) -> DiskGrid:
        return self.z.grid

    def scale_factor(self) -> Float[Array, "n_r n_theta"]:
        """``λ_{ẑ|z} = |∂_ẑ z| = |∂_ξ z| / |∂_ξ ẑ|`` at the nodes (both maps share μ_g)."""
        return jnp.abs(self.z.wirtinger()[0]) / jnp.abs(self.zhat.wirtinger()[0])

    def boundary_points(self) -> Complex[Array, " n_theta"]:
        """``ẑ`` on the boundary nodes: points of the unit circle (not equispaced)."""
        return self.zhat.boundary()

    def _boundary_samples(self, upsample: int = 8):
        """ẑ, dẑ/dθ and z on ``upsample × n_theta`` equispaced Lagrangian angles.

        The boundary rules below are trapezoidal in θ, whose error at an interior
        point of radius ρ decays like ``ρ^M``; upsampling the (spectrally
        interpolated) boundary data keeps them accurate near the boundary.
        """
        grid = self.grid
        M = upsample * grid.n_theta
        th = jnp.linspace(0, 2 * np.pi, M, endpoint=False)
        zb = self.zhat.boundary()
        dzb = grid.partial_theta(zb[None, :])[0]
        return (grid.interpolate_boundary(zb, th), grid.interpolate_boundary(dzb, th),
                grid.interpolate_boundary(self.z.boundary(), th), th)

    def poisson(self, boundary_values: Float[Array, " n_theta"], points: Complex[Array, " m"]) -> Array:
        """Harmonic extension ``(2π)⁻¹ ∮ P(ẑ, ẑ') f(ẑ') |dẑ'|`` to interior points `points` (ẑ)."""
        zb, dzb, _, th = self._boundary_samples()
        f = self.grid.interpolate_boundary(jnp.asarray(boundary_values), th)
        pts = jnp.asarray(points)[..., None]
        P = jnp.real((zb + pts) / (zb - pts))
        return jnp.sum(P * f * jnp.abs(dzb), axis=-1) / th.shape[0]

    def log_scale_factor_normal_derivative(self) -> Float[Array, " n_theta"]:
        """``∂_n log λ`` on ``∂D`` from the boundary values alone (the appendix's kernel).

        ``∂_n u(e^{it}) = (2π)⁻¹ ∮ Re[(ẑ'+ẑ)/(ẑ'-ẑ)]``-derivative, computed as the
        Hilbert-transform derivative: for boundary data on the circle with Fourier
        coefficients ``c_k`` (in the angle of ẑ), ``∂_n u = Σ |k| c_k e^{ikα}``.
        """
        zb = self.zhat.boundary()
        alpha = jnp.unwrap(jnp.angle(zb))
        logl = jnp.log(self.scale_factor()[0])
        # resample onto equispaced ẑ-angles by solving for the θ(α) relation spectrally
        n = 4 * self.grid.n_theta
        a_eq = jnp.linspace(0, 2 * np.pi, n, endpoint=False) + alpha[0]
        # invert α(θ) by Newton on the trigonometric interpolant of α(θ) - θ
        grid = self.grid
        th0 = grid.theta
        per = alpha - th0

        def alpha_of(t):
            return t + grid.interpolate_boundary(per, t)

        t = a_eq - per[0]
        for _ in range(30):
            f = alpha_of(t) - a_eq
            dper = grid.interpolate_boundary(grid.partial_theta(per[None, :])[0], t)
            t = t - f / (1 + dper)
        vals = grid.interpolate_boundary(logl, t)
        ch = jnp.fft.fft(vals) / n
        k = jnp.fft.fftfreq(n, 1.0 / n)
        # back to the nodes' angles α_k: trigonometric interpolation
        e = jnp.exp(1j * k[None, :] * (alpha[:, None] - alpha[0]))
        return jnp.real(e @ (jnp.abs(k) * ch))

    def boundary_curvature(self) -> Float[Array, " n_theta"]:
        """Curvature ``κ = λ⁻¹(1 + ∂_n log λ)`` of ``∂Ω`` at the boundary nodes (appendix formula, corrected)."""
        lam = self.scale_factor()[0]
        return (1 + self.log_scale_factor_normal_derivative()) / lam

    def cauchy_integral(self, points: Complex[Array, " m"]) -> Complex[Array, " m"]:
        """``z(ẑ) = (2πi)⁻¹ ∮ z(ẑ')/(ẑ' - ẑ) dẑ'`` at interior points `points` (ẑ)."""
        zb, dzb, wb, th = self._boundary_samples()
        pts = jnp.asarray(points)[..., None]
        return jnp.sum(wb * dzb / (zb - pts), axis=-1) / (1j * th.shape[0])


def disk_normalization(grid: DiskGrid, g, *, throw: bool = True) -> DiskNormalization:
    """Disk-normalised isothermal coordinates and the conformal map to the natural domain."""
    g = check_metric(grid, jnp.asarray(g), "g")
    z, zhat, result, steps = _disk_jit(grid, g)
    s1 = _finish(grid, g, z, result, throw, "disk_normalization", _tol(g.dtype), steps)
    s2 = _finish(grid, g, zhat, result, throw, "disk_normalization", _tol(g.dtype), steps)
    return DiskNormalization(s2.map, s1.map, s2.result)


# ------------------------------------------------------------------ flow form
def rate_tensor(grid: DiskGrid, z: DiskMap, m_zz, m_zzbar) -> Float[Array, "n_r n_theta 2 2"]:
    """``∂_t g`` in ξ for a mixed rate ``m`` given in the isothermal frame of `z` (docs/theory.md §3.3),
    up to the conformal factor: ``Dzᵀ m Dz`` with ``m = T(m_zz̄, m_zz)``."""
    m = tensor_from_complex(jnp.broadcast_to(m_zzbar, grid.shape), jnp.broadcast_to(m_zz, grid.shape))
    Dz = z.jacobian()
    return jnp.swapaxes(Dz, -1, -2) @ m @ Dz


def harmonic_extension(grid: DiskGrid, h_b: Float[Array, " n_theta"]) -> Float[Array, "n_r n_theta"]:
    """The harmonic function on the Lagrangian disk with boundary values `h_b`: ``Σ ĥ_k r^{|k|} e^{ikθ}``."""
    n = grid.n_theta
    hh = jnp.fft.fft(h_b) / n
    k = np.abs(np.fft.fftfreq(n, 1.0 / n))
    rk = jnp.asarray(grid._t["r"][:, None] ** k[None, :])
    out = jnp.fft.ifft(rk * hh[None, :], axis=1) * n
    return out if jnp.iscomplexobj(h_b) else jnp.real(out)


def disk_beltrami_flow(
    grid: DiskGrid,
    z: DiskMap,
    f: Complex[Array, "n_r n_theta"],
    trace_rate: Float[Array, " n_theta"] | float = 0.0,
    *,
    boundary: str = "natural",
    solver: AbstractDiskSolver | None = None,
):
    """The flow form on the disk: a :class:`BeltramiSolution` whose map holds ``ż`` at the nodes.

    Solves ``∂̄_z ż = f`` (``f = m_zz/4``, sampled at the Lagrangian nodes) with, for
    ``boundary="natural"``, ``Re ∂_z ż = trace_rate`` on ``∂Ω`` (``trace_rate = m_zz̄/4``
    on the boundary nodes); the rigid gauge is ``ż(0) = 0``, ``Im(∂_ξ ż/∂_ξ z)(0) = 0``.
    For ``boundary="disk"`` the domain is the unit disk (`z` must be disk-normalised)
    and ż is tangent to the circle (``trace_rate`` unused); gauge ``ż(0) = 0`` and
    the rotation of :class:`DiskNormalization`. `z` may be a map or its node positions.
    """
    z = as_map(grid, z, "z")
    zv = jnp.asarray(z.values)
    dtype = jnp.real(zv).dtype
    g0 = jnp.swapaxes(z.jacobian(), -1, -2) @ z.jacobian()  # z is its natural map (λ = 1)
    h = harmonic_extension(grid, jnp.broadcast_to(jnp.asarray(trace_rate, dtype), (grid.n_theta,)))
    gdot = rate_tensor(grid, z, 4 * jnp.asarray(f), 4 * h)
    solver = check_disk_solver(solver)
    if boundary == "natural":
        fun = lambda g_: _natural_jit(grid, g_, solver)[0]  # noqa: E731
    elif boundary == "disk":
        fun = lambda g_: _disk_jit(grid, g_, solver)[1]  # noqa: E731
    else:
        raise ValueError(f"`boundary` must be 'natural' or 'disk', got {boundary!r}")
    _, zdot = jax.jvp(fun, (g0,), (gdot.astype(dtype),))
    # diagnostics: residual of ∂̄_z ż = f in the z-frame
    a, b = z.wirtinger()
    J = jnp.abs(a) ** 2 - jnp.abs(b) ** 2
    Fx, Fxb = grid.d(zdot), grid.dbar(zdot)
    F_zb = (a * Fxb - b * Fx) / J
    scale = jnp.maximum(jnp.max(jnp.abs(f)), jnp.max(jnp.abs(jnp.asarray(trace_rate))))
    res = jnp.max(jnp.abs(F_zb - f)) / jnp.where(scale > 0, scale, 1.0)
    ok = jnp.all(jnp.isfinite(zdot)) & (res <= _tol(dtype))
    result = lx.RESULTS.where(ok, lx.RESULTS.successful, lx.RESULTS.singular)
    return BeltramiSolution(DiskMap(grid, zdot), result, jnp.asarray(3), res)


# ------------------------------------------------------------- Green's function
def _gl(n):
    x, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (x + 1), 0.5 * w


def _cauchy_area(grid: DiskGrid, F, a, n_rho=48, n_phi=96):
    """``∫∫_D F(η)/(η - a) dA(η)`` by polar coordinates centred at `a` (|a| ≤ 1).

    The kernel's singularity cancels against the polar area element, leaving a
    smooth integrand; spectral interpolation of `F` and Gauss–Legendre/trapezoid
    rules make the quadrature spectrally accurate.
    """
    a = complex(a)
    if abs(abs(a) - 1) < 1e-12:  # boundary point: directions into the disk only
        t, wt = _gl(n_phi)
        c = np.angle(-a)
        phi = c - np.pi / 2 + np.pi * t
        wphi = np.pi * wt
    else:
        phi = 2 * np.pi * np.arange(n_phi) / n_phi
        wphi = np.full(n_phi, 2 * np.pi / n_phi)
    e = np.exp(1j * phi)
    b = np.real(np.conj(a) * e)
    rmax = -b + np.sqrt(np.maximum(b**2 + 1 - abs(a) ** 2, 0.0))
    s, ws = _gl(n_rho)
    rho = rmax[:, None] * s[None, :]
    pts = a + rho * e[:, None]
    pts = np.where(np.abs(pts) > 1, pts / np.abs(pts), pts)
    vals = grid.interpolate(F, jnp.asarray(pts))
    integrand = vals * jnp.asarray((np.conj(e)[:, None]) * (rmax[:, None] * ws[None, :]) * wphi[:, None])
    return jnp.sum(integrand)


def greens_flow(grid: DiskGrid, nu: Complex[Array, "n_r n_theta"], points) -> Complex[Array, " m"]:
    """QC flow on the unit disk from the Green's function (paper eq. Greens_complex).

    ``ż(z) = -(1/π) ∫∫ ν(η) R(η, z) dA``, ``R(η, z) = z(z-1)/(η(η-1)(η-z))``, which is the
    paper's ``(2πi)⁻¹∫∫ dη dη̄ G ∂_tμ`` (``dη dη̄ = -2i dA``). The paper integrates over
    ``D`` only, which solves ``∂̄ż = ν`` but does not keep the disk a disk; the
    disk-preserving flow adds the reflected coefficient ``ν̃(η) = conj(ν(1/η̄)) η²/η̄²``
    on ``|η| > 1``. Mapping it back into ``D`` and splitting into partial fractions,

        -π ż = A_z[ν] - z A_1[ν] + (z-1) A_0[ν] + (z²-z) conj(A_0[ν])
               + z³ ∫∫ ν̄/(1 - z η̄) dA + z conj(A_1[ν]),

    with ``A_a[F] = ∫∫_D F/(η - a) dA`` evaluated by singularity-free polar
    quadrature around ``a``. The flow fixes 0 and 1 and is tangent to ``∂D``.
    `nu` is ``∂_t μ`` sampled on the grid (whose coordinates are ẑ); `points`
    a few interior target points (the cost is O(points × grid)).
    """
    nu = jnp.asarray(nu)
    pts = np.asarray(points).reshape(-1)
    A1 = _cauchy_area(grid, nu, 1.0)
    A0 = _cauchy_area(grid, nu, 0.0)
    out = []
    w = grid.weights
    xi = grid.xi
    for z in pts:
        Az = _cauchy_area(grid, nu, z)
        smooth = jnp.sum(w * jnp.conj(nu) / (1 - z * jnp.conj(xi)))
        tot = Az - z * A1 + (z - 1) * A0 + (z * z - z) * jnp.conj(A0) + z**3 * smooth + z * jnp.conj(A1)
        out.append(-tot / np.pi)
    return jnp.stack(out)
