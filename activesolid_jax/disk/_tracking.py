"""The force balance carried along a run (docs/theory.md §3.3): the tangent of the disk's force
balance in time, one preconditioned GMRES solve per evaluation with a Baumgarte pull back onto
the root, and the fields of a tracked state.
"""

from __future__ import annotations


import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
from jax import lax

from .._errors import ConvergenceError  # noqa: F401
from ._modes import (_vec, FloorGMRES)
from .._core.geometry import det2
from .._core.stress import (first_piola, resolve_eos,
                      stress_from_jacobian)
from .._rims.conditions import AbstractRim, Clamped, Free, Mixed, StressTraction, Traction  # noqa: F401
from ._rims import _boundary_field  # noqa: F401  (registers the disk's rim resolvers)

from .._core.tolerances import tolerance
from ._cable_force import cable_force
from ._equilibrium import _collocation_residual, _load, _mean_clamp, _preconditioner, _resolve_boundary, boundary_at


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


def _tracking_rate(grid, at, along, *, material, boundary, relax, pre, t=None):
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
    `at` is ``(g, density, y)``, `along` the rates ``(ġ, ṅ)``, `material` the linear
    :class:`Material` of the run. Returns ``(ẏ, ok)``.
    """
    (g, density, y), (dg, ddensity) = at, along
    dtype = g.dtype
    p0 = jnp.asarray(material.p0, dtype)
    eos = resolve_eos(None, material.bulk_modulus, p0)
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
        res, gauge, _, _ = _collocation_residual(grid, lambda F: first_piola(F, g_, d_, eos, p0), (w, lam),
                                                 (mask, wb_, lambda F: _load(grid, follower, tp_, F), cfn), free, p0)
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
            grid, lambda dF: jnp.einsum("...abcd,...cd->...ab", C, dF), (dw, dlam),
            (mask, zero_b, lambda dF: jnp.einsum("...acd,...cd->...a", Ct, dF), dcable), free, p0)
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
