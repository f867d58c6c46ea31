"""The rim conditions on the disk (the family is ``activesolid_jax._rims.conditions``;
docs/theory.md "The free rim"): each condition's data on a :class:`DiskGrid`.

On the rim nodes the force balance is replaced by the row
``c·(w - w_b)·p0 + (1 - c)·(P·N - t - f_cable) = 0``, ``N = e^{iθ}`` the Lagrangian outward
normal: ``Free`` (``t = 0``), ``Traction`` (a dead load), ``StressTraction`` (the follower load
``J σ̄ F⁻ᵀ N``), ``Clamped`` (``c = 1``) and ``Mixed`` (weights ``c(θ)``); ``f_cable`` is the
force of a rim cable (``Free``, ``Traction``).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .._rims.cable import make_cable
from .._core.geometry import det2, inv2
from .._rims.conditions import Clamped, Free, Mixed, RimData, StressTraction, Traction, register_rim
from .._core.validate import _fail, is_concrete
from ._grid import DiskGrid


def _boundary_field(grid: DiskGrid, value, name, trailing, dtype):
    """Rim data: a number (broadcast), one value per rim node, or a callable of the nodes'
    Lagrangian angle θ; complex values and ``(n_theta,)`` arrays are 2-vectors for `trailing` (2,)."""
    if callable(value):
        value = value(grid.theta)
    value = jnp.asarray(value)
    if trailing == (2,) and (jnp.iscomplexobj(value) or value.ndim == 1):  # complex positions / loads
        value = jnp.stack([value.real, value.imag], -1)
    value = jnp.broadcast_to(value, (grid.n_theta,) + trailing) if value.ndim < 1 + len(trailing) else value
    if value.shape != (grid.n_theta,) + trailing:
        raise ValueError(f"`{name}` must have shape {(grid.n_theta,) + trailing} (one value per boundary node), "
                         f"got {value.shape}")
    value = value.astype(dtype)
    return _fail(value, ~jnp.all(jnp.isfinite(value)), f"`{name}` contains NaN or infinite values")


def rim_cable(grid, rim, dtype, field=_boundary_field):
    """The rim cable of `rim` (its `line_tension` Γ and `bending` K per rim node, each checked
    finite and ``≥ 0``), or None when it has none; `field` reads one datum on the grid's rim."""
    def one(name, what):
        v = getattr(rim, name, None)
        if v is None or (not callable(v) and is_concrete(v) and np.all(np.asarray(v) == 0)):
            return None
        f = field(grid, v, name, (), dtype)
        return _fail(f, jnp.any(f < 0), f"`{name}` must be non-negative ({what}), got min {name} < 0")

    return make_cable(one("line_tension", "a cable pulls; Γ ≥ 0"),
                      one("bending", "a bending stiffness K ≥ 0 resists curvature"))


def _zero(grid, dtype):
    return jnp.zeros((grid.n_theta, 2), dtype)


@register_rim(DiskGrid, Free)
def _free(rim, grid, dtype):
    zero = _zero(grid, dtype)
    return RimData(np.zeros(grid.n_theta, bool), zero, lambda F: zero, None, rim_cable(grid, rim, dtype))


@register_rim(DiskGrid, Traction)
def _traction(rim, grid, dtype):
    t = _boundary_field(grid, rim.traction, "traction", (2,), dtype)
    return RimData(np.zeros(grid.n_theta, bool), _zero(grid, dtype), lambda F: t, None, rim_cable(grid, rim, dtype))


@register_rim(DiskGrid, StressTraction)
def _stress_traction(rim, grid, dtype):
    s = jnp.asarray(rim.stress, dtype)
    if s.shape != (2, 2):
        raise ValueError(f"`stress` must have shape (2, 2), got {s.shape}")
    s = _fail(s, jnp.abs(s[0, 1] - s[1, 0]) > 1e-12 * (1 + jnp.max(jnp.abs(s))), "`stress` must be symmetric")
    N = jnp.stack([jnp.cos(grid.theta), jnp.sin(grid.theta)], -1).astype(dtype)

    def t(F):
        J = det2(F)
        return J[:, None] * jnp.einsum("ab,kcb,kc->ka", s, inv2(F), N)  # J σ̄ F⁻ᵀ N

    return RimData(np.zeros(grid.n_theta, bool), _zero(grid, dtype), t)


def _check_no_offset(rim):
    if not (is_concrete(rim.offset) and np.all(np.asarray(rim.offset) == 0)):
        raise ValueError(f"{type(rim).__name__}: `offset` is the periodic part of a tube's ring; on the disk give the "
                         "rim's positions as `position` (complex per node, or a callable of θ)")


@register_rim(DiskGrid, Clamped)
def _clamped(rim, grid, dtype):
    _check_no_offset(rim)
    wb = _boundary_field(grid, rim.position, "position", (2,), dtype)
    zero = _zero(grid, dtype)
    return RimData(np.ones(grid.n_theta, bool), wb, lambda F: zero)


@register_rim(DiskGrid, Mixed)
def _mixed(rim, grid, dtype):
    _check_no_offset(rim)
    c = rim.clamped(np.asarray(grid.theta)) if callable(rim.clamped) else rim.clamped
    c = np.asarray(c)
    if c.shape != (grid.n_theta,):
        raise ValueError(f"`clamped` must be a mask or weights of shape ({grid.n_theta},), got {c.shape}")
    c = c.astype(float)
    if np.any(~np.isfinite(c)) or np.any(c < 0) or np.any(c > 1):
        raise ValueError("`clamped` weights must lie in [0, 1]")
    wb = _boundary_field(grid, rim.position, "position", (2,), dtype)
    t = _zero(grid, dtype) if rim.traction is None else _boundary_field(grid, rim.traction, "traction", (2,), dtype)
    return RimData(c, wb, lambda F: t)
