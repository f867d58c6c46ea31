"""One family of rim conditions for every domain with rims: the disk's rim and the tube's two
rims (docs/theory.md "The free rim", "The bending cable" and "The tube").

Each condition is one final class here. What a condition means on a domain lives in that
domain's folder: ``disk/_rims.py`` and ``tube/_rims.py`` each register a resolver per class
(:func:`register_rim`), and :meth:`AbstractRim.resolve` returns a :class:`RimData`. The solvers
read a condition's capabilities from class attributes, as diffrax solvers declare theirs, never
from its class:

- `clamps`: the condition holds (part of) the rim in place (positions, a ring);
- `loaded`: it applies tractions (the diagnosis then says "loaded rim");
- `follower`: its load follows the current rim (a Cauchy stress, by Nanson's formula);
- `energy`: the kind of potential its load derives from, for the energy-descent fallback:
  "dead" (a dead load, zero for a free rim), "clamped", "follower" (an isotropic Cauchy
  stress), or "" (none: a blended clamp);
- `frees_area`: the tissue's total area is free (no clamp), so the total bulk modulus
  ``(B - ½) p0`` must be positive.

A rim cable, ``∮ (Γ + ½Kκ²) ds``, rides on the free and loaded conditions (`line_tension` Γ and
`bending` K): it is part of the rim's energy, not a separate condition.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, ClassVar

import equinox as eqx
import numpy as np

_RESOLVERS: dict = {}


def register_rim(grid_type: type, rim_type: type):
    """Register ``fn(rim, grid, dtype) -> RimData``, the meaning of `rim_type` on grids of
    `grid_type` (a decorator, used by each domain's ``_rims.py``)."""
    def deco(fn):
        _RESOLVERS[(grid_type, rim_type)] = fn
        return fn
    return deco


@dataclasses.dataclass(frozen=True)
class RimData:
    """A rim condition resolved on a grid (:meth:`AbstractRim.resolve`).

    - `weight`: the clamped weight per rim node ``(n,)`` in ``[0, 1]`` (numpy; 0 free, 1 held);
    - `position`: the held positions ``(n, 2)`` (the disk), or their periodic part (the tube);
    - `load`: ``F_b ↦`` the nominal traction per unit Lagrangian length ``(n, 2)`` (a dead load
      ignores ``F_b``; `None` may be passed for it);
    - `period`: the tube's ring circumference when a node is held (None otherwise, and on the disk);
    - `cable`: the rim cable (:class:`~activesolid_jax._rims.cable.RimCable`), or None.
    """

    weight: np.ndarray
    position: object
    load: Callable
    period: float | None = None
    cable: object = None


class AbstractRim(eqx.Module):
    """A mechanical condition on a rim (module docstring). Subclasses are final."""

    clamps: ClassVar[bool] = False
    loaded: ClassVar[bool] = False
    follower: ClassVar[bool] = False
    energy: ClassVar[str] = "dead"
    frees_area: ClassVar[bool] = True

    def resolve(self, grid, dtype) -> RimData:
        """This condition's data on `grid`, by the resolver its domain registered."""
        for cls in type(grid).__mro__:
            fn = _RESOLVERS.get((cls, type(self)))
            if fn is not None:
                return fn(self, grid, dtype)
        have = sorted({r.__name__ for (g, r) in _RESOLVERS if isinstance(grid, g)})
        raise TypeError(f"the rim condition {type(self).__name__} is not available on a {type(grid).__name__} "
                        f"(its rims take {', '.join(have)})")

    def descent_kind(self) -> str:
        """The energy-descent kind of this condition's data (`energy`, refined by the data)."""
        return self.energy

    def holds(self) -> bool:
        """Whether any rim node is held (concrete data; a callable weight counts as held)."""
        return self.clamps


class Free(AbstractRim):
    """A traction-free rim, ``σ^tot·n = 0`` (the default), optionally with a rim cable: a line
    tension `line_tension` ``Γ ≥ 0`` (a force, units ``p0 × length``; the supracellular
    actomyosin cable of tissue margins and wound edges) and a bending stiffness `bending`
    ``K ≥ 0`` (units ``p0 × length³``). The rim energy is ``∮ (Γ + ½Kκ²) ds`` (``κ`` the rim's
    curvature; docs/theory.md "The bending cable"), and the rim condition
    ``P·N = -δE_rim/δw``: on a circle the Laplace law ``σ^tot_nn = -(Γ - K/(2R²))/R``. Each is a
    number, one value per rim node, or a callable of the nodes' Lagrangian coordinate (θ on
    the disk, ``ξ1`` on a tube). A line tension penalises length; bending penalises curvature,
    which holds a rim under hoop compression from creasing (a crease tip is a cusp, whose
    ``∮ κ² ds`` diverges)."""

    line_tension: object = 0.0
    bending: object = 0.0


class Traction(AbstractRim):
    """A dead load ``t``: force per unit Lagrangian length on each rim node (units ``p0``): an
    array ``(n, 2)`` (Cartesian) or complex ``(n,)``, a number (uniform; the tube), or a
    callable of the nodes' Lagrangian coordinate. Without a clamp the loads must have zero
    net force (and, on the disk, torque), checked before the solve. `line_tension` and
    `bending`: a rim cable as in :class:`Free`."""

    traction: object
    line_tension: object = 0.0
    bending: object = 0.0

    loaded: ClassVar[bool] = True


class StressTraction(AbstractRim):
    """The follower load ``σ̄·n`` of a uniform symmetric Cauchy stress `stress` (2×2, units
    ``p0``) on the current rim (the disk); the exact solution for a uniform ``g`` is a
    homogeneous deformation."""

    stress: object

    loaded: ClassVar[bool] = True
    follower: ClassVar[bool] = True
    energy: ClassVar[str] = "follower"

    def descent_kind(self) -> str:
        """A potential only for an isotropic, concrete σ̄ = s I (``s ∫ J``)."""
        from .._core.validate import is_concrete

        if not is_concrete(self.stress):
            return ""
        s = np.asarray(self.stress, float)
        return "follower" if s.shape == (2, 2) and s[0, 1] == 0 and s[1, 0] == 0 and s[0, 0] == s[1, 1] else ""


class Clamped(AbstractRim):
    """A held rim. On the disk `position` is the rim's prescribed positions ``w_b`` (complex
    ``(n_theta,)`` or a callable of θ). On a tube the rim is held by a ring: `position` is the
    ring's physical circumference (a positive number) and `offset` the periodic part of the
    held positions, ``w = (position/C) ξ1 + offset(ξ1)`` (a complex number, one per rim node or
    a callable of ``ξ1``; default 0, the line ``Im w = 0``): ``Clamped(C)`` on rim 0 with
    ``Clamped(C, 1j * L)`` on rim 1 holds the tube at length ``L`` between two rings of its
    own circumference."""

    position: object
    offset: object = 0.0

    clamps: ClassVar[bool] = True
    loaded: ClassVar[bool] = True
    energy: ClassVar[str] = "clamped"
    frees_area: ClassVar[bool] = False


class Mixed(AbstractRim):
    """Held with weight `clamped` per rim node (a boolean mask, or weights ``c ∈ [0, 1]``: an
    array or a callable of the Lagrangian coordinate), a dead load `traction` (default zero)
    elsewhere: the rim row ``c (w - w_b) p0 + (1 - c)(P·N - t) = 0`` (an elastic-foundation
    blend; a sharp mask is the classical mixed problem, whose stresses are singular where
    clamped meets free). `position` and `offset` as in :class:`Clamped`."""

    clamped: object
    position: object
    traction: object = None
    offset: object = 0.0

    clamps: ClassVar[bool] = True
    loaded: ClassVar[bool] = True
    energy: ClassVar[str] = ""
    frees_area: ClassVar[bool] = False

    def holds(self) -> bool:
        return callable(self.clamped) or bool(np.any(np.asarray(self.clamped) > 0))
