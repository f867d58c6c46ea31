"""Mechanical conditions on the tube's two rims (docs/theory.md, "The tube").

Each rim ``r`` (rim 0 at ``ξ2 = 0``, rim 1 at ``ξ2 = H``) carries one condition. On the rim
nodes the force balance is replaced by the row

    c (w - w_b) p0 + (1 - c) (P·N - t) = 0,

``N = ∓e2`` the outward Lagrangian normal, ``t`` a dead load per unit Lagrangian length
(units ``p0``), ``w_b`` the clamped positions and ``c ∈ [0, 1]`` the clamped weight per node.

**The period.** A map of the tube is ``w = (P/C) ξ1 + h`` with ``h`` periodic: ``P`` is the
physical circumference, real (the rotation gauge). A rim with any clamped node is held by a
ring: its clamped positions are ``w_b = (P_b/C) ξ1 + offset(ξ1)``, and the ring fixes the
period, ``P = P_b`` (both clamped rims must then give the same ``P_b``). Without a clamp the
period is an unknown, set by the condition that no hoop force is applied around the tube:
``∫ P_11 dξ = 0`` (the mean hoop force across a cut ``ξ1 = const`` vanishes).

**Translations.** Without a clamp, translations along the axis and around it are gauge
modes (fixed by ``mean h = 0``), and the rims' dead loads must have no net force:
``∮ t_0 + ∮ t_1 = 0`` (its ``e1`` part is the net torque about the axis).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .._rims.conditions import AbstractRim, Clamped, Free, Mixed, RimData, Traction, register_rim
from .._core.validate import _fail, is_concrete
from ._grid import TubeGrid

__all__ = ["AbstractRim", "Clamped", "Free", "Mixed", "Traction", "holds_ring", "resolve_rims"]


def _rim_field(grid, value, name, trailing, dtype):
    """Rim data: a scalar (broadcast), one value per rim node, or a callable of the nodes'
    Lagrangian arclength ``ξ1``; complex values are 2-vectors ``(e1, e2)``."""
    if callable(value):
        value = value(grid.xi[0].real)
    value = jnp.asarray(value)
    if trailing == (2,) and (jnp.iscomplexobj(value) or value.ndim <= 1):
        value = jnp.broadcast_to(value, (grid.n_theta,)) if value.ndim == 0 else value
        value = jnp.stack([jnp.real(value), jnp.imag(value)], -1)
    value = jnp.broadcast_to(value, (grid.n_theta,) + trailing) if value.ndim < 1 + len(trailing) else value
    if value.shape != (grid.n_theta,) + trailing:
        raise ValueError(f"`{name}` must have shape {(grid.n_theta,) + trailing} (one value per rim node), "
                         f"got {value.shape}")
    value = value.astype(dtype)
    return _fail(value, ~jnp.all(jnp.isfinite(value)), f"`{name}` contains NaN or infinite values")


def _period(value, name):
    if not (is_concrete(value) and np.ndim(value) == 0):
        raise TypeError(f"`{name}` must be a number (the ring's circumference), got {value!r}")
    p = float(value)
    if not (np.isfinite(p) and p > 0):
        raise ValueError(f"`{name}` must be positive and finite (the ring's physical circumference), got {p}")
    return p


def _zero(grid, dtype):
    return jnp.zeros((grid.n_theta, 2), dtype)


def _cable(rim, grid, dtype):
    from ..disk._rims import rim_cable

    return rim_cable(grid, rim, dtype, field=_rim_field)


@register_rim(TubeGrid, Free)
def _free(rim, grid, dtype):
    zero = _zero(grid, dtype)
    return RimData(np.zeros(grid.n_theta), zero, lambda F: zero, None, _cable(rim, grid, dtype))


@register_rim(TubeGrid, Traction)
def _traction(rim, grid, dtype):
    t = _rim_field(grid, rim.traction, "traction", (2,), dtype)
    return RimData(np.zeros(grid.n_theta), _zero(grid, dtype), lambda F: t, None, _cable(rim, grid, dtype))


@register_rim(TubeGrid, Clamped)
def _clamped(rim, grid, dtype):
    p = _period(rim.position, "position")
    zero = _zero(grid, dtype)
    return RimData(np.ones(grid.n_theta), _rim_field(grid, rim.offset, "offset", (2,), dtype), lambda F: zero, p)


@register_rim(TubeGrid, Mixed)
def _mixed(rim, grid, dtype):
    c = rim.clamped(np.asarray(grid.xi[0].real)) if callable(rim.clamped) else rim.clamped
    if not is_concrete(c):
        raise TypeError("`clamped` must be concrete weights (a numpy array or a callable of ξ1), not a traced value")
    c = np.asarray(c, float)
    if c.shape != (grid.n_theta,):
        raise ValueError(f"`clamped` must be weights of shape ({grid.n_theta},) (one per rim node), got {c.shape}")
    if np.any(~np.isfinite(c)) or np.any(c < 0) or np.any(c > 1):
        raise ValueError("`clamped` weights must lie in [0, 1]")
    t = _zero(grid, dtype) if rim.traction is None else _rim_field(grid, rim.traction, "traction", (2,), dtype)
    p = _period(rim.position, "position") if np.any(c > 0) else None
    return RimData(c, _rim_field(grid, rim.offset, "offset", (2,), dtype), lambda F: t, p)


def check_distinct_rings(grid, c, offset):
    """Both rims held by rings must be held at different axial positions (the force balance's
    ``Im offset``; the linear theory's offsets are displacements, where equal ones are fine):
    ``TubeOptions(Clamped(C))`` puts both rims on ``Im w = 0``, a tube of zero length, and the
    solve would fail after a minute with a generic error."""
    if not (np.any(c[0] > 0) and np.any(c[1] > 0) and is_concrete(offset)):
        return
    z0, z1 = (float(np.mean(np.asarray(offset[k])[np.asarray(c[k] > 0), 1])) for k in (0, 1))
    if abs(z1 - z0) <= 1e-12 * max(1.0, grid.length):
        raise ValueError(f"TubeOptions: both rims are held at the same axial position (Im offset = {z0:g} on both; "
                         "the tube would have zero length): give rim 1 its own `offset`, e.g. "
                         f"Clamped(C, 1j * {grid.length:g}) for the tube's Lagrangian length")


def holds_ring(rim: AbstractRim) -> bool:
    """Whether `rim` holds any node (a :class:`Mixed` with callable weights counts as held)."""
    return rim.holds()


def resolve_rims(grid, rims, dtype):
    """The two rims' data stacked: ``c (2, n_theta)`` numpy, ``offset, traction (2, n_theta, 2)``,
    the ring period (None when no rim is clamped) and the rims' cables (a pair of
    :class:`~activesolid_jax._rims.cable.RimCable` or None). Checks the periods agree and, without a
    clamp, that the dead loads have zero net force (module docs)."""
    parts = [r.resolve(grid, dtype) for r in rims]
    c = np.stack([p.weight for p in parts])
    offset = jnp.stack([p.position for p in parts])
    traction = jnp.stack([p.load(None) for p in parts])
    periods = [p.period for p in parts if p.period is not None]
    if len(periods) == 2 and abs(periods[0] - periods[1]) > 1e-12 * max(periods):
        raise ValueError(f"TubeOptions: both rims are clamped, to rings of different `period` ({periods[0]} and "
                         f"{periods[1]}); a tube has one circumference (the period is the same on every ring)")
    period = periods[0] if periods else None
    if period is None and is_concrete(traction):
        net = np.asarray(jnp.sum(traction, axis=(0, 1))) * grid.circumference / grid.n_theta
        total = float(np.sum(np.abs(np.asarray(traction)))) * grid.circumference / grid.n_theta
        if np.max(np.abs(net)) > 1e-10 * max(total, 1.0):
            raise ValueError(f"traction: with no rim clamped, the two rims' dead loads must have zero net force (the "
                             f"tube would accelerate), got ∮t0 + ∮t1 = ({net[0]:.3e}, {net[1]:.3e}) (around, along "
                             "the axis); balance the loads or clamp a rim")
    return c, offset, traction, period, tuple(p.cable for p in parts)
