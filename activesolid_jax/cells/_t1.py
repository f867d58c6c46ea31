"""T1 decisions one flip at a time: each flip's energy change with its own two vertices relaxed.

A T1 (paper, "Discrete theory: 2d tension networks") exchanges the interface between cells
``p, q`` for one between ``k, l`` on the same two tiling vertices ``v0, v1``. The ATN energy
``E = Σ τ_ij ℓ_ij + Σ_i W(A_i)`` is a sum of per-cell parts

    c_i = W(A_i) + ½ Σ_{interfaces of i} τ ℓ     (a rim edge counts whole to its cell),

and ``v0, v1`` enter only the parts of ``p, q, k, l``. So with every other vertex held, the
energy change of one flip is ``ΔE = Σ_{i ∈ {p,q,k,l}} (c_i^new - c_i^old)``, each side with
``v0, v1`` at their own minimum (four unknowns). Flips whose cell sets are disjoint do not
interact in this local problem, so many of them are solved at once, as independent 4×4 Newton
problems (the Hessian's blocks from four Hessian-vector products). A flip is kept where
``ΔE < 0``. This is the decision a batch of hundreds of flips needs: the batch's relaxed energy
can rise while most of its flips lower it, and then a test of the batch as a whole refuses all.
Every kept flip lowers the energy, so the relaxation of all of them together lands below the old
equilibrium.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._mechanics import cell_areas, cell_pressure_energy, interface_vectors

_NEWTON_STEPS = 30
_HALVINGS = 12


def cell_energies(tiling, r, box, tensions, eos, n0, edge_core):
    """The per-cell parts ``c_i`` of the ATN energy (module docs; ``inf`` for a cell turned inside
    out); their sum is :func:`~activesolid_jax.cells.energy`."""
    d = interface_vectors(tiling, r, box)
    ell = jnp.sqrt(jnp.sum(d * d, axis=-1) + edge_core ** 2 / n0)
    A = cell_areas(tiling, r, box)
    W = cell_pressure_energy(jnp.where(A > 0, A, 1.0), eos, n0)
    C = tiling.n_cells
    half = 0.5 * tensions * ell
    i, j = tiling.edge_cells[:, 0], tiling.edge_cells[:, 1]
    j = jnp.where(j < 0, i, j)  # a rim edge: against the exterior, all of it to its cell
    c = W + jax.ops.segment_sum(half, i, C) + jax.ops.segment_sum(half, j, C)
    return jnp.where(A > 0, c, jnp.inf)


@eqx.filter_jit
def _relax_pairs(tiling, layout, energy_of, flips):
    """Minimise each flip's local energy over its two vertices, the others held (module docs).

    `layout` ``(r, box)``; `energy_of` ``(tensions, eos, n0, edge_core)`` of
    :func:`~activesolid_jax.cells.energy`; `flips` ``(pairs, cells)``:
    `pairs` ``(M, 2)`` the vertices (``V``: a padding row), `cells` ``(M, 4)`` the cells whose
    parts they enter (``C``: padding). Returns ``(positions (M, 2, 2), energies (M,), largest
    force (M,))``; Newton with the exact 4×4 Hessian blocks (their eigenvalues' magnitudes, so
    a saddle is left downhill) and a backtracking search for each flip on its own energy."""
    (r, box), (tensions, eos, n0, edge_core), (pairs, cells) = layout, energy_of, flips
    V = r.shape[0]
    r_ext = jnp.concatenate([r, jnp.zeros((1, 2), r.dtype)])
    M = pairs.shape[0]

    def parts(y):
        rr = r_ext.at[pairs].set(y)[:V]
        c = cell_energies(tiling, rr, box, tensions, eos, n0, edge_core)
        c = jnp.concatenate([c, jnp.zeros((1,), c.dtype)])
        return jnp.sum(c[cells], axis=1)  # (M,)

    def total(y):
        e = parts(y)
        return jnp.sum(jnp.where(jnp.isfinite(e), e, 0.0))

    grad = jax.grad(total)
    probes = jnp.eye(4, dtype=r.dtype)
    alphas = 0.5 ** jnp.arange(_HALVINGS, dtype=r.dtype)

    def step(_, y):
        g = grad(y).reshape(M, 4)
        cols = jax.vmap(lambda p: jax.jvp(grad, (y,), (jnp.broadcast_to(p, (M, 4)).reshape(M, 2, 2),))[1])(probes)
        H = jnp.moveaxis(cols.reshape(4, M, 4), 0, -1)  # H[m, i, j]: the flips' blocks, column j from probe j
        H = 0.5 * (H + jnp.swapaxes(H, -1, -2))
        w, Q = jnp.linalg.eigh(H)
        w = jnp.maximum(jnp.abs(w), 1e-10 * jnp.max(jnp.abs(w), axis=-1, keepdims=True) + 1e-300)
        delta = -jnp.einsum("mij,mj,mkj,mk->mi", Q, 1.0 / w, Q, g)
        slope = jnp.sum(g * delta, axis=1)
        e0 = parts(y)
        trial = jax.vmap(lambda a: parts(y + a * delta.reshape(M, 2, 2)))(alphas)  # (H, M)
        ok = trial <= e0 + 1e-4 * alphas[:, None] * slope  # Armijo, each flip on its own
        first = jnp.argmax(ok, axis=0)
        a = jnp.where(jnp.any(ok, axis=0), alphas[first], 0.0)
        return y + (a[:, None] * delta).reshape(M, 2, 2)

    y0 = r_ext[pairs]
    y = jax.lax.fori_loop(0, _NEWTON_STEPS, step, y0)
    force = jnp.max(jnp.abs(grad(y).reshape(M, 4)), axis=1)
    return y, parts(y), force


def _bucket(m: int) -> int:
    """Pad the number of flips to 256 × a power of 8 (one program per bucket; the cost of a
    solve is the whole tiling's energy, not the number of flips)."""
    M = 256
    while M < m:
        M *= 8
    return M


def relax_pairs(tiling, layout, energy_of, flips):
    """:func:`_relax_pairs` on NumPy lists of flips (`flips` ``(pairs, cells)``), padded to a
    bucket size; returns NumPy arrays."""
    (r, box), (tensions, eos, n0, edge_core), (pairs, cells) = layout, energy_of, flips
    m = len(pairs)
    M = _bucket(m)
    P = np.full((M, 2), tiling.n_vertices, np.int32)
    Cc = np.full((M, 4), tiling.n_cells, np.int32)
    P[:m], Cc[:m] = pairs, cells
    dtype = jnp.asarray(r).dtype
    y, e, f = _relax_pairs(tiling, (jnp.asarray(r), jnp.asarray(box, dtype)),
                           (jnp.asarray(tensions), eos, jnp.asarray(n0, dtype), jnp.asarray(edge_core, dtype)),
                           (jnp.asarray(P), jnp.asarray(Cc)))
    return np.asarray(y)[:m], np.asarray(e)[:m], np.asarray(f)[:m]


def flip_cells(tiling, e: int):
    """The cells around interface `e`'s two vertices (``p, q, k, l``, distinct, padded with ``C``)."""
    v0, v1 = (int(x) for x in np.asarray(tiling.edges)[e])
    vc = np.asarray(tiling.vertex_cells)
    cells = sorted(set(int(c) for c in vc[v0]) | set(int(c) for c in vc[v1]))
    return cells + [tiling.n_cells] * (4 - len(cells))


class _State(eqx.Module):
    vertices: jax.Array
    box: jax.Array


def local_t1s(tis, layout, ops, metric_t, flip_to, energy_of, rounds: int = 12):
    """Flip the interfaces of `tis` shorter than `threshold` (relative lengths from
    ``lengths(tissue, state)``) that lower the energy one by one (module docs), in rounds of
    flips with disjoint cells. `layout` is ``(vertices, box)``, `ops` ``(lengths, flip)``,
    `flip_to` ``(threshold, new_length)`` and `energy_of` ``(eos, edge_core)``:
    `flip(tissue, state, interfaces, metric_t, new_length)` makes the flips (and places their
    vertices); `eos` the resolved equation of state, `edge_core` the interfaces' core
    (:func:`~activesolid_jax.cells.energy`).

    Returns ``(tissue, vertices, flipped)``: the new topology with each kept flip's vertices at
    their local minimum (the rest where they were), and the kept flips as ``(interface, (p, q),
    (k, l))`` (interface numbers of the tiling they were flipped in)."""
    (vertices, box), (lengths, flip), (threshold, new_length), (eos, edge_core) = layout, ops, flip_to, energy_of
    r = np.array(vertices)
    kept, skip = [], set()
    for _ in range(rounds):
        short, _mean = lengths(tis, _State(jnp.asarray(r), box))
        due = np.flatnonzero(short < threshold)
        ecells = np.asarray(tis.tiling.edge_cells)
        due = [int(e) for e in due[np.argsort(short[due])] if frozenset(map(int, ecells[e])) not in skip]
        if not due:
            break
        used, batch, cells = set(), [], []
        for e in due:  # disjoint cell sets: the local problems do not interact
            cs = flip_cells(tis.tiling, e)
            if used.isdisjoint(cs):
                used.update(cs)
                batch.append(e)
                cells.append(cs)
        state = _State(jnp.asarray(r), box)
        tis2, init2, flipped = flip(tis, state, batch, metric_t, new_length)
        if not flipped:
            break
        by_edge = dict(zip(batch, cells))
        ends = np.asarray(tis.tiling.edges)
        pairs = np.array([ends[e] for e, _, _ in flipped], np.int32)
        cl = np.array([by_edge[e] for e, _, _ in flipped], np.int32)
        _, e_old, _ = relax_pairs(tis.tiling, (r, box), (tis.tensions, eos, tis.n0, edge_core), (pairs, cl))
        y_new, e_new, _ = relax_pairs(tis2.tiling, (init2[0], box), (tis2.tensions, eos, tis.n0, edge_core), (pairs, cl))
        good = np.isfinite(e_new) & (e_new < e_old - 1e-12 * np.abs(e_old))
        for (e, pq, kl), ok in zip(flipped, good):
            skip.add(frozenset(kl) if ok else frozenset(pq))  # a new interface is not flipped back this step
        if not np.any(good):
            # the shortest candidates come first: a round that keeps none leaves the rest to the
            # next state (an interface at equilibrium above its core length is a local minimum
            # that its flip does not lower; a T1 is kept once the interface has collapsed)
            break
        if not np.all(good):
            keep_e = [e for (e, _, _), ok in zip(flipped, good) if ok]
            tis2, init2, flipped2 = flip(tis, state, keep_e, metric_t, new_length)
            again = {f[0] for f in flipped2}  # (a subset of disjoint flips: all of them again)
            good = good & np.array([e in again for e, _, _ in flipped])
            flipped = flipped2
        r = np.array(init2[0])
        r[pairs[good]] = y_new[good]
        tis = tis2
        kept.extend(flipped)
    return tis, r, kept

