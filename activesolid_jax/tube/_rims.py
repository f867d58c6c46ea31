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

import abc

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._validate import _fail, is_concrete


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


class AbstractRim(eqx.Module):
    """A mechanical condition on one rim of the tube (module docs)."""

    @abc.abstractmethod
    def resolve(self, grid, dtype):
        """Return ``(c, offset, traction, period)``: the clamped weights ``(n_theta,)`` (numpy),
        the clamped positions' periodic part and the dead load ``(n_theta, 2)``, and the
        ring's period (None when no node is clamped)."""


class Free(AbstractRim):
    """A traction-free rim, ``P·N = 0`` (the default)."""

    def resolve(self, grid, dtype):
        zero = jnp.zeros((grid.n_theta, 2), dtype)
        return np.zeros(grid.n_theta), zero, zero, None


class Traction(AbstractRim):
    """A dead load ``t(ξ1)`` on the rim, force per unit Lagrangian length (units ``p0``):
    a number or complex number (uniform; ``1j`` pulls along ``+e2``), one value per rim
    node (complex ``(n_theta,)`` or real ``(n_theta, 2)``), or a callable of ``ξ1``. Without a
    clamp the two rims' loads must have zero net force (module docs)."""

    traction: object

    def resolve(self, grid, dtype):
        zero = jnp.zeros((grid.n_theta, 2), dtype)
        return np.zeros(grid.n_theta), zero, _rim_field(grid, self.traction, "traction", (2,), dtype), None


class Clamped(AbstractRim):
    """A rim held by a ring: ``w = (period/C) ξ1 + offset(ξ1)`` on the rim nodes.

    `period` is the ring's physical circumference (a positive number); `offset` the periodic
    part, a complex number (default 0: rim 0 on the line ``Im w = 0``), one complex value per
    rim node or a callable of ``ξ1``. ``Clamped(C, 1j * L)`` on rim 1 with ``Clamped(C)`` on
    rim 0 holds the tube at length ``L`` between two rings of its own circumference."""

    period: float
    offset: object = 0.0

    def resolve(self, grid, dtype):
        p = _period(self.period, "period")
        return np.ones(grid.n_theta), _rim_field(grid, self.offset, "offset", (2,), dtype), \
            jnp.zeros((grid.n_theta, 2), dtype), p


class Mixed(AbstractRim):
    """Clamped to a ring (``period``, ``offset`` as in :class:`Clamped`) with weight
    ``c(ξ1) ∈ [0, 1]`` per rim node, a dead load `traction` (default zero) elsewhere: the
    row ``c (w - w_b) p0 + (1 - c)(P·N - t)`` (an elastic-foundation blend; a sharp 0/1 mask
    is the classical mixed problem, with stresses singular where clamped meets free).
    `clamped` is an array ``(n_theta,)`` of weights or a callable of ``ξ1``."""

    clamped: object
    period: float
    offset: object = 0.0
    traction: object = None

    def resolve(self, grid, dtype):
        c = self.clamped(np.asarray(grid.xi[0].real)) if callable(self.clamped) else self.clamped
        if not is_concrete(c):
            raise TypeError("`clamped` must be concrete weights (a numpy array or a callable of ξ1), not a traced value")
        c = np.asarray(c, float)
        if c.shape != (grid.n_theta,):
            raise ValueError(f"`clamped` must be weights of shape ({grid.n_theta},) (one per rim node), got {c.shape}")
        if np.any(~np.isfinite(c)) or np.any(c < 0) or np.any(c > 1):
            raise ValueError("`clamped` weights must lie in [0, 1]")
        t = (jnp.zeros((grid.n_theta, 2), dtype) if self.traction is None
             else _rim_field(grid, self.traction, "traction", (2,), dtype))
        p = _period(self.period, "period") if np.any(c > 0) else None
        return c, _rim_field(grid, self.offset, "offset", (2,), dtype), t, p


def holds_ring(rim: AbstractRim) -> bool:
    """Whether `rim` clamps any node (a :class:`Mixed` with callable weights counts as clamped)."""
    if isinstance(rim, Clamped):
        return True
    if isinstance(rim, Mixed):
        return callable(rim.clamped) or bool(np.any(np.asarray(rim.clamped) > 0))
    return False


def resolve_rims(grid, rims, dtype):
    """The two rims' data stacked: ``c (2, n_theta)`` numpy, ``offset, traction (2, n_theta, 2)``,
    and the ring period (None when no rim is clamped). Checks the periods agree and, without a
    clamp, that the dead loads have zero net force (module docs)."""
    parts = [r.resolve(grid, dtype) for r in rims]
    c = np.stack([p[0] for p in parts])
    offset = jnp.stack([p[1] for p in parts])
    traction = jnp.stack([p[2] for p in parts])
    periods = [p[3] for p in parts if p[3] is not None]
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
    return c, offset, traction, period
