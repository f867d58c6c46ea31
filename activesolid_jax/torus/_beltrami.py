"""Spectral Beltrami solvers on the torus (paper eqs. beltrami_g and
beltrami_flow_Eulerian).

Both problems reduce to one linear equation for ``ω = ∂̄f`` (docs/theory.md §1):
a map ``f = a ξ + b ξ̄ + h`` with periodic ``h`` has ``∂̄f = b + ∂̄h`` and
``∂f = a + S(∂̄h)``, with ``S`` the Beurling transform (a unit-modulus Fourier
multiplier). The equation ``∂̄f - μ ∂f = r`` becomes

    (I - μ S₀) ω = r + a μ,        S₀ = S on non-zero modes, 0 on the mean,

whose mean is the affine coefficient ``b``. Since ``‖μ S₀‖ = ‖μ‖∞ < 1`` the
operator is a contraction perturbation of the identity.

**Preconditioning.** Writing ``μ = c + δ`` for a constant ``c``, the Fourier-diagonal
operator ``(I - c S₀)⁻¹`` is applied exactly and only ``δ`` is iterated on; the
contraction bound becomes ``‖μ - c‖∞ / (1 - |c|)``. ``c`` is chosen on the segment
``[0, mean μ]`` to minimise that bound, so the preconditioned iteration is never
worse than the plain Neumann series. Every iteration costs one forward and one
inverse FFT.

**Nested iteration.** Smooth coefficients are resolved on coarse grids, so the
solve first runs on grids 4× and 16× coarser (``μ`` and the right-hand side
truncated in Fourier space) and zero-pads each solution as the starting point of
the next finer level. The finest level is the same convergent iteration, so this
changes the cost, not the answer. At n = 256 and max|μ| = 0.6 it cuts the fine-grid
iterations from 31 to 12.

**Solvers.** :class:`Neumann` (preconditioned Richardson) and :class:`GMRES`
(restarted, left-preconditioned) both act on the same operator. The spectrum of
``μ S₀`` fills discs of radius ``|μ(ξ)|``, for which GMRES cannot beat the
Richardson polynomial by much: we measured (benchmarks/RESULTS.md) that Neumann
is the faster default; GMRES saves iterations only for ``‖μ‖∞ ≳ 0.9`` and is still
slower in time.

**Gradients.** The solve is wrapped in ``jax.lax.custom_linear_solve``: the
backward pass is one adjoint solve with the transposed operator ``I - S₀ μ``
(``S`` is even in ``k``, so ``S₀ᵀ = S₀``), never a trace of the iterations. Its
tolerance is ``adjoint_rtol``, by default ``max(rtol, 1e-10)``.
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
from jax import lax
from jaxtyping import Array, Complex, Float

from .._core.geometry import beltrami_coefficient
from .._core.domain import as_map
from ._grid import PeriodicGrid, PeriodicMap
from .._core.validate import check_beltrami, check_metric
from .._errors import ConvergenceError, check_converged  # noqa: F401  (re-exported)
from .._core.solutions import BeltramiSolution  # noqa: F401  (re-exported)
from .._core.tolerances import tolerance


class AbstractBeltramiSolver(eqx.Module):
    """Base class of the linear solvers for ``(I - μ S₀) ω = r``."""

    rtol: eqx.AbstractVar[float | None]
    max_steps: eqx.AbstractVar[int]
    adjoint_rtol: eqx.AbstractVar[float | None]

    def resolved_rtol(self, dtype) -> float:
        if self.rtol is not None:
            return self.rtol
        return tolerance("beltrami_rtol", dtype)

    def resolved_adjoint_rtol(self, dtype) -> float:
        """Tolerance of the transposed (adjoint) solve of the backward pass.

        Default ``max(rtol, 1e-10)``: the gradient's relative error follows the
        adjoint residual linearly, and 1e-10 is far below what finite differences or
        an optimiser can see, while saving about a third of the adjoint iterations.
        """
        if self.adjoint_rtol is not None:
            return self.adjoint_rtol
        return max(self.resolved_rtol(dtype), 1e-10)

    @abc.abstractmethod
    def iterate(self, P, K, bh, x_init, rtol, atol, bound):
        """Solve ``(I - P K) x = P bh`` from `x_init` (Fourier space): ``P`` the exact
        constant-coefficient inverse, ``K`` the residual coupling ``δ S₀`` (or its transpose),
        `bound` the proven contraction bound of ``P K``. Returns ``(x, steps)``."""


class Neumann(AbstractBeltramiSolver):
    """Preconditioned Neumann (Richardson) iteration ``ω ← P(r + δ S₀ ω)``.

    Stops when the a-posteriori error estimate ``‖Δω‖ q/(1-q)`` (``q`` the
    observed contraction, capped by the proven bound) falls below
    ``rtol · ‖ω‖``. `rtol=None` picks ``1e-13`` in float64 and ``2e-6`` in float32;
    `adjoint_rtol` is the backward-pass tolerance (see ``resolved_adjoint_rtol``).
    """

    rtol: float | None = None
    max_steps: int = 5000
    adjoint_rtol: float | None = None

    def iterate(self, P, K, bh, x_init, rtol, atol, bound):
        Pb = P * bh
        return _richardson(lambda x: Pb + P * K(x), x_init, rtol, atol, bound, self.max_steps)


class GMRES(AbstractBeltramiSolver):
    """Restarted GMRES (modified Gram–Schmidt Arnoldi) on the left-preconditioned operator.

    `max_steps` counts restarts; each restart does `restart` operator applications.
    """

    rtol: float | None = None
    max_steps: int = 400
    restart: int = 8
    adjoint_rtol: float | None = None

    def iterate(self, P, K, bh, x_init, rtol, atol, bound):
        return _gmres(lambda x: x - P * K(x), P * bh, x_init, rtol, atol, self.restart, self.max_steps)


def _preconditioner_constant(mu: Array) -> tuple[Array, Array]:
    """Pick ``c`` on ``[0, mean μ]`` minimising ``‖μ - c‖∞/(1-|c|)``; return ``(c, bound)``."""
    mbar = jnp.mean(mu)
    ts = jnp.linspace(0.0, 1.0, 17)
    cs = ts * mbar
    bounds = jax.vmap(lambda c: jnp.max(jnp.abs(mu - c)) / (1 - jnp.abs(c)))(cs)
    i = jnp.argmin(bounds)
    return cs[i], bounds[i]


def _norm(x):
    return jnp.sqrt(jnp.sum(jnp.abs(x) ** 2))


def _richardson(step, x_init, rtol, atol, bound, max_steps):
    """Iterate ``x ← P b + K x`` in Fourier space from `x_init`; ``step(x) = P b + K x``."""

    def cond(c):
        x, dx, q, k = c
        est = dx * q / (1 - q)
        return (est > rtol * _norm(x) + atol) & (k < max_steps)

    def body(c):
        x, dx_old, q, k = c
        xn = step(x)
        dx = _norm(xn - x)
        q_obs = jnp.where(dx_old > 0, dx / dx_old, bound)
        q_new = jnp.clip(jnp.where(k > 1, q_obs, bound), 0.0, jnp.minimum(bound, 0.999999))
        return xn, dx, q_new, k + 1

    x0 = step(x_init)
    init = (x0, _norm(x0 - x_init), jnp.minimum(bound, 0.999999), jnp.array(1))
    x, _, _, k = lax.while_loop(cond, body, init)
    return x, k


def _gmres(op, b, x_init, rtol, atol, restart, max_restarts):
    """Restarted GMRES for ``op(x) = b`` (complex, flattened internally)."""
    shape, dt = b.shape, b.dtype
    bf = b.reshape(-1)
    N = bf.size
    tol = rtol * _norm(bf) + atol

    def mv(v):
        return op(v.reshape(shape)).reshape(-1)

    def cycle(c):
        x, _, k = c
        r = bf - mv(x)
        beta = _norm(r)
        V = jnp.zeros((restart + 1, N), dt).at[0].set(r / jnp.where(beta > 0, beta, 1))
        H = jnp.zeros((restart + 1, restart), dt)

        def arnoldi(j, VH):
            V, H = VH
            w = mv(V[j])
            h = jnp.conj(V) @ w  # classical Gram-Schmidt, then one re-orthogonalisation
            h = jnp.where(jnp.arange(restart + 1) <= j, h, 0)
            w = w - V.T @ h
            h2 = jnp.where(jnp.arange(restart + 1) <= j, jnp.conj(V) @ w, 0)
            w = w - V.T @ h2
            h = h + h2
            hn = _norm(w)
            h = h.at[j + 1].set(hn)
            V = V.at[j + 1].set(w / jnp.where(hn > 0, hn, 1))
            return V, H.at[:, j].set(h)

        V, H = lax.fori_loop(0, restart, arnoldi, (V, H))
        e1 = jnp.zeros(restart + 1, dt).at[0].set(beta)
        y = jnp.linalg.lstsq(H, e1)[0]
        x = x + V[:restart].T @ y
        return x, _norm(bf - mv(x)), k + 1

    def cond(c):
        _, rn, k = c
        return (rn > tol) & (k < max_restarts)

    x, rn, k = lax.while_loop(cond, cycle, (x_init.reshape(-1), jnp.array(jnp.inf, bf.real.dtype), jnp.array(0)))
    return x.reshape(shape), k * restart


class _Operator(eqx.Module):
    """The operator ``ω ↦ (I - μ S₀) ω`` in physical space."""

    grid: PeriodicGrid
    mu: Array

    def apply(self, w):
        g = self.grid
        return w - self.mu * g.ifft(g.symbol_beurling() * g.fft(w))


def _level_sizes(n: int) -> list[int]:
    """Grid sizes of the nested iteration, finest first: divide by 4 while the result is ≥ 16."""
    sizes = [n]
    while sizes[-1] // 4 >= 16 and (sizes[-1] // 4) % 2 == 0:
        sizes.append(sizes[-1] // 4)
    return sizes


def _fourier_indices(m: int, n: int) -> np.ndarray:
    """Indices in an n-point FFT layout of the m-point modes, the m-point Nyquist mode excluded."""
    f = np.fft.fftfreq(m, d=1.0 / m).astype(int)
    f = f[np.abs(f) < m // 2]
    return f % n, f % m


def _restrict(xh, n: int, m: int):
    """Fourier truncation from n to m points (same function values at the coarse nodes)."""
    fi, ci = _fourier_indices(m, n)
    out = jnp.zeros((m, m), xh.dtype)
    return out.at[np.ix_(ci, ci)].set(xh[np.ix_(fi, fi)] * (m / n) ** 2)


def _prolong(xh, m: int, n: int):
    """Zero-padding from m to n points (spectral interpolation)."""
    fi, ci = _fourier_indices(m, n)
    out = jnp.zeros((n, n), xh.dtype)
    return out.at[np.ix_(fi, fi)].set(xh[np.ix_(ci, ci)] * (n / m) ** 2)


def _setup_levels(grid: PeriodicGrid, mu: Array):
    """Preconditioner constant and per-level coefficients, shared by the solve and its transpose."""
    mu = lax.stop_gradient(mu)
    c, _ = _preconditioner_constant(mu)
    n = grid.n
    delta_hat = grid.fft(mu - c)
    levels = []
    for m in _level_sizes(n):
        gm = PeriodicGrid(m, grid.length)
        delta = gm.ifft(_restrict(delta_hat, n, m)) if m != n else mu - c
        S = gm.symbol_beurling()
        bound = jnp.max(jnp.abs(delta)) / (1 - jnp.abs(c))
        levels.append((m, gm, delta, S, 1.0 / (1.0 - c * S), bound))
    return levels


def _make_solve(grid: PeriodicGrid, levels, solver: AbstractBeltramiSolver, transpose: bool):
    """Build ``solve(matvec, b)`` for ``lax.custom_linear_solve``.

    **Nested iteration.** The problem is first solved on grids 4×, 16×, … coarser
    (``μ`` and ``b`` truncated in Fourier space), and each coarse solution, zero-padded,
    starts the iteration on the next finer grid. A level whose truncated ``δ`` loses
    the contraction property (Gibbs overshoot) is skipped. The finest level is the
    unchanged convergent iteration, so this changes the cost, not the answer.
    """
    dtype = levels[0][2].dtype
    rtol = solver.resolved_adjoint_rtol(dtype) if transpose else solver.resolved_rtol(dtype)
    atol = 0.0
    n = grid.n
    sizes = [lev[0] for lev in levels]

    def solve_level(level, bh, x_init):
        m, gm, delta, S, P, bound = level
        if not transpose:
            def K(xh):  # δ S₀ ω, in Fourier space
                return gm.fft(delta * gm.ifft(S * xh))
        else:
            def K(xh):  # S₀ δ y, in Fourier space
                return S * gm.fft(delta * gm.ifft(xh))
        return solver.iterate(P, K, bh, x_init, rtol, atol, bound)

    def solve(matvec, b):
        bh = grid.fft(b)
        x = jnp.zeros((sizes[-1], sizes[-1]), bh.dtype)
        for i in range(len(levels) - 1, -1, -1):
            m = sizes[i]
            b_m = _restrict(bh, n, m) if m != n else bh
            if i < len(levels) - 1:
                x = _prolong(x, sizes[i + 1], m)
            if i > 0:
                # skip a coarse level that is not a contraction; its guess would not help
                x = lax.cond(
                    levels[i][5] < 0.99,
                    lambda b_m, x: solve_level(levels[i], b_m, x)[0],
                    lambda b_m, x: x,
                    b_m,
                    x,
                )
            else:
                x, steps = solve_level(levels[0], b_m, x)
        return grid.ifft(x), steps

    return solve


def _linear_solve(grid, mu, rhs, solver):
    op = _Operator(grid, mu)
    levels = _setup_levels(grid, mu)
    fwd = _make_solve(grid, levels, solver, transpose=False)
    bwd = _make_solve(grid, levels, solver, transpose=True)
    x, steps = lax.custom_linear_solve(
        op.apply, rhs, solve=fwd, transpose_solve=bwd, has_aux=True
    )
    return x, steps


def _tolerance(solver, dtype):
    return max(100 * solver.resolved_rtol(dtype), tolerance("beltrami_residual_floor", dtype))


@eqx.filter_jit
def _solve_core(grid, mu, r, solver, a):
    omega, steps = _linear_solve(grid, mu, r, solver)
    op = _Operator(grid, mu)
    res = lax.stop_gradient(_norm(op.apply(omega) - r) / jnp.maximum(_norm(r), jnp.finfo(mu.real.dtype).tiny))
    ok = jnp.isfinite(res) & (res <= _tolerance(solver, mu.dtype))
    result = lx.RESULTS.where(ok, lx.RESULTS.successful, lx.RESULTS.max_steps_reached)
    fmap = PeriodicMap(grid, jnp.asarray(a, omega.dtype), jnp.mean(omega), grid.inverse_dbar(omega))
    return fmap, ok, result, steps, res


def _finish(grid, mu, r, solver, a, throw, what) -> BeltramiSolution:
    fmap, ok, result, steps, res = _solve_core(grid, mu, r, solver, a)
    tol = _tolerance(solver, mu.dtype)
    if throw:
        msg = (
            f"{what}: the Beltrami solve did not converge (relative residual above {tol:.1e}); "
            "max|μ| may be too close to 1, or raise `solver.max_steps`"
        )
        fmap = check_converged(fmap, ok, msg, lambda: f"residual={float(res):.3e}, steps={int(steps)}")
    return BeltramiSolution(fmap, result, steps, res)


def solve_beltrami(
    grid: PeriodicGrid,
    mu: Complex[Array, "n n"],
    rhs: Complex[Array, "n n"] | None = None,
    *,
    a: complex = 0.0,
    solver: AbstractBeltramiSolver = Neumann(),
    throw: bool = True,
) -> BeltramiSolution:
    """Solve the (inhomogeneous) Beltrami equation ``∂̄f - μ ∂f = rhs`` on the torus.

    The solution is ``f = a ξ + b ξ̄ + h`` with the coefficient `a` of ξ fixed by the
    caller and ``mean(h) = 0``; ``b`` and ``h`` are computed. The homogeneous
    solutions are ``α z + β`` (``z`` the isothermal map), so this fixes the
    solution uniquely.

    **Arguments:**

    - `grid`: the :class:`PeriodicGrid`.
    - `mu`: complex Beltrami coefficient, ``max|μ| < 1``.
    - `rhs`: complex right-hand side (default zero).
    - `a`: coefficient of ξ in the solution.
    - `solver`: :class:`Neumann` (default) or :class:`GMRES`.
    - `throw`: raise :class:`ConvergenceError` (eager) or an ``EquinoxRuntimeError``
      (under ``jit``) if the solve does not converge; otherwise inspect ``result``.
    """
    mu = check_beltrami(grid, jnp.asarray(mu), "mu")
    if not jnp.iscomplexobj(mu):
        mu = mu.astype(jnp.result_type(mu, 1j))
    r = a * mu
    if rhs is not None:
        rhs = jnp.asarray(rhs, dtype=mu.dtype)
        grid.check_field(rhs, "rhs")
        r = r + rhs
    if not isinstance(solver, AbstractBeltramiSolver):
        raise TypeError(f"`solver` must be Neumann() or GMRES() on a PeriodicGrid, got {type(solver).__name__}"
                        " (KrylovCollocation/DenseCollocation are the DiskGrid backends)")
    return _finish(grid, mu, r, solver, complex(a), throw, "solve_beltrami")


def torus_isothermal(grid: PeriodicGrid, g: Float[Array, "n n 2 2"], *, solver=None,
                     throw: bool = True) -> BeltramiSolution:
    """The g-isothermal map ``z = ξ + b ξ̄ + h(ξ)`` on the torus (paper eq. beltrami_g): the
    Beltrami equation ``∂̄z = μ_g ∂z`` solved by :func:`solve_beltrami` with ``a = 1``."""
    solver = Neumann() if solver is None else solver
    g = check_metric(grid, jnp.asarray(g), "g")
    mu = beltrami_coefficient(g)
    return solve_beltrami(grid, mu, None, a=1.0, solver=solver, throw=throw)


def torus_beltrami_flow(grid: PeriodicGrid, z, f: Complex[Array, "n n"], *, solver=None,
                        throw: bool = True) -> BeltramiSolution:
    """The flow form ``∂̄_z ż = f`` on the torus (paper eq. beltrami_flow_Eulerian): in
    ξ-coordinates ``∂̄_ξ ż - μ ∂_ξ ż = f · conj(∂_ξ z) (1 - |μ|²)``, ``μ = μ_z``, the velocity
    with zero coefficient of ξ and zero-mean periodic part."""
    solver = Neumann() if solver is None else solver
    zz, zzb = as_map(grid, z, "z").wirtinger()
    mu = zzb / zz
    rhs = jnp.asarray(f) * jnp.conj(zz) * (1 - jnp.abs(mu) ** 2)
    return solve_beltrami(grid, mu, rhs, a=0.0, solver=solver, throw=throw)
