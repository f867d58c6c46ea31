"""The rim cable's mechanics on the disk (docs/theory.md "The bending cable"): its force -δE_rim/δw
as the discrete variation of the rim energy, the energy itself, its linearisation per Fourier
mode (for the Navier preconditioner), and the roundoff floor a bending cable raises.
"""

from __future__ import annotations


import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._errors import ConvergenceError  # noqa: F401
from ._modes import (_vec)
from .._core.validate import is_concrete
from .._rims.cable import RimCable, bending_ladder, periodic_rim_energy, scale_bending
from .._rims.conditions import AbstractRim, Clamped, Free, Mixed, StressTraction, Traction  # noqa: F401
from ._rims import _boundary_field  # noqa: F401  (registers the disk's rim resolvers)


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
