"""Cell labels that sample a tension metric evenly: a triangular lattice laid out in the
metric's isothermal frame and pulled back to labels.

A lattice that is equilateral in the labels is sheared in the tension metric wherever ``g``
is anisotropic (its Beltrami coefficient ``μ``): the tension triangles are then obtuse and
the ATN equilibrium collapses the interfaces dual to their long edges (T1s are due; with
``|μ| = 0.3`` rotating across the tissue, 32 of 864 interfaces of a 288-cell lattice reach
zero length). The isothermal map ``z`` of ``g`` is conformal, so a lattice that is
equilateral in ``z`` is equilateral in ``g`` up to the conformal factor: its tension
triangles are near-equilateral everywhere. Its cells are not uniform in the labels; their
number per unit ξ-area is ``n_ξ ∝ det ∂z/∂ξ``, which :func:`lattice_density` returns for
the continuum solve of the same tissue.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ._tiling import triangular_lattice_labels


def isothermal_lattice_labels(embedding, nx: int, ny: int) -> tuple[np.ndarray, tuple[float, float]]:
    """Labels ``ξ_i`` of a triangular lattice of ``nx × ny`` cells (``ny`` even) that is
    regular in the torus map `embedding` (the isothermal reference of ``g``, module docs):
    ``z(ξ_i) = z(0) + u_i1 P1 + u_i2 P2`` with ``u`` the lattice of
    :func:`triangular_lattice_labels` in the unit square and ``P1, P2`` the map's periods.
    Near-equilateral when ``ny ≈ (2/√3) nx |P2|/|P1|``. Each label is found by Newton on the
    spectral interpolant of the map; returns ``(labels (nx·ny, 2), period (L, L))``."""
    from .._inference.labels import _invert_map

    L = float(embedding.grid.length)
    u, _ = triangular_lattice_labels(nx, ny, period=(1.0, 1.0))
    P1, P2 = embedding.periods
    z00 = embedding.interpolate(jnp.asarray(0j))
    target = z00 + jnp.asarray(u[:, 0]) * P1 + jnp.asarray(u[:, 1]) * P2
    guess = jnp.asarray(L * (u[:, 0] + 1j * u[:, 1]))
    xi, ok = jax.vmap(lambda t, g0: _invert_map(embedding, t, g0))(target, guess)
    if not bool(jnp.all(ok)):
        raise ValueError(f"isothermal_lattice_labels: {int(jnp.sum(~ok))} lattice points could not be pulled back "
                         "to labels (the map's Newton inversion failed); is `embedding` a torus map that folds?")
    lab = np.mod(np.stack([np.asarray(jnp.real(xi)), np.asarray(jnp.imag(xi))], -1), L)
    return lab, (L, L)


def lattice_density(embedding):
    """The cell density per unit ξ-area, in units of ``n0 = N / L²`` (N cells in the period
    ``L × L``), of :func:`isothermal_lattice_labels`: ``n_ξ = L² det(∂z/∂ξ) / det(P1, P2)``
    on the map's grid (mean 1)."""
    L = embedding.grid.length
    P1, P2 = embedding.periods
    return L * L * jnp.linalg.det(embedding.jacobian()) / jnp.abs(jnp.imag(jnp.conj(P1) * P2))
