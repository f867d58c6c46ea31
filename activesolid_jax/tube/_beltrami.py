"""Isothermal coordinates on the tube (paper eq. beltrami_g on a periodic strip).

**The canonical isothermal tube.** A g-isothermal map ``z`` of the tube is conformal for
``g``; up to a similarity it maps the tube onto a *straight* periodic strip, rim 0 onto
``Im z = 0`` and rim 1 onto ``Im z = M |P|``, where ``P`` is the period (the image of one
turn) and ``M`` the tube's conformal modulus, its isothermal length over circumference (an
output of ``g``: an annulus's conformal invariant). We compute it in three linear steps:

1. ``V = Im z / (M |P|)`` is g-harmonic (harmonic functions are conformally invariant):
   ``∂_a(√det g g^{ab} ∂_b V) = 0`` with ``V = 0`` on rim 0 and ``V = 1`` on rim 1, a
   Dirichlet problem solved by GMRES preconditioned by the flat per-Fourier-mode solve.
2. ``U = Re z`` follows from the Beltrami equation ``∂̄z = μ ∂z``: given ``V``, ``∇U`` is
   algebraic (as for the disk's natural map, docs/theory.md §3.1). ``U = a ξ1 + h`` with
   ``h`` periodic: ``a`` is the mean of ``∂1 U`` and each Fourier mode of ``h`` is
   ``(∂1 U)_m / (i k_m)``; the mean over each ring comes from ``∂2 U``.
3. The scale and the gauge: ``z = s (U + i V) + t``. ``s`` makes the period the mean
   g-length of the two rims, ``|P| = ½ Σ_rims ∮ √g11 dξ1`` (so that ``z = ξ`` for the flat
   metric), ``t`` makes the periodic part's mean on rim 0 vanish, and ``P`` is real. Then
   ``M = 1 / (a C)``, ``C`` the Lagrangian circumference.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
from jax import lax

from .._errors import check_converged
from .._core.geometry import beltrami_coefficient, det2, inv2
from .._core.krylov import FloorGMRES
from .._core.solutions import BeltramiSolution
from .._core.tolerances import tolerance
from .._core.validate import check_metric
from ._grid import TubeGrid, TubeMap

#: default gross-failure threshold on the relative Beltrami residual (truncation included)
MAP_RESIDUAL_TOL = 1e-1


def _flat_dirichlet_blocks(grid: TubeGrid, dtype):
    """Inverses of the flat per-mode Dirichlet operators ``D² - k²`` (rim rows: identity),
    one ``(n_s, n_s)`` block per Fourier mode. Built inside the caller's jit from the small
    tables (``D²``, ``k``): as a baked-in constant, XLA spent most of a 128×512 compile
    constant-folding it."""
    t = grid._t
    n = grid.n_s
    k2 = jnp.asarray(t["k"] ** 2, dtype)
    M = jnp.asarray(t["Ds2"], dtype)[None] - k2[:, None, None] * jnp.eye(n, dtype=dtype)
    M = M.at[:, 0, :].set(0.0).at[:, -1, :].set(0.0).at[:, 0, 0].set(1.0).at[:, -1, -1].set(1.0)
    return jnp.linalg.inv(M)


def _apply_blocks(grid, blocks, f):
    fh = jnp.fft.fft(f, axis=1)  # (n_s, n_theta)
    out = jnp.einsum("mij,jm->im", blocks, fh.real) + 1j * jnp.einsum("mij,jm->im", blocks, fh.imag)
    return jnp.real(jnp.fft.ifft(out, axis=1))


def _laplace_beltrami_dirichlet(grid: TubeGrid, g, bc0, bc1):
    """``∂_a(√det g g^{ab} ∂_b V) = 0`` inside, ``V = bc0`` on rim 0 and ``bc1`` on rim 1.

    GMRES on the operator left-preconditioned by the flat per-mode Dirichlet solve (scaled
    by the mean of ``tr(√det g g⁻¹)/2``); the θ-Nyquist component, invisible to first
    derivatives, is carried by the identity (as on the disk)."""
    dtype = g.dtype
    A = jnp.sqrt(det2(g))[..., None, None] * inv2(g)

    def op(u):
        un = grid.nyquist(u)
        v = u - un
        flux = jnp.einsum("...ab,...b->...a", A, grid.gradient(v))
        out = grid.divergence(flux).at[0].set(v[0]).at[-1].set(v[-1])
        return out - grid.nyquist(out) + un

    b = jnp.zeros(grid.shape, dtype).at[0].set(bc0).at[-1].set(bc1)
    b = b - grid.nyquist(b)
    c = lax.stop_gradient(jnp.mean(0.5 * (A[..., 0, 0] + A[..., 1, 1])))
    row = jnp.full(grid.n_s, 1.0 / c, dtype).at[0].set(1.0).at[-1].set(1.0)[:, None]
    blocks = _flat_dirichlet_blocks(grid, dtype)

    def pre(v):
        return _apply_blocks(grid, blocks, v * row)

    rt = tolerance("disk_krylov_rtol", dtype)
    lin = FloorGMRES(rtol=rt, atol=rt, restart=40, max_steps=25, accept=tolerance("disk_integrate_accept", dtype))
    struct = jax.ShapeDtypeStruct(grid.shape, dtype)
    sol = lx.linear_solve(lx.FunctionLinearOperator(lambda u: pre(op(u)), struct), pre(b), lin, throw=False)
    return sol.value, sol.result, sol.stats["num_steps"]


def _real_part_from_imaginary(grid: TubeGrid, mu, V):
    """``∇U`` of the real part of ``z = U + iV`` with ``∂̄z = μ∂z`` (algebraic), and ``U``
    itself as ``a ξ1 + h`` (module docs, step 2): returns ``(a, h)``."""
    # (∂̄ - μ∂)(V - iU) = 0: with φ = -U real, ∂φ is algebraic (disk._mu_analytic_completion)
    Q = -grid.dbar(V) + mu * grid.d(V)
    q = -1j * Q
    dphi = (jnp.conj(q) + jnp.conj(mu) * q) / (1 - jnp.abs(mu) ** 2)  # ∂φ
    v1, v2 = -2 * jnp.real(dphi), 2 * jnp.imag(dphi)  # ∇U
    a = grid.mean(v1)
    t = grid._t
    fh = jnp.fft.fft(v1 - a, axis=1)
    k = jnp.asarray(t["k"])
    nyq = jnp.abs(jnp.asarray(t["m"])) == grid.n_theta // 2
    hh = jnp.where((k == 0) | nyq, 0.0, fh / jnp.where(k == 0, 1.0, 1j * k))
    h = jnp.real(jnp.fft.ifft(hh, axis=1))
    # the ring means: ∂2 h̄ = mean of v2 over each ring, with mean(h̄ on rim 0) fixed below
    v2bar = jnp.mean(v2, axis=1)
    Ds = jnp.asarray(t["Ds"], V.dtype)
    lhs = jnp.concatenate([Ds, jnp.eye(grid.n_s, dtype=V.dtype)[:1]], 0)  # ∂2 h̄ = v̄2, h̄(rim 0) = 0
    hbar = jnp.linalg.lstsq(lhs, jnp.concatenate([v2bar, jnp.zeros(1, V.dtype)]))[0]
    return a, h + hbar[:, None]


@eqx.filter_jit
def _tube_core(grid: TubeGrid, g):
    dtype = g.dtype
    mu = beltrami_coefficient(g)
    V, result, steps = _laplace_beltrami_dirichlet(grid, g, jnp.zeros((), dtype), jnp.ones((), dtype))
    a, h = _real_part_from_imaginary(grid, mu, V)
    C = grid.circumference
    rims = jnp.sqrt(g[jnp.array([0, -1]), :, 0, 0])
    L = jnp.mean(jnp.sum(rims, axis=1) * (C / grid.n_theta))  # mean g-length of the rims
    s = L / (a * C)
    periodic = s * (h - jnp.mean(h[0]) + 1j * V)
    zmap = TubeMap(grid, (s * a * C).astype(periodic.dtype), periodic)
    zz, zzb = zmap.wirtinger()
    res = jnp.max(jnp.abs(zzb - mu * zz)) / jnp.max(jnp.abs(zz))
    jz = jnp.abs(zz) ** 2 - jnp.abs(zzb) ** 2
    ok = (result == lx.RESULTS.successful) & jnp.all(jz > 0) & jnp.all(jnp.isfinite(periodic)) & (a > 0)
    return zmap, ok, res, steps


def tube_isothermal(grid: TubeGrid, g, *, throw: bool = True, residual_tol: float | None = None) -> BeltramiSolution:
    """The canonical g-isothermal map of the tube (module docs): a :class:`TubeMap` onto a
    straight periodic strip; its conformal modulus is ``grid.aspect_ratio(map.outline())``."""
    g = check_metric(grid, jnp.asarray(g), "g")
    tol = MAP_RESIDUAL_TOL if residual_tol is None else float(residual_tol)
    zmap, ok, res, steps = _tube_core(grid, g)
    ok = ok & (res <= tol)
    result = lx.RESULTS.where(ok, lx.RESULTS.successful, lx.RESULTS.singular)
    sol = BeltramiSolution(zmap, result, steps, res)
    if throw:
        msg = (f"isothermal_coordinates: the tube isothermal map failed (Beltrami residual above {tol:.0e}, a "
               "Krylov solve that did not converge, or a folded map); refine the grid or check that g is smooth")
        sol = check_converged(sol, ok, msg, lambda: f"residual={float(res):.3e}")
    return sol


def tube_beltrami_flow(grid: TubeGrid, z: TubeMap, f, *, throw: bool = True) -> BeltramiSolution:
    """The flow form on the tube (paper eq. beltrami_flow_Eulerian): a :class:`BeltramiSolution`
    whose map holds ``ż`` (its `period` is ``Ṗ``).

    `z` is a canonical isothermal map of the tube (:func:`tube_isothermal`; it is its own
    metric's isothermal map, ``g = Dzᵀ Dz``) and `f = m_zz/4` sampled at the nodes. ``ż`` is
    the tangent of the canonical map along ``ġ = Dzᵀ m Dz``, ``m = T(0, 4f)`` (one JVP of the
    three linear steps of the module docs): ``∂̄_z ż = f``, the rims stay straight
    (``Im ż`` constant on each), ``Ṗ`` real, and the mean g-length of the rims, the scale
    gauge, is kept (a trace rate only rescales the canonical map). ``Im Ṗ`` and the rate of
    the modulus are outputs, as the modulus is."""
    from .._core.domain import as_map
    from .._core.geometry import tensor_from_complex

    z = as_map(grid, z, "z")
    if not isinstance(z, TubeMap):
        raise TypeError(f"beltrami_flow: `z` on the tube must be a TubeMap, got {type(z).__name__}")
    f = jnp.asarray(f)
    grid.check_field(f, "f")
    Dz = z.jacobian()
    dtype = Dz.dtype
    g0 = jnp.swapaxes(Dz, -1, -2) @ Dz
    m = tensor_from_complex(jnp.zeros(grid.shape, dtype), 4 * f.astype(jnp.result_type(dtype, 1j)))
    gdot = jnp.swapaxes(Dz, -1, -2) @ m @ Dz
    _, zdot = jax.jvp(lambda g_: _tube_core(grid, g_)[0], (g0,), (gdot.astype(dtype),))
    a, b = z.wirtinger()
    J = jnp.abs(a) ** 2 - jnp.abs(b) ** 2
    Fx, Fxb = zdot.wirtinger()
    F_zb = (a * Fxb - b * Fx) / J
    scale = jnp.maximum(jnp.max(jnp.abs(f)), jnp.finfo(dtype).tiny)
    res = jnp.max(jnp.abs(F_zb - f)) / scale
    ok = jnp.all(jnp.isfinite(zdot.periodic)) & (res <= MAP_RESIDUAL_TOL)
    result = lx.RESULTS.where(ok, lx.RESULTS.successful, lx.RESULTS.singular)
    sol = BeltramiSolution(zdot, result, jnp.asarray(1), res)
    if throw:
        msg = ("beltrami_flow: the tube flow solve failed (residual of ∂̄_z ż = f above its tolerance, or non-finite "
               "values); refine the grid or check that z and f are smooth")
        sol = check_converged(sol, ok, msg, lambda: f"residual={float(res):.3e}")
    return sol


def _complex_from_gradient(grid: TubeGrid, d1, d2):
    """The map ``w = (P/C) ξ1 + h`` with ``∂1 w = d1``, ``∂2 w = d2`` (complex node values of
    an exact gradient): ``P/C`` the mean of `d1`, ``h``'s Fourier modes from `d1`, its ring
    means from `d2` (zero mean on rim 0)."""
    t = grid._t
    a = grid.mean(d1)
    fh = jnp.fft.fft(d1 - a, axis=1)
    k = jnp.asarray(t["k"])
    nyq = jnp.abs(jnp.asarray(t["m"])) == grid.n_theta // 2
    h = jnp.fft.ifft(jnp.where((k == 0) | nyq, 0.0, fh / jnp.where(k == 0, 1.0, 1j * k)), axis=1)
    dbar = jnp.mean(d2, axis=1)
    Ds = jnp.asarray(t["Ds"], jnp.real(d1).dtype)
    lhs = jnp.concatenate([Ds, jnp.eye(grid.n_s, dtype=Ds.dtype)[:1]], 0)
    hb = jnp.linalg.lstsq(lhs.astype(d1.dtype), jnp.concatenate([dbar, jnp.zeros(1, d1.dtype)]))[0]
    return TubeMap(grid, a * grid.circumference, h + hb[:, None])


@eqx.filter_jit
def tube_natural_start(grid: TubeGrid, g, z: TubeMap) -> TubeMap:
    """A g-isothermal map of the tube whose conformal factor is uniform along each rim (the
    tube's analogue of the disk's natural boundary conditions, docs/theory.md §3.5): the
    start of the free-rim force balance, whose rims are not straight.

    ``w = φ(z)`` with `z` the canonical map and ``φ' = e^F``, ``F`` holomorphic in ``z`` with
    ``Re F = log λ_z`` on the rims (``λ_z = (det g)^{1/4} / √det Dz``): ``Re F`` is g-harmonic
    (a Dirichlet solve), its conjugate algebraic (the Beltrami equation, as for ``Re z``). A
    multiple of ``V = Im z / (M|P|)`` is subtracted from ``Re F`` so that ``φ'`` is periodic (no
    net flux), which leaves the two rims' factors uniform but different."""
    mu = beltrami_coefficient(g)
    zz, zzb = z.wirtinger()
    Jz = jnp.abs(zz) ** 2 - jnp.abs(zzb) ** 2
    ll = 0.25 * jnp.log(det2(g)) - 0.5 * jnp.log(Jz)
    u, _, _ = _laplace_beltrami_dirichlet(grid, g, ll[0] - jnp.mean(ll[0]), ll[-1] - jnp.mean(ll[-1]))
    # V = Im z / (M|P|) is the canonical map's own height (0 on rim 0, 1 on rim 1): no second solve
    V = jnp.imag(z.periodic) / jnp.mean(jnp.imag(z.periodic[-1]))
    # iF = -v + i u: its real part from its imaginary part u, as Re z from Im z
    au, hu = _real_part_from_imaginary(grid, mu, u)
    aV, _ = _real_part_from_imaginary(grid, mu, V)
    beta = au / aV
    _, hu2 = _real_part_from_imaginary(grid, mu, u - beta * V)
    v = -hu2
    F = (u - beta * V) + 1j * v
    dphi = jnp.exp(F)
    d1 = dphi * (zz + zzb)  # ∂1 w = φ'(z) ∂1 z, ∂1 z = ∂z + ∂̄z
    d2 = dphi * 1j * (zz - zzb)  # ∂2 z = i (∂z - ∂̄z)
    w = _complex_from_gradient(grid, d1, d2)
    # rotate the period onto the real axis (the force balance's gauge)
    rot = jnp.conj(w.period) / jnp.abs(w.period)
    return TubeMap(grid, (w.period * rot).astype(w.period.dtype), (w.periodic * rot).astype(w.periodic.dtype))
