"""The rim as a mechanical object: a marginal cable with line tension and bending stiffness
(docs/theory.md, "The free rim" and "The bending cable").

A rim carries the energy

    E_rim = ∮ (Γ + ½ K κ²) ds,

``s`` the physical arclength, ``κ`` the rim's curvature, ``Γ ≥ 0`` a line tension (a force,
units ``p0 × length``) and ``K ≥ 0`` a bending stiffness (units ``p0 × length³``), both
functions of the rim's Lagrangian coordinate (material points of the rim carry their own
cable). In a Lagrangian parametrisation ``z(θ)`` of the rim (θ the label angle on the disk,
the arclength ``ξ1`` around a tube), ``ds = |z'| dθ`` and ``κ = Im(conj(z') z'') / |z'|³``, so

    E_rim = ∮ (Γ |z'| + ½ K Im(conj(z') z'')² / |z'|⁵) dθ.

The rim condition is ``P·N = f`` with ``f = -δE_rim/δz`` per unit Lagrangian length. On the
collocation grid the force is minus the gradient of the trapezoidal energy divided by the
node weight: the discrete variation, spectrally accurate on a smooth rim and exactly the
force whose energy the descent fallback minimises. For ``K = 0`` it equals
``∂_θ(Γ t̂)`` (``t̂`` the unit tangent). On a circle of radius ``R`` with uniform ``Γ, K`` the
rim energy is ``2πΓR + πK/R``: bending acts as the line tension ``Γ - K/(2R²)`` (the Laplace
law ``σ^tot_nn = -(Γ - K/(2R²))/R``), which the closed-form tests check.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array, Complex, Float

#: the bending energy is evaluated on the rim interpolated spectrally onto this many times the
#: nodes: on the nodes themselves, the aliased products of its high derivatives give the
#: grid's self-paired mode m = n/2 + 1 of the disk a spurious negative stiffness (measured:
#: +808 K at n_θ = 16), which the equilibria then excite
BENDING_UPSAMPLE = 2


def _curvature_density(zp, zpp):
    """``½ κ² |z'|`` per unit parameter length (times K), written without a division by |z'|³
    twice: ``½ Im(conj(z') z'')² / |z'|⁵``."""
    s2 = jnp.real(zp) ** 2 + jnp.imag(zp) ** 2
    cross = jnp.imag(jnp.conj(zp) * zpp)
    return 0.5 * cross**2 / (s2**2 * jnp.sqrt(s2))


class RimCable(eqx.Module):
    """The resolved cable of one rim: `tension` ``Γ`` and `bending` ``K`` per rim node (None:
    absent). The domain supplies the rim's Lagrangian derivatives (module docstring)."""

    tension: Float[Array, " n"] | None
    bending: Float[Array, " n"] | None

    def density(self, zp: Complex[Array, " n"], zpp: Complex[Array, " n"]) -> Float[Array, " n"]:
        """The rim energy per unit Lagrangian length at each node, ``Γ|z'| + ½Kκ²|z'|``."""
        e = jnp.zeros(zp.shape, jnp.real(zp).dtype)
        if self.tension is not None:
            e = e + self.tension * jnp.abs(zp)
        if self.bending is not None:
            e = e + self.bending * _curvature_density(zp, zpp)
        return e

    def mean_tension(self):
        return 0.0 if self.tension is None else jax.lax.stop_gradient(jnp.mean(self.tension))

    def mean_bending(self):
        return 0.0 if self.bending is None else jax.lax.stop_gradient(jnp.mean(self.bending))

    def max_bending(self):
        return 0.0 if self.bending is None else jnp.max(self.bending)


def make_cable(tension, bending) -> RimCable | None:
    """A :class:`RimCable` from resolved per-node arrays (None: absent); None when both are."""
    if tension is None and bending is None:
        return None
    return RimCable(tension, bending)


def periodic_rim_energy(cable: RimCable, z, length: float, slope=0.0):
    """``∮ (Γ + ½Kκ²) ds`` of the rim ``w(x) = slope·x + z(x)``, ``x ∈ [0, length)`` the rim's
    Lagrangian coordinate and `z` the complex samples of its periodic part at the ``n`` nodes
    ``x_k = k·length/n`` (the disk: ``slope = 0``, ``length = 2π``; a tube's rim: ``slope = P/C``).
    The line tension by the trapezoidal rule on the nodes; the bending on the trigonometric
    interpolant (its Nyquist mode dropped, as the grids' derivatives drop it) upsampled
    :data:`BENDING_UPSAMPLE` × (``K`` interpolated likewise)."""
    n = z.shape[0]
    k = np.fft.fftfreq(n, 1.0 / n)
    keep = np.abs(k) != n // 2
    ik = jnp.asarray(np.where(keep, 1j * k * (2 * np.pi / length), 0.0))
    zh = jnp.fft.fft(z)
    e = jnp.zeros((), jnp.real(zh).dtype)
    if cable.tension is not None:
        zp = slope + jnp.fft.ifft(ik * zh)
        e = e + (length / n) * jnp.sum(cable.tension * jnp.abs(zp))
    if cable.bending is not None:
        nf = BENDING_UPSAMPLE * n
        idx = np.where(k >= 0, k, k + nf).astype(int)[keep]

        def fine(coef):  # the interpolant's samples on the fine nodes from its n Fourier coefficients
            return jnp.fft.ifft(jnp.zeros(nf, coef.dtype).at[idx].set(coef[keep]), n=nf) * (nf / n)

        zp, zpp = slope + fine(ik * zh), fine(ik * ik * zh)
        Kf = jnp.real(fine(jnp.fft.fft(cable.bending.astype(zh.dtype))))
        e = e + (length / nf) * jnp.sum(Kf * _curvature_density(zp, zpp))
    return e


#: the bending continuation: the first stiffness as a fraction of the target, the largest
#: ratio between steps, and the most solves it may take
BENDING_LADDER = (1 / 256, 4.0, 16)


def bending_ladder(solve, solve_bare=None):
    """Follow an equilibrium in the bending stiffness, ``K → sK`` from ``s = 1/256`` to 1
    (docs/theory.md "The bending cable"): ``solve(s, start) -> (result, ok, next_start)``
    solves with the stiffness scaled by ``s`` from `start` (None: the domain's own start).
    The ratio between steps is 4, and after a failed step its square root (at least 1.1).
    Returns ``(result, True)`` at ``s = 1``, or ``(None, False)`` when the ladder does not
    get there within :data:`BENDING_LADDER`'s budget. Eager only (each step is a concrete
    solve, on the caller's compiled core: K is data). When the first step fails from the
    domain's start, ``solve_bare() -> (result, ok, next_start)`` (the domain's whole bare
    pipeline, energy descent included, at ``K = 0``) gives the ladder its first rung."""
    first, ratio, budget = BENDING_LADDER
    done, start, s = 0.0, None, first
    for _ in range(budget):
        res, ok, nxt = solve(s, start)
        if ok:
            done, start = s, nxt
            if s >= 1.0:
                return res, True
            s = min(1.0, s * ratio)
        else:
            if start is None:
                if solve_bare is None:
                    break
                _, ok0, nxt0 = solve_bare()
                solve_bare = None
                if not ok0:
                    break  # not even the bare rim
                start = nxt0
                continue  # the first stiffness again, from the bare equilibrium
            ratio = max(ratio**0.5, 1.1)
            s = min(1.0, done * ratio) if done > 0 else s / 16  # from the bare rim: a smaller first rung
    return None, False


def traced_bending_ladder(solve, start):
    """:func:`bending_ladder` as one traced loop (``lax.while_loop``), for callers under
    ``jit``/``grad``/``vmap``: ``solve(s, start) -> (start', ok, steps)`` is a pure function
    (its inputs under ``stop_gradient``) that solves with the stiffness scaled by `s` (a traced
    scalar) from `start`. The same rungs as the eager ladder: ``s`` from
    :data:`BENDING_LADDER`'s first fraction up by its ratio, the ratio's square root after a
    failed rung (at least 1.1); when the first rung fails from `start` (not an equilibrium), the
    bare rim ``s = 0`` is solved first and the ladder restarts from it. Returns ``(start', reached,
    steps)``: the last converged iterate, whether it is at ``s = 1``, and the Newton steps of all
    rungs. The caller's own final (differentiable) solve at ``s = 1`` starts from it."""
    first, ratio0, budget = BENDING_LADDER
    dtype = jnp.result_type(float)

    def cond(st):
        k, s_done, _, _, _, _, _, failed, _ = st
        return (k < budget) & (s_done < 1.0) & ~failed

    def body(st):
        k, s_done, s_try, ratio, y, bare_mode, bare_tried, failed, steps = st
        y_new, ok, n = solve(jnp.where(bare_mode, 0.0, s_try), y)
        y = jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), y_new, y)
        have = s_done >= 0.0
        # success: the bare rung gives the first start; a rung s advances by the ratio
        s_done_ok = jnp.where(bare_mode, 0.0, s_try)
        s_try_ok = jnp.where(bare_mode, s_try, jnp.minimum(1.0, s_try * ratio))
        # failure: from a converged start, a smaller step; from the domain's start, the bare rim once
        ratio_f = jnp.where(have, jnp.maximum(jnp.sqrt(ratio), 1.1), ratio)
        s_try_f = jnp.where(s_done > 0.0, jnp.minimum(1.0, s_done * ratio_f), s_try / 16.0)
        return (k + 1,
                jnp.where(ok, s_done_ok, s_done),
                jnp.where(ok, s_try_ok, jnp.where(have, s_try_f, s_try)),
                jnp.where(ok, ratio, ratio_f),
                y,
                jnp.where(ok, False, ~have & ~bare_tried),
                bare_tried | (~ok & ~have),
                failed | (~ok & ~have & bare_tried),
                steps + jnp.asarray(n, steps.dtype))

    st0 = (jnp.asarray(0), jnp.asarray(-1.0, dtype), jnp.asarray(first, dtype), jnp.asarray(ratio0, dtype), start,
           jnp.asarray(False), jnp.asarray(False), jnp.asarray(False), jnp.zeros((), jnp.int32))
    st = lax.while_loop(cond, body, st0)
    return st[4], st[1] >= 1.0, st[8]


def scale_bending(cable, scale):
    """`cable` with its bending stiffness multiplied by `scale` (None stays None)."""
    if cable is None or cable.bending is None:
        return cable
    return RimCable(cable.tension, cable.bending * scale)
