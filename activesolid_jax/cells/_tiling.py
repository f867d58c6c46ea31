"""Cell tilings of an active tension network (ATN) on the periodic cell: the tension
triangulation of the cell labels and its dual tiling of polygonal cells.

The paper's discrete theory ("Discrete theory: 2d tension networks") describes a tiling of
cells ``i`` with interfaces ``ij`` carrying tensions ``τ_ij`` and cells with pressures
``p_i = P(n_i)``. Generically three cells meet at a vertex, so the tensions form a
triangulation with one node per cell (the *tension triangulation*) and the tiling is its dual:
one tiling vertex per triangle, one interface per triangulation edge, one polygonal cell per
node. This module builds that combinatorics from the labels ``ξ_i`` (the periodic Delaunay
triangulation, on the host with SciPy, outside ``jit``); :mod:`._energy` then places the
vertices in the plane.

Periodicity. The labels live in the Lagrangian cell ``[0, L_x) × [0, L_y)``; the physical
configuration is periodic with the *box* ``Λ`` (a 2×2 matrix whose columns are the physical
periods). A tiling vertex, cell corner or edge end that lies in a neighbouring period carries
an integer *shift* ``s ∈ Z²``: its position is ``r_v + Λ s``. Labels shift the same way by
``diag(L_x, L_y) s``.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int


class Tiling(eqx.Module):
    """The combinatorics of a periodic cell tiling (module docs), with the cell labels.

    **Fields** (``C`` cells, ``V`` vertices, ``E`` interfaces, ``K`` the most corners of a cell):

    - `labels`: ``(C, 2)`` the Lagrangian label ``ξ_i`` of each cell, in ``[0, L_x) × [0, L_y)``.
    - `period`: ``(L_x, L_y)``, the Lagrangian periods.
    - `edges`: ``(E, 2)`` the two vertices of each interface; `edge_shift` ``(E, 2)`` the
      period shift of the second vertex.
    - `edge_cells`: ``(E, 2)`` the two cells ``i, j`` the interface separates; `edge_cell_shift`
      ``(E, 2)`` the period shift of cell ``j``'s label relative to cell ``i``'s.
    - `cell_vertices`: ``(C, K)`` the corners of each cell, counter-clockwise, padded by
      repeating the first corner; `cell_shift` ``(C, K, 2)`` their period shifts.
    - `vertex_cells`: ``(V, 3)`` the three cells meeting at each vertex (its tension triangle),
      counter-clockwise; `vertex_cell_shift` ``(V, 3, 2)`` their label shifts (None for a
      tiling that is not the dual of a triangulation, e.g. :func:`rectangular_foam`).
    """

    labels: Float[Array, "C 2"]
    period: tuple[float, float] = eqx.field(static=True)
    edges: Int[Array, "E 2"]
    edge_shift: Int[Array, "E 2"]
    edge_cells: Int[Array, "E 2"]
    edge_cell_shift: Int[Array, "E 2"]
    cell_vertices: Int[Array, "C K"]
    cell_shift: Int[Array, "C K 2"]
    n_vertices: int = eqx.field(static=True)
    vertex_cells: Int[Array, "V 3"] | None = None
    vertex_cell_shift: Int[Array, "V 3 2"] | None = None

    @property
    def n_cells(self) -> int:
        return self.labels.shape[0]

    @property
    def n_edges(self) -> int:
        return self.edges.shape[0]

    def label_edge_vectors(self) -> Float[Array, "E 2"]:
        """``ξ_j - ξ_i`` across each interface (the tension triangulation's edges)."""
        L = jnp.asarray(self.period, self.labels.dtype)
        i, j = self.edge_cells[:, 0], self.edge_cells[:, 1]
        return self.labels[j] + self.edge_cell_shift * L - self.labels[i]

    def label_midpoints(self) -> Float[Array, "E 2"]:
        """The midpoint of each tension-triangulation edge, in label space (not wrapped)."""
        return self.labels[self.edge_cells[:, 0]] + 0.5 * self.label_edge_vectors()


def _check_labels(labels, period):
    labels = np.asarray(labels, float)
    if labels.ndim != 2 or labels.shape[1] != 2:
        raise ValueError(f"periodic_tiling: `labels` must have shape (C, 2), got {labels.shape}")
    if labels.shape[0] < 3:
        raise ValueError(f"periodic_tiling: `labels` needs at least 3 cells, got {labels.shape[0]}")
    if not np.all(np.isfinite(labels)):
        raise ValueError("periodic_tiling: `labels` contains NaN or inf")
    per = np.broadcast_to(np.asarray(period, float), (2,))
    if not np.all(np.isfinite(per)) or np.any(per <= 0):
        raise ValueError(f"periodic_tiling: `period` must be positive and finite, got {period}")
    if np.any(labels < 0) or np.any(labels >= per):
        bad = int(np.argmax(np.any((labels < 0) | (labels >= per), axis=1)))
        raise ValueError(f"periodic_tiling: `labels` must lie in [0, L_x) × [0, L_y) = [0, {per[0]:g}) × "
                         f"[0, {per[1]:g}); label {bad} is {labels[bad].tolist()}")
    return labels, per


def periodic_tiling(labels: Float[Array, "C 2"], period, embedding=None) -> Tiling:
    """The periodic tension triangulation (Delaunay) of the cell labels and its dual tiling.

    **Arguments:**

    - `labels`: ``(C, 2)`` cell labels ``ξ_i`` inside ``[0, L_x) × [0, L_y)``; at least 3,
      and distinct.
    - `period`: ``L`` or ``(L_x, L_y)``, the Lagrangian periods.
    - `embedding`: triangulate the images of the labels under this torus map (e.g. the
      isothermal reference ``isothermal_coordinates(grid, g).map`` of the tension metric)
      instead of the labels themselves. Under an anisotropic ``g`` the Delaunay triangulation
      of the labels is not Delaunay in ``g``: the interfaces dual to its long diagonals then
      shrink to zero length in the ATN equilibrium (a T1 is due). The isothermal map is
      conformal in ``g``, so the triangulation of the images is the one the tensions favour.

    Each periodic triangle is kept once (the image whose lowest-numbered cell lies in the
    central period). A label set so sparse that a triangle would touch two images of one
    cell (fewer than about 3 cells per period in a direction) is refused.
    """
    from scipy.spatial import Delaunay

    labels, per = _check_labels(labels, period)
    C = labels.shape[0]
    offs = np.array([(a, b) for a in (-1, 0, 1) for b in (-1, 0, 1)])
    if embedding is None:
        base, lattice = labels, np.diag(per)
    else:
        z = np.asarray(embedding.interpolate(jnp.asarray(labels[:, 0] + 1j * labels[:, 1])))
        P1, P2 = (complex(x) for x in embedding.periods)
        base, lattice = np.stack([z.real, z.imag], -1), np.array([[P1.real, P2.real], [P1.imag, P2.imag]])
        if np.linalg.det(lattice) <= 0:
            raise ValueError("periodic_tiling: `embedding` reverses orientation (det of its periods ≤ 0)")
    pts = (base[None, :, :] + (offs @ lattice.T)[:, None, :]).reshape(-1, 2)
    tri = Delaunay(pts, qhull_options="Qbb Qc Qz Q12").simplices  # (T, 3) into pts
    cell, img = tri % C, tri // C
    shift = offs[img]  # (T, 3, 2)
    # keep the image whose lowest-numbered cell sits in the central period
    low = np.argmin(cell, axis=1)
    keep = np.all(shift[np.arange(len(tri)), low] == 0, axis=1)
    cell, shift = cell[keep], shift[keep]  # (V, 3), (V, 3, 2)
    if np.any(cell[:, 0] == cell[:, 1]) or np.any(cell[:, 1] == cell[:, 2]) or np.any(cell[:, 0] == cell[:, 2]):
        raise ValueError("periodic_tiling: a triangle touches two images of one cell; the period holds too few "
                         "cells (use at least 3 per period in each direction)")
    # counter-clockwise in the triangulated coordinates
    p = base[cell] + shift @ lattice.T
    cross = (p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0])
    if np.any(np.abs(cross) <= 1e-14 * abs(np.linalg.det(lattice))):
        raise ValueError("periodic_tiling: `labels` has coincident or collinear points (a degenerate triangle)")
    flip = cross < 0
    cell[flip] = cell[flip][:, ::-1]
    shift[flip] = shift[flip][:, ::-1]
    V = cell.shape[0]
    if V != 2 * C:
        raise ValueError(f"periodic_tiling: the triangulation has {V} triangles, expected 2 × {C} (a torus); the "
                         "labels may repeat a point")
    return tiling_from_triangles(labels, per, cell, shift)


def tiling_from_triangles(labels, period, cell, shift, k_pad: int | None = None) -> Tiling:
    """The dual tiling of a periodic tension triangulation given by its triangles: `cell`
    ``(V, 3)`` the cells at each triangle's corners, counter-clockwise, and `shift` ``(V, 3, 2)``
    their label shifts. Each interface is a triangulation edge, each cell the ring of triangles
    around its node, in the counter-clockwise order of the combinatorics (an edge i→b of one
    triangle is followed by the triangle with the edge i→b), padded to `k_pad` corners (default:
    the most any cell has)."""
    labels = np.asarray(labels, float)
    per = np.broadcast_to(np.asarray(period, float), (2,))
    cell, shift = np.asarray(cell, int), np.asarray(shift, int)
    C, V = labels.shape[0], cell.shape[0]

    # interfaces: one per triangulation edge, between the two triangles that share it
    found = {}
    for v in range(V):
        for k in range(3):
            a, b = (k + 1) % 3, (k + 2) % 3  # edge opposite corner k, oriented ccw in triangle v
            ci, cj, si, sj = cell[v, a], cell[v, b], shift[v, a], shift[v, b]
            key = (ci, cj, *(sj - si)) if ci < cj else (cj, ci, *(si - sj))
            found.setdefault(key, []).append((v, si if ci < cj else sj))
    edges, eshift, ecells, ecshift = [], [], [], []
    for key, ends in found.items():
        if len(ends) != 2:
            raise ValueError("periodic_tiling: the triangulation is not a closed surface (an edge with "
                             f"{len(ends)} triangles)")
        (v0, s0), (v1, s1) = ends
        edges.append((v0, v1))
        eshift.append(s0 - s1)  # image of v1 adjacent to v0
        ecells.append(key[:2])
        ecshift.append(key[2:])

    # cells: the triangles around each node, counter-clockwise by the combinatorics
    directed = {}  # (i, b, shift of b relative to i) -> (triangle, corner of i)
    for v in range(V):
        for k in range(3):
            i, b = cell[v, k], cell[v, (k + 1) % 3]
            directed[(i, b, *(shift[v, (k + 1) % 3] - shift[v, k]))] = (v, k)
    rings = [None] * C
    for v in range(V):
        for k in range(3):
            i = cell[v, k]
            if rings[i] is not None:
                continue
            ring, (w, c) = [], (v, k)
            while True:
                ring.append((w, -shift[w, c]))
                nb = (c + 2) % 3  # the next corner ccw after b = the one before i in triangle w
                nxt = directed.get((i, cell[w, nb], *(shift[w, nb] - shift[w, c])))
                if nxt is None:
                    raise ValueError("periodic_tiling: the triangulation is not a closed surface around cell "
                                     f"{int(i)}")
                w, c = nxt
                if (w, c) == (v, k):
                    break
                if len(ring) > V:
                    raise ValueError(f"periodic_tiling: the triangles around cell {int(i)} do not close")
            rings[i] = ring
    if any(r is None for r in rings):
        raise ValueError("periodic_tiling: a cell lies in no triangle")
    K = max(len(r) for r in rings)
    if k_pad is not None:
        if k_pad < K:
            raise ValueError(f"tiling_from_triangles: `k_pad` = {k_pad} is below the {K} corners of a cell")
        K = int(k_pad)
    cverts = np.zeros((C, K), int)
    cshift = np.zeros((C, K, 2), int)
    for i, ring in enumerate(rings):
        ring = ring + [ring[0]] * (K - len(ring))
        cverts[i] = [v for v, _ in ring]
        cshift[i] = [s for _, s in ring]
    i32 = jnp.int32
    return Tiling(
        labels=jnp.asarray(labels), period=(float(per[0]), float(per[1])),
        edges=jnp.asarray(np.array(edges), i32), edge_shift=jnp.asarray(np.array(eshift), i32),
        edge_cells=jnp.asarray(np.array(ecells), i32), edge_cell_shift=jnp.asarray(np.array(ecshift), i32),
        cell_vertices=jnp.asarray(cverts, i32), cell_shift=jnp.asarray(cshift, i32),
        n_vertices=V, vertex_cells=jnp.asarray(cell, i32), vertex_cell_shift=jnp.asarray(shift, i32),
    )


def triangular_lattice_labels(nx: int, ny: int, spacing: float = 1.0, jitter: float = 0.0, seed: int = 0,
                              period=None):
    """Labels on a triangular lattice of ``nx × ny`` cells (``ny`` even): rows of ``nx`` cells,
    every other row offset by half a spacing. By default the spacing is `spacing` and the
    period ``(nx·spacing, ny·spacing·√3/2)`` (equilateral triangles); with `period`
    ``(L_x, L_y)`` the lattice is stretched to fit it (rows ``L_y/ny`` apart), which keeps the
    triangles near-equilateral when ``ny ≈ (2/√3) nx L_y/L_x``. `jitter` adds a uniform random
    displacement of at most ``jitter`` × the row spacing. Returns ``(labels (nx·ny, 2), period)``."""
    if ny % 2 or nx < 3 or ny < 4:
        raise ValueError(f"triangular_lattice_labels: need nx ≥ 3 and an even ny ≥ 4, got nx={nx}, ny={ny}")
    if not 0 <= jitter < 0.5:
        raise ValueError(f"triangular_lattice_labels: `jitter` must lie in [0, 0.5), got {jitter}")
    per = (nx * spacing, ny * spacing * np.sqrt(3) / 2) if period is None else tuple(float(x) for x in period)
    hx, hy = per[0] / nx, per[1] / ny
    j, i = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
    x = (i + 0.5 * (j % 2) + 0.25) * hx
    y = (j + 0.5) * hy
    lab = np.stack([x.ravel(), y.ravel()], -1)
    if jitter:
        rng = np.random.default_rng(seed)
        lab = lab + rng.uniform(-jitter, jitter, lab.shape) * min(hx, hy)
    return np.mod(lab, per), per


def rectangular_foam(nx: int, ny: int) -> Tiling:
    """The "rectangular foam" of the paper's appendix: ``nx × ny`` rectangular cells with
    labels ``(i + ½, j + ½)`` in the period ``(nx, ny)``, four-fold vertices at the integer
    points; interfaces ``0 .. nx·ny-1`` are the horizontal ones (between vertically adjacent
    cells, tension ``τ_1``), the rest vertical (``τ_2``). With the metric
    ``g = diag(τ_2², τ_1²)/p0²`` (paper eq. g_rectangular in labels) :func:`tensions_from_metric`
    gives exactly these tensions."""
    if nx < 1 or ny < 1:
        raise ValueError(f"rectangular_foam: need nx, ny ≥ 1, got {nx}, {ny}")
    idx = lambda i, j: (i % nx) + nx * (j % ny)  # noqa: E731
    sh = lambda i, j: (i // nx, j // ny)  # noqa: E731
    edges, eshift, ecells, ecshift = [], [], [], []
    for j in range(ny):
        for i in range(nx):  # horizontal: vertex (i, j) -> (i+1, j); cells (i, j-1) below, (i, j) above
            edges.append((idx(i, j), idx(i + 1, j)))
            eshift.append(sh(i + 1, j))
            ecells.append((idx(i, j - 1), idx(i, j)))
            ecshift.append((0, 1 if j == 0 else 0))
    for j in range(ny):
        for i in range(nx):  # vertical: vertex (i, j) -> (i, j+1); cells (i-1, j) left, (i, j) right
            edges.append((idx(i, j), idx(i, j + 1)))
            eshift.append(sh(i, j + 1))
            ecells.append((idx(i - 1, j), idx(i, j)))
            ecshift.append((1 if i == 0 else 0, 0))
    cverts, cshift, labels = [], [], []
    for j in range(ny):
        for i in range(nx):
            corners = [(i, j), (i + 1, j), (i + 1, j + 1), (i, j + 1)]
            cverts.append([idx(*c) for c in corners])
            cshift.append([sh(*c) for c in corners])
            labels.append((i + 0.5, j + 0.5))
    i32 = jnp.int32
    return Tiling(
        labels=jnp.asarray(np.array(labels, float)), period=(float(nx), float(ny)),
        edges=jnp.asarray(np.array(edges), i32), edge_shift=jnp.asarray(np.array(eshift), i32),
        edge_cells=jnp.asarray(np.array(ecells), i32), edge_cell_shift=jnp.asarray(np.array(ecshift), i32),
        cell_vertices=jnp.asarray(np.array(cverts), i32), cell_shift=jnp.asarray(np.array(cshift), i32),
        n_vertices=nx * ny,
    )


def flip_interfaces(tiling: Tiling, interfaces, k_pad: int | None = None):
    """T1 transitions (paper, "Discrete theory: 2d tension networks"): flip each interface of
    `interfaces` (indices into ``tiling.edges``) in the tension triangulation. The interface
    between cells ``p, q`` (triangles ``(p, q, k)`` and ``(q, p, l)``) becomes one between
    ``k`` and ``l`` (triangles ``(p, l, k)`` and ``(l, q, k)``, on the same two tiling
    vertices, both in the first one's period frame). Interfaces that share a vertex with one
    already flipped in this call, or whose flip would join a cell to its own image, are left
    alone. Returns ``(new tiling, flipped)`` with ``flipped`` a list of
    ``(interface, (p, q), (k, l))``; the new tiling's interfaces are renumbered."""
    if tiling.vertex_cells is None:
        raise ValueError("flip_interfaces: this tiling has no tension triangles")
    cell = np.array(tiling.vertex_cells)
    shift = np.array(tiling.vertex_cell_shift)
    ends = np.asarray(tiling.edges)
    ecells = np.asarray(tiling.edge_cells)
    touched, flipped = set(), []
    for e in (int(x) for x in interfaces):
        v0, v1 = (int(x) for x in ends[e])
        if v0 in touched or v1 in touched or v0 == v1:
            continue
        p, q = (int(x) for x in ecells[e])
        c0, c1 = list(cell[v0]), list(cell[v1])
        if p not in c0 or q not in c0 or p not in c1 or q not in c1:
            continue
        # rotate v0 to (p, q, k) counter-clockwise, v1 to (q, p, l)
        i0 = c0.index(p)
        if cell[v0, (i0 + 1) % 3] != q:
            p, q = q, p
            i0 = c0.index(p)
        r0 = [(i0 + j) % 3 for j in range(3)]
        i1 = c1.index(q)
        r1 = [(i1 + j) % 3 for j in range(3)]
        if cell[v1, r1[1]] != p:
            continue
        T = shift[v0, r0[0]] - shift[v1, r1[1]]  # v1's frame -> v0's frame
        if np.any(shift[v0, r0[1]] - shift[v1, r1[0]] != T):
            continue
        k, sk = cell[v0, r0[2]], shift[v0, r0[2]].copy()  # copies: the rows are overwritten below
        l, sl = cell[v1, r1[2]], shift[v1, r1[2]] + T
        if k == l and np.all(sk == sl):
            continue
        sp, sq = shift[v0, r0[0]].copy(), shift[v0, r0[1]].copy()
        cell[v0], shift[v0] = (p, l, k), (sp, sl, sk)
        cell[v1], shift[v1] = (l, q, k), (sl, sq, sk)
        touched.update((v0, v1))
        flipped.append((e, (p, q), (int(k), int(l))))
    if not flipped:
        return tiling, []
    k_need = None if k_pad is None else max(int(k_pad), int(tiling.cell_vertices.shape[1]))
    try:
        new = tiling_from_triangles(np.asarray(tiling.labels), tiling.period, cell, shift, k_pad=k_need)
    except ValueError:
        new = tiling_from_triangles(np.asarray(tiling.labels), tiling.period, cell, shift)
    return new, flipped
