"""Coarse-graining a cell tiling to the continuum fields: the tension metric ``g``, the
adjacency metric ``a`` and the cell density ``n_ξ`` (paper, "Tension metric and macroscopic
stress tensor" and "Continuum representation of microscale topology").

Per cell, the metric is the least-squares fit of ``d_ijᵀ g d_ij = (τ_ij/p0)²`` over the cell's
interfaces (``d_ij = ξ_j - ξ_i`` in labels): exact for a uniform metric, second order in
the cell spacing for a smooth one (the midpoint errors of opposite interfaces cancel). The
adjacency metric is the same fit with unit edge lengths, ``d_ijᵀ a d_ij = 1`` (the
triangulation whose edges all have length one). The cell density per unit ξ-area is one
over the label area that each cell owns (a third of each tension triangle it belongs to).
:func:`coarse_grain` then fits a truncated Fourier series to the per-cell values and
evaluates it on a :class:`PeriodicGrid`.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._tiling import Tiling


def _edge_features(tiling: Tiling):
    d = tiling.label_edge_vectors()
    return jnp.stack([d[:, 0] ** 2, 2 * d[:, 0] * d[:, 1], d[:, 1] ** 2], -1)  # (E, 3)


def _per_cell_fit(tiling: Tiling, target: Float[Array, " E"]) -> Float[Array, "C 2 2"]:
    phi = _edge_features(tiling)
    C = tiling.n_cells
    A = jnp.einsum("ea,eb->eab", phi, phi)
    b = phi * target[:, None]
    Ai = jax.ops.segment_sum(A, tiling.edge_cells[:, 0], C) + jax.ops.segment_sum(A, tiling.edge_cells[:, 1], C)
    bi = jax.ops.segment_sum(b, tiling.edge_cells[:, 0], C) + jax.ops.segment_sum(b, tiling.edge_cells[:, 1], C)
    x = jnp.linalg.solve(Ai, bi[..., None])[..., 0]
    return jnp.stack([jnp.stack([x[:, 0], x[:, 1]], -1), jnp.stack([x[:, 1], x[:, 2]], -1)], -2)


def cell_tension_metrics(tiling: Tiling, tensions: Float[Array, " E"], p0=1.0) -> Float[Array, "C 2 2"]:
    """The tension metric at each cell, in units of ``p0²`` (module docs)."""
    return _per_cell_fit(tiling, (jnp.asarray(tensions) / p0) ** 2)


def cell_adjacency_metrics(tiling: Tiling) -> Float[Array, "C 2 2"]:
    """The adjacency metric at each cell: the fit of unit lengths to the label edges (module docs)."""
    return _per_cell_fit(tiling, jnp.ones(tiling.n_edges, tiling.labels.dtype))


def cell_label_density(tiling: Tiling) -> Float[Array, " C"]:
    """Cells per unit ξ-area at each cell: one over a third of the label area of the tension
    triangles it belongs to."""
    if tiling.vertex_cells is None:
        raise ValueError("cell_label_density: this tiling has no tension triangles")
    L = jnp.asarray(tiling.period, tiling.labels.dtype)
    p = tiling.labels[tiling.vertex_cells] + tiling.vertex_cell_shift * L  # (V, 3, 2)
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    area = 0.5 * jnp.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    owned = jax.ops.segment_sum(jnp.repeat(area[:, None] / 3, 3, axis=1).ravel(), tiling.vertex_cells.ravel(),
                                tiling.n_cells)
    return 1.0 / owned


class CoarseFields(eqx.Module):
    """Continuum fields of a tiling on a grid (:func:`coarse_grain`).

    **Fields:** `g` the tension metric ``(*grid.shape, 2, 2)`` (units ``p0²``); `a` the
    adjacency metric; `density` cells per unit ξ-area in units of `n0` (or per unit ξ-area
    when no `n0` was given); `modes` the Fourier modes kept per direction."""

    g: Array
    a: Array
    density: Array
    modes: int = eqx.field(static=True)


def coarse_grain(tiling: Tiling, tensions: Float[Array, " E"], grid, *, p0=1.0, n0=None,
                 modes: int | None = None) -> CoarseFields:
    """The tiling's tension metric, adjacency metric and cell density on `grid` (a
    :class:`PeriodicGrid` with the tiling's period): per-cell values (module docs) fitted by a
    truncated Fourier series of ``|k| ≤ modes`` per direction (default: a quarter of the
    cells per direction, at most the grid's), by least squares over the cells."""
    L = grid.length
    if not np.allclose(tiling.period, (L, L)):
        raise ValueError(f"coarse_grain: the tiling's period {tiling.period} is not the grid's ({L}, {L})")
    if modes is None:
        modes = max(1, min(int(np.sqrt(tiling.n_cells) / 4), grid.n // 2 - 1))
    k = jnp.arange(-modes, modes + 1)
    K1, K2 = (np.asarray(x).ravel() for x in np.meshgrid(k, k, indexing="ij"))
    half = (K1 > 0) | ((K1 == 0) & (K2 >= 0))  # one of each pair ±k; (0, 0) first
    K1, K2 = jnp.asarray(K1[half]), jnp.asarray(K2[half])

    def basis(x, y):  # the real Fourier basis: cos for the half-plane of k, sin without k = 0
        ph = 2 * np.pi / L * (K1[None, :] * x[:, None] + K2[None, :] * y[:, None])
        return jnp.concatenate([jnp.cos(ph), jnp.sin(ph)[:, 1:]], axis=1)

    X = basis(tiling.labels[:, 0], tiling.labels[:, 1])
    Xg = basis(jnp.real(grid.xi).ravel(), jnp.imag(grid.xi).ravel())
    fields = {"g": cell_tension_metrics(tiling, tensions, p0), "a": cell_adjacency_metrics(tiling),
              "density": cell_label_density(tiling) / (1.0 if n0 is None else n0)}
    out = {}
    for name, v in fields.items():
        flat = v.reshape(tiling.n_cells, -1)
        coef, *_ = jnp.linalg.lstsq(X, flat)
        out[name] = (Xg @ coef).reshape(grid.shape + v.shape[1:])
    return CoarseFields(out["g"], out["a"], out["density"], modes)
