"""Ready-made set-ups used by the demos, notebooks and tests."""

from __future__ import annotations

import jax.numpy as jnp

from .._core.domain import AbstractGrid
from .dynamics import ActiveSolid, rate_from_complex


def convergent_extension(grid: AbstractGrid, *, rate: float = 0.5, band_width: float = 0.6,
                         gamma_t1: float = 1.0, mechanics: bool = False):
    """Germband-like convergent extension of a disk tissue (paper Sect. "Topological rearrangement").

    A band ``|ξ2| ≲ band_width`` of cells steadily increases the tension of interfaces
    transverse to the body axis: ``m = r b(ξ) diag(1, -1)`` in the tissue's isothermal
    frame, ``b = exp(-(ξ2/band_width)²)``, i.e. ``m_zz = 2 r b``, with no change of the
    mean tension (trace-free, as for a myosin polarity that redistributes rather than adds
    tension). By the QC flow ``∂̄_z ż = m_zz/4`` the band extends along ξ1 and converges
    along ξ2 at strain rate ``r/2`` (aspect ratio ``∝ e^{rt}`` for a uniform band).

    With ``gamma_t1 > 0`` T1s relax the tension anisotropy, which then saturates near
    ``m_zz/(4 γ)``; without T1s it grows until tension triangles degenerate. By default
    ``mechanics=False``: the free tissue follows its reference (``w = z``, no external
    forces) and T1s are active ones, ``R = γ μ_{ζ|z}``; ``mechanics=True`` adds the force
    balance and passive T1s (tracked along the run, at 1.5–2 times the cost on the disk).

    Returns ``(g0, a0, model)``: isotropic, uniform initial metrics and the model.
    """
    xi = grid.xi
    band = jnp.exp(-((xi.imag / band_width) ** 2))
    m = rate_from_complex(2 * rate * band + 0j * xi.real, 0.0)
    g0 = jnp.broadcast_to(jnp.eye(2), grid.shape + (2, 2))
    return g0, g0, ActiveSolid(m=m, gamma_t1=gamma_t1, mechanics=mechanics)


def shape_aspect_ratio(curve) -> float:
    """Aspect ratio of a closed curve (complex points, counter-clockwise): ratio of the
    principal axes of the second moment of the enclosed area (1 for a circle, a/b for an ellipse)."""
    from .._design.losses import curve_aspect_ratio

    return float(curve_aspect_ratio(jnp.asarray(curve)))
