"""The energy-descent fallback of the disk's force balance (docs/theory.md §3.2): L-BFGS on the
quadrature energy in flat-Navier-preconditioned variables, for the rims whose load has a
potential, and the start of Newton's second attempt.
"""

from __future__ import annotations


import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .._errors import ConvergenceError  # noqa: F401
from ._modes import (gradient_energy_sqrt_inverse_apply)
from .._core.geometry import det2
from .._core.validate import is_concrete
from .._rims.conditions import AbstractRim, Clamped, Free, Mixed, StressTraction, Traction  # noqa: F401
from ._rims import _boundary_field  # noqa: F401  (registers the disk's rim resolvers)

from .._core.tolerances import tolerance
from ._cable_force import cable_energy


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
