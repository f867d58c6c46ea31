"""Cells on the disk: a bounded tiling with a rim, its layout from the continuum and its
mechanical equilibrium with a free or clamped rim.

The tension triangulation of cells inside the unit disk of labels is a triangulated disk: its
boundary is a *ring* of cells ``ring[0], ring[1], …`` (counter-clockwise). Its dual tiling has
one vertex per triangle and one *rim vertex* on each ring edge ``(ring[k], ring[k+1])``: the
end of the interface between those two ring cells on the tissue's edge, with label on the unit
circle. The *rim edges* join consecutive rim vertices; each closes the outer side of a ring cell
against the exterior (``edge_cells = (ring[k], -1)``). Every vertex is tricellular, the
exterior counting as a cell of zero pressure.

Mechanics (paper, "Discrete theory: 2d tension networks", as on the periodic cell): the energy
``E = Σ τ_ij ℓ_ij + Σ_i W(A_i)`` over the interfaces, the rim edges included.

- **Clamped rim**: the rim vertices are held at prescribed positions (the continuum's
  ``Clamped(position)`` condition at their labels).
- **Free rim**: every vertex moves; the rim edges carry a tension ``τ_rim``, which is a line
  tension along the tissue's edge (the continuum's ``Free(line_tension=Γ)`` with ``Γ = τ_rim``:
  both add ``Γ × (the rim's physical length)`` to the energy). Its default is the tension the
  metric gives across the rim, ``p0 |2(ξ_m - ξ_i)|_g`` with ``ξ_m`` the rim edge's label midpoint
  (the interface to a mirror image of the ring cell), which vanishes like the cell size. A
  translation and a rotation are pinned (the rigid motions of a free body).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

_RING_DEPTH = 0.45  # the ring cells' labels lie this many lattice spacings inside the rim (in the isothermal frame)
_INTERIOR_GAP = 0.95  # the other cells lie at least this many spacings inside it
_WALL = 0.8  # relaxed lattice points keep this many spacings from the rim
_RELAX_ITERATIONS = 40  # DistMesh relaxation of the clipped lattice (see _smooth_interior)


class DiskTiling(eqx.Module):
    """The combinatorics of a cell tiling of the disk (module docs), with the cell labels.

    **Fields** (``C`` cells, ``V = T + B`` vertices: ``T`` triangles, then ``B`` rim vertices):

    - `labels` ``(C, 2)`` inside the unit disk; `ring` ``(B,)`` the ring cells, counter-clockwise.
    - `edges` ``(E, 2)`` the two vertices of each interface; the last ``B`` are the rim edges.
    - `edge_cells` ``(E, 2)`` the cells on either side (``-1``: the exterior, rim edges only).
    - `cell_vertices` ``(C, K)`` each cell's corners, counter-clockwise, padded by repeating the first.
    - `vertex_cells` ``(T, 3)`` the tension triangle of each non-rim vertex, counter-clockwise.
    - `rim_theta` ``(B,)`` the polar angle of each rim vertex's label on the unit circle.
    """

    labels: Float[Array, "C 2"]
    ring: Int[Array, " B"]
    edges: Int[Array, "E 2"]
    edge_cells: Int[Array, "E 2"]
    cell_vertices: Int[Array, "C K"]
    vertex_cells: Int[Array, "T 3"]
    rim_theta: Float[Array, " B"]
    n_vertices: int = eqx.field(static=True)

    @property
    def n_cells(self) -> int:
        return self.labels.shape[0]

    @property
    def n_edges(self) -> int:
        return self.edges.shape[0]

    @property
    def n_rim(self) -> int:
        return self.ring.shape[0]

    @property
    def n_triangles(self) -> int:
        return self.vertex_cells.shape[0]

    # no periods: the shifts of the periodic tiling's formulas are zero
    @property
    def edge_shift(self):
        return jnp.zeros_like(self.edges)

    @property
    def cell_shift(self):
        return jnp.zeros(self.cell_vertices.shape + (2,), self.cell_vertices.dtype)

    def vertex_labels(self) -> Float[Array, "V 2"]:
        """Each vertex's label: its tension triangle's centroid, or the rim vertex's point on the circle."""
        tri = jnp.mean(self.labels[self.vertex_cells], axis=1)
        rim = jnp.stack([jnp.cos(self.rim_theta), jnp.sin(self.rim_theta)], -1).astype(tri.dtype)
        return jnp.concatenate([tri, rim])

    def interior_edges(self) -> int:
        return self.n_edges - self.n_rim


def _polygon_contains(poly, pts):
    """Even-odd test of `pts` ``(m, 2)`` against the closed polygon `poly` ``(n, 2)``."""
    x, y = pts[:, :1], pts[:, 1:]
    a, b = poly, np.roll(poly, -1, axis=0)
    cond = (a[None, :, 1] > y) != (b[None, :, 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xc = a[None, :, 0] + (y - a[None, :, 1]) * (b[None, :, 0] - a[None, :, 0]) / (b[None, :, 1] - a[None, :, 1])
    return np.sum(cond & (x < xc), axis=1) % 2 == 1


def disk_tiling(labels, ring, embedding=None) -> DiskTiling:
    """The tension triangulation (Delaunay) of cell labels in the unit disk and its dual tiling
    (module docs).

    **Arguments:**

    - `labels`: ``(C, 2)`` distinct labels with ``|ξ| < 1``, at least 3.
    - `ring`: the indices of the ring cells, the boundary of the triangulation, in
      counter-clockwise order (at least 3).
    - `embedding`: triangulate the images of the labels under this disk map (the isothermal
      reference of ``g``, as on the periodic cell) instead of the labels.

    Triangles outside the ring polygon are dropped; every ring edge must then be an edge of
    the triangulation (else the ring is too coarse against the cells inside it: an error)."""
    from scipy.spatial import Delaunay

    labels = np.asarray(labels, float)
    ring = np.asarray(ring, int)
    if labels.ndim != 2 or labels.shape[1] != 2:
        raise ValueError(f"disk_tiling: `labels` must have shape (C, 2), got {labels.shape}")
    C = labels.shape[0]
    if C < 3:
        raise ValueError(f"disk_tiling: `labels` needs at least 3 cells, got {C}")
    if not np.all(np.isfinite(labels)):
        raise ValueError("disk_tiling: `labels` contains NaN or inf")
    rad = np.hypot(labels[:, 0], labels[:, 1])
    if np.any(rad >= 1):
        k = int(np.argmax(rad))
        raise ValueError(f"disk_tiling: `labels` must lie inside the unit disk; label {k} has |ξ| = {rad[k]:.6g}")
    if ring.ndim != 1 or ring.size < 3 or len(set(ring.tolist())) != ring.size or ring.min() < 0 or ring.max() >= C:
        raise ValueError("disk_tiling: `ring` must list at least 3 distinct cell indices")
    if embedding is None:
        base = labels
    else:
        z = np.asarray(embedding.interpolate(jnp.asarray(labels[:, 0] + 1j * labels[:, 1])))
        base = np.stack([z.real, z.imag], -1)
    poly = base[ring]
    if 0.5 * np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1]) <= 0:
        raise ValueError("disk_tiling: `ring` is not counter-clockwise")
    tri = Delaunay(base, qhull_options="Qbb Qc Qz Q12").simplices
    inside = _polygon_contains(poly, base[tri].mean(axis=1))
    tri = tri[inside]
    p = base[tri]
    cross = (p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0])
    tri[cross < 0] = tri[cross < 0][:, ::-1]
    if np.any(np.abs(cross) <= 1e-14 * np.ptp(base) ** 2):
        raise ValueError("disk_tiling: `labels` has coincident or collinear points (a degenerate triangle)")
    # rim vertex labels: the ring edge's midpoint projected onto the rim, in the frame that was
    # triangulated (radially in the labels; in an embedding, to the nearest point of its rim curve)
    mid = 0.5 * (base[ring] + base[np.roll(ring, -1)])
    if embedding is None:
        theta = np.arctan2(mid[:, 1], mid[:, 0])
    else:
        th_f = np.linspace(0, 2 * np.pi, 64 * embedding.grid.n_theta, endpoint=False)
        zb = np.asarray(embedding.grid.interpolate_boundary(embedding.boundary(), jnp.asarray(th_f)))
        zm = mid[:, 0] + 1j * mid[:, 1]
        theta = th_f[np.argmin(np.abs(zm[:, None] - zb[None, :]), axis=1)]
    return _assemble(labels, ring, tri, theta)


def _assemble(labels, ring, tri, theta, k_pad=None) -> DiskTiling:
    """The dual tiling of the triangles `tri` ``(T, 3)`` (counter-clockwise) of a triangulated
    disk bounded by `ring`, with rim vertices at the angles `theta` (module docs); the cells'
    corners padded to at least `k_pad`."""
    labels, ring, tri = np.asarray(labels, float), np.asarray(ring, int), np.asarray(tri, int)
    C = labels.shape[0]
    B, T = ring.size, tri.shape[0]
    if T != 2 * C - B - 2:
        raise ValueError(f"disk_tiling: the triangulation inside the ring has {T} triangles, expected 2C - B - 2 = "
                         f"{2 * C - B - 2} (cells outside the ring, or a ring that is not its boundary)")
    # interfaces between triangles, and the ring edges' interfaces to their rim vertices
    owner = {}
    for v in range(T):
        for k in range(3):
            a, b = int(tri[v, k]), int(tri[v, (k + 1) % 3])
            owner[(a, b)] = v
    ring_pos = {(int(ring[k]), int(ring[(k + 1) % B])): k for k in range(B)}
    edges, ecells = [], []
    for (a, b), v in owner.items():
        if (b, a) in owner:
            if a < b:
                edges.append((v, owner[(b, a)]))
                ecells.append((a, b))
        elif (a, b) in ring_pos:
            edges.append((v, T + ring_pos[(a, b)]))
            ecells.append((a, b))
        else:
            raise ValueError(f"disk_tiling: the edge between cells {a} and {b} bounds one triangle but is not a ring "
                             "edge (the ring is not the triangulation's boundary)")
    missing = [k for k, (a, b) in enumerate(ring_pos) if (a, b) not in owner]
    if missing:
        raise ValueError(f"disk_tiling: {len(missing)} ring edges are not Delaunay edges (e.g. between ring cells "
                         f"{ring[missing[0]]} and {ring[(missing[0] + 1) % B]}): the ring is too sparse against the "
                         "cells inside it")
    for k in range(B):  # rim edges: ring cell ring[k] between rim vertices T+k-1 and T+k
        edges.append((T + (k - 1) % B, T + k))
        ecells.append((int(ring[k]), -1))
    # cell corners, counter-clockwise: the fan of triangles around each cell
    nxt = {}
    for v in range(T):
        for k in range(3):
            nxt[(int(tri[v, k]), int(tri[v, (k + 1) % 3]))] = (v, int(tri[v, (k + 2) % 3]))
    start = {}
    for (i, b) in nxt:
        start.setdefault(i, b)
    ring_index = {int(c): k for k, c in enumerate(ring)}
    rings = []
    for i in range(C):
        if i in ring_index:
            k = ring_index[i]
            b, corners = int(ring[(k + 1) % B]), [T + k]
            while (i, b) in nxt:
                v, b = nxt[(i, b)]
                corners.append(v)
                if len(corners) > T + 1:
                    raise ValueError(f"disk_tiling: the triangles around ring cell {i} do not end at the rim")
            if b != int(ring[(k - 1) % B]):
                raise ValueError(f"disk_tiling: the triangles around ring cell {i} do not span its two ring edges")
            corners.append(T + (k - 1) % B)
        else:
            if i not in start:
                raise ValueError(f"disk_tiling: cell {i} lies in no triangle")
            b0 = start[i]
            b, corners = b0, []
            while True:
                if (i, b) not in nxt:
                    raise ValueError(f"disk_tiling: cell {i} is on the triangulation's boundary but not in `ring`")
                v, b = nxt[(i, b)]
                corners.append(v)
                if b == b0:
                    break
                if len(corners) > T:
                    raise ValueError(f"disk_tiling: the triangles around cell {i} do not close")
        rings.append(corners)
    K = max([len(r) for r in rings] + [0 if k_pad is None else int(k_pad)])
    cverts = np.array([r + [r[0]] * (K - len(r)) for r in rings])
    i32 = jnp.int32
    return DiskTiling(labels=jnp.asarray(labels), ring=jnp.asarray(ring, i32), edges=jnp.asarray(np.array(edges), i32),
                      edge_cells=jnp.asarray(np.array(ecells), i32), cell_vertices=jnp.asarray(cverts, i32),
                      vertex_cells=jnp.asarray(tri, i32), rim_theta=jnp.asarray(np.asarray(theta, float)), n_vertices=T + B)


def disk_flip_interfaces(tiling: DiskTiling, interfaces, k_pad: int | None = None):
    """T1 transitions inside a disk tiling (as :func:`flip_interfaces` on the periodic cell):
    the interface between cells ``p, q`` (triangles ``(p, q, k)``, ``(q, p, l)``) becomes one
    between ``k`` and ``l``. Only interfaces between two tiling vertices that are not rim
    vertices flip; one that shares a vertex with an interface already flipped in this call, or
    whose cells ``k, l`` already touch, is left alone. Returns ``(new tiling, flipped)`` with
    ``flipped`` a list of ``(interface, (p, q), (k, l))``; the interfaces are renumbered and
    the cells' corners padded to at least `k_pad` (default: as many as before)."""
    tri = np.array(tiling.vertex_cells)
    T = tri.shape[0]
    ends = np.asarray(tiling.edges)
    ecells = np.asarray(tiling.edge_cells)
    touching = {frozenset(map(int, c)) for c in ecells if c[1] >= 0}
    touched, flipped = set(), []
    for e in (int(x) for x in interfaces):
        v0, v1 = (int(x) for x in ends[e])
        if v0 >= T or v1 >= T or v0 in touched or v1 in touched:
            continue
        p, q = (int(x) for x in ecells[e])
        r0 = list(tri[v0])
        i0 = r0.index(p)
        if tri[v0, (i0 + 1) % 3] != q:
            p, q = q, p
            i0 = r0.index(p)
        k = int(tri[v0, (i0 + 2) % 3])
        r1 = list(tri[v1])
        i1 = r1.index(q)
        if tri[v1, (i1 + 1) % 3] != p:
            continue
        l_ = int(tri[v1, (i1 + 2) % 3])
        if k == l_ or frozenset((k, l_)) in touching:
            continue
        tri[v0], tri[v1] = (p, l_, k), (l_, q, k)
        touching.discard(frozenset((p, q)))
        touching.add(frozenset((k, l_)))
        touched.update((v0, v1))
        flipped.append((e, (p, q), (k, l_)))
    if not flipped:
        return tiling, []
    k_pad = int(tiling.cell_vertices.shape[1]) if k_pad is None else max(int(k_pad), int(tiling.cell_vertices.shape[1]))
    return _assemble(np.asarray(tiling.labels), np.asarray(tiling.ring), tri, np.asarray(tiling.rim_theta),
                     k_pad), flipped


def disk_tensions_from_metric(tiling: DiskTiling, g, p0=1.0, rim_tension=None) -> Float[Array, " E"]:
    """The interfaces' tensions ``τ_ij = p0 |ξ_j - ξ_i|_g`` (``g`` at the label midpoint, a
    callable of complex labels returning ``(..., 2, 2)``), then the rim edges' (module docs):
    `rim_tension` a positive number or ``(B,)`` array (units of ``p0`` × length, the line
    tension ``Γ``), default the metric's tension across the rim."""
    E_in = tiling.interior_edges()
    lab = tiling.labels
    i, j = tiling.edge_cells[:E_in, 0], tiling.edge_cells[:E_in, 1]
    d = lab[j] - lab[i]
    m = lab[i] + 0.5 * d
    ring = tiling.ring
    rv = tiling.vertex_labels()[tiling.n_triangles:]
    prev = jnp.roll(jnp.arange(tiling.n_rim), 1)
    rim_mid = 0.5 * (rv + rv[prev])  # rim edge k joins rim vertices k-1 and k
    d_rim = 2 * (rim_mid - lab[ring])
    pts = jnp.concatenate([m, rim_mid])
    G = jnp.asarray(g(pts[:, 0] + 1j * pts[:, 1]))
    if G.shape != (tiling.n_edges, 2, 2):
        raise ValueError(f"disk_tensions_from_metric: `g` must return shape (..., 2, 2) for (...) labels; got "
                         f"{G.shape} for {tiling.n_edges} points")
    dd = jnp.concatenate([d, d_rim])
    tau = p0 * jnp.sqrt(jnp.einsum("ea,eab,eb->e", dd, G, dd))
    if rim_tension is not None:
        rt = jnp.broadcast_to(jnp.asarray(rim_tension, tau.dtype), (tiling.n_rim,))
        if not bool(jnp.all(jnp.isfinite(rt)) & jnp.all(rt > 0)):
            raise ValueError("disk_tensions_from_metric: `rim_tension` must be positive and finite")
        tau = tau.at[E_in:].set(rt)
    return tau


def _chebyshev_coarse(labels_v, degree: int, dtype):
    """A coarse space of polynomials ``T_a(x) T_b(y)``, ``a + b ≤ degree``, at the labels ``(V, 2)``."""
    x, y = labels_v[:, 0], labels_v[:, 1]

    def cheb(t, n):
        out = [jnp.ones_like(t), t]
        for _ in range(2, n + 1):
            out.append(2 * t * out[-1] - out[-2])
        return out[:n + 1]

    tx, ty = cheb(x, degree), cheb(y, degree)
    cols = [tx[a] * ty[b] for a in range(degree + 1) for b in range(degree + 1 - a)]
    return jnp.stack(cols, -1).astype(dtype)


_COARSE_DEGREE = 6


def rim_bending_energy(rim, bending) -> Float[Array, ""]:
    """The bending energy of the rim polygon `rim` ``(B, 2)`` (the rim vertices, counter-clockwise;
    rim edge k joins vertices k-1 and k), the discrete ``∮ ½ K κ² ds`` of the continuum's cable
    (docs/theory.md "The bending cable"), with `bending` ``K`` ``(B,)`` at the vertices:
    ``Σ_k ½ K_k (κb_k)² / ℓ̄_k``, where ``κb_k = 2 tan(φ_k/2)`` for the turning angle ``φ_k``
    at vertex k and ``ℓ̄_k`` is the mean length of its two edges (the discrete elastic rods of
    Bergou et al. 2008). It converges to the continuum's at second order in the edge length on
    a smooth rim (a regular B-gon of radius R: ``πK/R (1 + O(B⁻²))``) and grows without bound
    as a vertex folds back (``φ → π``)."""
    a = rim - jnp.roll(rim, 1, axis=0)  # edge k: vertex k-1 -> k
    b = jnp.roll(a, -1, axis=0)  # edge k+1: vertex k -> k+1
    la, lb = jnp.linalg.norm(a, axis=-1), jnp.linalg.norm(b, axis=-1)
    cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    kb = 2 * cross / (la * lb + jnp.sum(a * b, axis=-1))
    return jnp.sum(bending * kb ** 2 / (la + lb))


@eqx.filter_jit
def _solve_disk(tiling, energy_of, r0, movable, budget, use_pre):
    """The compiled core of :func:`disk_cell_equilibrium`: the unknowns are the `movable`
    vertices (all of them on a free rim, with a translation and a rotation pinned);
    `energy_of` ``(tensions, eos, n0, edge_core)``, `budget` ``(force_tol, max_steps)``."""
    (tensions, eos, n0, edge_core, bending), (force_tol, max_steps) = energy_of, budget
    from ._mechanics import _minimise, cell_pressure_energy, energy, interface_vectors, _corners
    from ._precondition import _CoarseSpace, two_level_preconditioner, vertex_diagonal_blocks

    tens_scale = jax.lax.stop_gradient(jnp.mean(tensions))
    eye = jnp.eye(2, dtype=r0.dtype)
    free = movable.shape[0] == r0.shape[0]
    r_mean = jax.lax.stop_gradient(jnp.mean(r0, axis=0))
    arm = jax.lax.stop_gradient(r0 - r_mean)

    def place(y):
        return y if free else r0.at[movable].set(y)

    T = tiling.n_triangles

    def bare(y, args):
        r = place(y)
        E = energy(tiling, r, eye, args[0], args[1], n0, edge_core)
        return E if bending is None else E + rim_bending_energy(r[T:], args[2])

    def objective(y, args):
        if not free:
            return bare(y, args)
        c = jnp.mean(y, axis=0)
        rot = jnp.sum(arm[:, 0] * (y[:, 1] - c[1]) - arm[:, 1] * (y[:, 0] - c[0])) / jnp.sum(arm * arm)
        pin = 0.5 * tens_scale * tiling.n_cells * (jnp.sum((c - r_mean) ** 2) + rot ** 2)
        return bare(y, args) + pin

    make_pre = None
    if use_pre:
        def make_pre(hvp, yq, sargs):
            lab = tiling.vertex_labels().astype(r0.dtype)[movable]
            space = _CoarseSpace(_chebyshev_coarse(lab, _COARSE_DEGREE, r0.dtype), False)
            r = place(yq)
            tau_s, eos_s = sargs[:2]
            partner, B = vertex_diagonal_blocks(tiling, interface_vectors(tiling, r, eye), _corners(tiling, r, eye),
                                                tau_s, lambda A: cell_pressure_energy(A, eos_s, n0), n0, edge_core,
                                                pair_below=0.0)
            del partner
            return two_level_preconditioner(hvp, yq, space, blocks=(jnp.arange(movable.shape[0]), B[movable]))

    args = (tensions, eos) if bending is None else (tensions, eos, bending)
    y, force, take, qsteps, nsteps = _minimise(objective, r0[movable], args, tens_scale, max_steps, make_pre, bare)
    r = place(y)
    E = bare(y, args)
    return r, E, force, take & (force <= force_tol), qsteps, nsteps


def disk_cell_equilibrium(tiling: DiskTiling, tensions, material=None, *, n0: float, initial, rim: str = "free",
                          force_tol: float | None = None, max_steps: int = 20000, descent_steps: int = 20,
                          preconditioner: bool | None = None, edge_core: float = 0.0, throw: bool = True,
                          bending=None, **keywords):
    """Vertex positions minimising the ATN energy of a disk tiling (module docs).

    **Arguments:** `tiling`, `tensions` ``(E,)`` positive (the rim edges' last); `n0` the
    reference cell density; `initial` ``(V, 2)`` the starting vertices (on a clamped rim the
    rim vertices stay where `initial` puts them); `rim` ``"free"`` or ``"clamped"``;
    `bending` ``(B,)`` (or None) a free rim's bending stiffness ``K ≥ 0`` at the rim vertices
    (:func:`rim_bending_energy`, units ``p0 × length³``); the
    `material` (or its keyword shorthand) as in :func:`periodic_equilibrium`; `preconditioner`: the two-level
    one (polynomials of degree 6 in the labels and the vertex blocks), default from 1500
    vertices on. The solver stages, the retry after `descent_steps` and the implicit gradients
    are those of :func:`periodic_equilibrium`. Returns a :class:`CellEquilibrium` whose `box`
    is the identity (no periods)."""
    from .._errors import ConvergenceError
    from .._core.validate import is_concrete
    from ._mechanics import (CellEquilibrium, _checked_inputs, _known_true, cell_eos, check_unfolded_start,
                             default_force_tol)

    if rim not in ("free", "clamped"):
        raise ValueError(f"disk_cell_equilibrium: `rim` must be 'free' or 'clamped', got {rim!r}")
    tensions = _checked_inputs("disk_cell_equilibrium", tiling, tensions, n0, edge_core)
    eos = cell_eos(material, keywords, "disk_cell_equilibrium")
    r0 = jnp.asarray(initial, tensions.dtype)
    force_tol = default_force_tol(tiling.n_cells, r0.dtype) if force_tol is None else force_tol
    if r0.shape != (tiling.n_vertices, 2):
        raise ValueError(f"disk_cell_equilibrium: `initial` must have shape ({tiling.n_vertices}, 2), got {r0.shape}")
    check_unfolded_start("disk_cell_equilibrium", "`initial`", tiling, r0, jnp.eye(2, dtype=r0.dtype))
    V, T = tiling.n_vertices, tiling.n_triangles
    movable = jnp.arange(V if rim == "free" else T, dtype=jnp.int32)
    use_pre = (V >= 1500) if preconditioner is None else bool(preconditioner)
    n0 = jnp.asarray(n0, r0.dtype)
    if bending is not None:
        if rim != "free":
            raise ValueError("disk_cell_equilibrium: `bending` applies to a free rim (rim='free')")
        bending = jnp.broadcast_to(jnp.asarray(bending, r0.dtype), (tiling.n_rim,))
        if is_concrete(bending) and not bool(jnp.all(jnp.isfinite(bending) & (bending >= 0))):
            raise ValueError(f"disk_cell_equilibrium: `bending` must be finite and ≥ 0 (a rim's bending stiffness), "
                             f"got min {float(jnp.min(bending)):g}")
    energy_of = (tensions, eos, n0, float(edge_core), bending)
    r, E, force, ok, qsteps, nsteps = _solve_disk(tiling, energy_of, r0, movable,
                                                  (float(force_tol), max(1, min(int(descent_steps), int(max_steps)))),
                                                  use_pre)
    if int(max_steps) > int(descent_steps) and not _known_true(ok):
        r, E, force, ok, q2, nsteps = _solve_disk(tiling, energy_of, jax.lax.stop_gradient(r), movable,
                                                  (float(force_tol), int(max_steps)), use_pre)
        qsteps = qsteps + q2
    if throw and not bool(ok):
        raise ConvergenceError(f"disk_cell_equilibrium: not converged: largest force {float(force):.1e} (relative to "
                               f"the mean tension) after {int(qsteps)} L-BFGS and {int(nsteps)} Newton steps")
    return CellEquilibrium(r, jnp.eye(2, dtype=r.dtype), E, force, ok, (qsteps, nsteps))


def disk_lattice_labels(embedding, n_cells: int):
    """About `n_cells` labels in the unit disk on a triangular lattice that is regular in the
    disk map `embedding` (the isothermal reference of ``g``): lattice points of spacing ``s``
    in the image, a ring of cells ``0.43 s`` inside the image's rim, equally spaced along it, and
    the lattice points at least ``1.3 s`` inside the rim (so that a ring cell and the first row
    have the lattice's area per cell, ``√3 s²/2``, on average), smoothed; each pulled back to its label by
    Newton on the spectral interpolant of the map. Returns ``(labels (C, 2), ring (B,))``."""
    from scipy.spatial import cKDTree

    from .._inference.labels import _invert_map

    grid = embedding.grid
    th_f = np.linspace(0, 2 * np.pi, 16 * grid.n_theta, endpoint=False)
    zb = np.asarray(embedding.boundary_curve(th_f.size))
    if 0.5 * np.sum(zb.real * np.roll(zb.imag, -1) - np.roll(zb.real, -1) * zb.imag) <= 0:
        raise ValueError("disk_lattice_labels: `embedding` reverses orientation")
    area = 0.5 * np.sum(zb.real * np.roll(zb.imag, -1) - np.roll(zb.real, -1) * zb.imag)
    s = float(np.sqrt(2 * area / (np.sqrt(3) * n_cells)))
    seg = np.abs(np.roll(zb, -1) - zb)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    B = max(3, int(round(arc[-1] / s)))
    at = (np.arange(B) + 0.5) * arc[-1] / B
    idx = np.searchsorted(arc, at) - 1
    frac = (at - arc[idx]) / seg[idx]
    zr = zb[idx] + frac * (np.roll(zb, -1)[idx] - zb[idx])
    tang = np.roll(zb, -1)[idx] - zb[idx]
    inward = 1j * tang / np.abs(tang)
    ring_z = zr + _RING_DEPTH * s * inward
    # the interior lattice, clipped at 1.2 s from the rim curve
    c = zb.mean()
    Rm = np.max(np.abs(zb - c))
    ny = int(np.ceil(Rm / (s * np.sqrt(3) / 2))) + 1
    nx = int(np.ceil(Rm / s)) + 1
    J, I = np.meshgrid(np.arange(-ny, ny + 1), np.arange(-nx, nx + 1), indexing="ij")
    lat = c + s * (I + 0.5 * (J % 2)) + 1j * s * (np.sqrt(3) / 2) * J
    lat = lat.ravel()
    inside = _polygon_contains(np.stack([zb.real, zb.imag], -1), np.stack([lat.real, lat.imag], -1))
    lat = lat[inside]
    # the rim sampled finer than the spacing, for the distances to it
    zf = np.asarray(embedding.boundary_curve(max(th_f.size, int(8 * arc[-1] / s))))
    wall = cKDTree(np.stack([zf.real, zf.imag], -1))
    lat = lat[wall.query(np.stack([lat.real, lat.imag], -1))[0] >= _INTERIOR_GAP * s]
    targets = _smooth_interior(ring_z, lat, s, zf)
    # guesses: the label of the nearest grid node's image, moved off the node (where the
    # barycentric interpolant's derivative in the radius is not defined)
    zg = np.asarray(embedding.values).ravel()
    xg = np.asarray(grid.xi).ravel()
    near = np.argmin(np.abs(targets[:, None] - zg[None, :]), axis=1)
    guess = 0.999 * xg[near] + 1e-4 * (1 + 1j)
    xi, ok = jax.vmap(lambda t, g0: _invert_map(embedding, t, g0))(jnp.asarray(targets), jnp.asarray(guess))
    xi = np.asarray(xi)
    if not bool(jnp.all(ok)) or np.any(np.abs(xi) >= 1):
        raise ValueError("disk_lattice_labels: some lattice points could not be pulled back to labels inside the disk "
                         "(the map's Newton inversion failed); is `embedding` a disk map that folds?")
    return np.stack([xi.real, xi.imag], -1), np.arange(B), s


def _smooth_interior(ring_z, lat, spacing, rim_z, iters: int = _RELAX_ITERATIONS):
    """The ring points, then the lattice points relaxed as in DistMesh (Persson & Strang 2004):
    each Delaunay edge shorter than ``1.2 ×`` the mean edge length pushes its ends apart, the
    ring held fixed, for `iters` steps; a point that would come closer than ``0.8 s`` to the
    rim curve `rim_z` (the ring lies at ``0.45 s``) stays put.
    A regular lattice stays regular, and the layer where it was clipped against the rim
    relaxes into near-equilateral triangles, whose interfaces do not want a T1."""
    from scipy.spatial import cKDTree, Delaunay

    pts = np.concatenate([ring_z, lat])
    xy = np.stack([pts.real, pts.imag], -1)
    nb = ring_z.size
    poly = xy[:nb].copy()
    wall = cKDTree(np.stack([rim_z.real, rim_z.imag], -1))
    for _ in range(iters):
        tri = Delaunay(xy).simplices
        e = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
        e = np.unique(np.sort(e, axis=1), axis=0)
        d = xy[e[:, 1]] - xy[e[:, 0]]
        L = np.hypot(d[:, 0], d[:, 1])
        keep = L < 2.5 * spacing  # not the chords across a concave stretch of the ring
        e, d, L = e[keep], d[keep], L[keep]
        L0 = 1.2 * np.sqrt(np.mean(L ** 2))
        F = np.maximum(L0 - L, 0.0)[:, None] * d / L[:, None]
        move = np.zeros_like(xy)
        np.add.at(move, e[:, 0], -F)
        np.add.at(move, e[:, 1], F)
        trial = xy + 0.2 * move
        trial[:nb] = xy[:nb]
        inside = _polygon_contains(poly, trial[nb:]) & (wall.query(trial[nb:])[0] >= _WALL * spacing)
        xy[nb:] = np.where(inside[:, None], trial[nb:], xy[nb:])
    return xy[:, 0] + 1j * xy[:, 1]


def disk_label_density(tiling: DiskTiling, grid, degree: int | None = None):
    """The cells' own density per unit ξ-area on the disk `grid`, in units of ``n0 = C/π``:
    one over the label area of each cell (its polygon of :meth:`DiskTiling.vertex_labels`;
    these polygons tile the unit disk), fitted by area-weighted least squares with the
    polynomials of total degree `degree` in the labels (default ``√C/5`` rounded, between 2
    and 8), and scaled to ``C`` cells in all (docs/theory.md "Cells on the disk").

    A lattice that is regular in the isothermal frame has the density ``∝ det ∂z/∂ξ``
    (:func:`disk_lattice_density`) in its interior, but not in the rows next to the rim, where
    it was clipped and relaxed: their label areas differ from the lattice's by a few per cent.
    The cells' pressures equalise their physical areas, so a continuum given the lattice's
    density sees a rim layer of the wrong mass, an error of first order in the spacing."""
    lab = np.asarray(tiling.labels, float)
    Q = np.asarray(tiling.vertex_labels(), float)[np.asarray(tiling.cell_vertices)]
    x, y = Q[..., 0], Q[..., 1]
    area = 0.5 * np.sum(x * np.roll(y, -1, -1) - np.roll(x, -1, -1) * y, axis=-1)
    C = lab.shape[0]
    if not np.all(area > 0):
        raise ValueError("disk_label_density: a cell's label polygon is not counter-clockwise (a folded tiling)")
    xg, yg = np.asarray(jnp.real(grid.xi), float), np.asarray(jnp.imag(grid.xi), float)
    top = int(np.clip(round(np.sqrt(C) / 5), 2, 8)) if degree is None else int(degree)
    for deg in range(top, -1, -1):  # a lower degree where the fit is not positive (a few cells)
        powers = [(i, j) for i in range(deg + 1) for j in range(deg + 1 - i)]
        X = np.stack([lab[:, 0] ** i * lab[:, 1] ** j for i, j in powers], 1)
        w = np.sqrt(area)
        coef = np.linalg.lstsq(X * w[:, None], (np.pi / (C * area)) * w, rcond=None)[0]
        dn = sum(c * xg ** i * yg ** j for c, (i, j) in zip(coef, powers))
        dn = jnp.asarray(dn / float(grid.mean(jnp.asarray(dn))), grid.xi.real.dtype)
        if float(jnp.min(dn)) > 0.5:
            return dn
    return jnp.ones(grid.shape, grid.xi.real.dtype)


def disk_lattice_density(embedding, spacing: float, n_cells: int):
    """The cell density per unit ξ-area, in units of ``n0 = C/π`` (`n_cells` ``= C``), of a
    lattice of spacing `spacing` in the disk map `embedding` (:func:`disk_lattice_labels`):
    ``n_ξ = (2/(√3 s²)) det(∂z/∂ξ) π / C`` on the map's grid. The ring and the clipping
    distance are chosen so that the cells next to the rim have the lattice's area on average."""
    return (2.0 / (np.sqrt(3) * spacing ** 2)) * jnp.linalg.det(embedding.jacobian()) * np.pi / n_cells
