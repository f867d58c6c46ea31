"""A two-level preconditioner for the Hessian of the ATN energy (the Newton and adjoint solves
of :func:`periodic_equilibrium`).

The Hessian of a tiling of ``N`` cells is an elasticity operator on the vertices: its
condition number grows like ``N``, so conjugate gradients need ``O(√N)`` iterations per solve
(about 600 per Newton step at 4736 cells, twice that with a free box). The additive
two-level preconditioner

    P = D⁻¹ + Φ (Φᵀ H Φ)⁻¹ Φᵀ

takes care of the long waves by a coarse space ``Φ``: the trigonometric polynomials of degree
≤ `K` in the labels (a displacement field of each component, evaluated at the label of each
vertex's tension triangle) and, with a free box, the three box parameters. ``D`` holds the
2×2 diagonal blocks of the vertex Hessian (assembled from its interfaces and cells,
:func:`vertex_hessian`), and the 4×4 block of the two ends of each short interface, which is
stiff (``τ/ℓ``; near a T1, with the interface core, up to ``τ/ε``), or the mean vertex
diagonal (a Hutchinson estimate). ``Φ`` is a dense
real ``V × 2(K + 1)²`` matrix (``O(V K²)`` per application, a third of the separable complex
product it replaced at 10⁴ cells); the coarse matrix costs one Hessian-vector product per
coarse unknown. It is built once, at the point
where Newton starts, and serves every Newton step and the gradient's adjoint solve.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np


_PAIR_BELOW = 0.25  # interfaces shorter than this fraction of the mean get a pair block in the smoother


class _CoarseSpace(eqx.Module):
    phi: jax.Array  # (V, n) the real trigonometric basis (cos and sin of k·ξ) at the vertex labels
    free_box: bool = eqx.field(static=True)

    @property
    def size(self) -> int:
        return 2 * int(self.phi.shape[1]) + 3 * self.free_box

    def prolong(self, q):
        """Coarse unknowns ``(m,)`` (the coefficients of each displacement component, then the
        box parameters) → a vertex field (and box parameters)."""
        n = int(self.phi.shape[1])
        v = self.phi @ q[:2 * n].reshape(2, n).T
        return (v, q[2 * n:]) if self.free_box else v

    def restrict(self, y):
        """The adjoint of :meth:`prolong` (real inner products)."""
        v, b = y if self.free_box else (y, None)
        full = (self.phi.T @ v).T.reshape(-1)
        return jnp.concatenate([full, b]) if self.free_box else full


def coarse_degree(n_vertices: int) -> int:
    """The coarse space's degree: 3 (measured best of 0, 3, 5 at 4736 and 13392 cells: it halves
    and more the time of the solve), and 0 (no preconditioner) below 1500 vertices, where
    unpreconditioned CG is already fast and the coarse space is not much smaller than the problem."""
    return 3 if n_vertices >= 1500 else 0


def coarse_space(labels_v, period, degree: int, free_box: bool, dtype) -> _CoarseSpace:
    """The coarse space of trigonometric degree ≤ `degree` at the vertex labels ``(V, 2)``:
    ``cos k·ξ`` and ``sin k·ξ`` for one of each ``±k`` pair with ``|k1|, |k2| ≤ degree`` (no
    sine for ``k = 0``), as a dense real ``(V, n)`` matrix (a matrix product per application
    is faster than a separable complex one, and ``n ≈ 2(degree + 1)²`` is small)."""
    K1, K2 = np.meshgrid(np.arange(-degree, degree + 1), np.arange(0, degree + 1), indexing="ij")
    half = (K2 > 0) | (K1 >= 0)
    k = np.stack([K1[half], K2[half]], -1).astype(float)  # (modes, 2)
    lab = jnp.asarray(labels_v, dtype)  # traced inside the solver's jit
    ph = 2 * np.pi * (lab[:, :1] * (k[:, 0] / period[0]) + lab[:, 1:] * (k[:, 1] / period[1]))
    nonzero = np.flatnonzero(np.any(k != 0, axis=1))
    return _CoarseSpace(jnp.concatenate([jnp.cos(ph), jnp.sin(ph[:, nonzero])], axis=1), free_box)


def vertex_diagonal_blocks(tiling, d, corners, tensions, cell_energy, n0, edge_core=0.0, pair_below=_PAIR_BELOW):
    """The vertex Hessian's (:func:`vertex_hessian`) blocks for the smoother, ``(partner, B)``:
    each vertex's ``2×2`` diagonal block, and for the two ends of a short interface (shorter
    than `pair_below` of the mean, and each end's shortest) the ``4×4`` block of the pair.
    ``partner`` ``(V,)`` is the other end of a vertex's pair, or the vertex itself; ``B``
    ``(V, 4, 4)`` is ``[[H_vv, H_vp], [H_pv, H_pp]]`` for a pair and ``[[H_vv, 0], [0, 1]]``
    otherwise. A short interface is stiff (``τ/ℓ``, up to ``τ/ε`` with the core near a T1):
    the pair block takes that stiffness out of the conjugate gradients."""
    V = tiling.n_vertices
    rows, cols, vals = vertex_hessian(tiling, d, corners, tensions, cell_energy, n0, edge_core)
    vi, vj = rows // 2, cols // 2
    ell = jnp.sqrt(jnp.sum(d * d, axis=-1))
    a, b = tiling.edges[:, 0], tiling.edges[:, 1]
    vmin = jnp.full(V, jnp.inf, d.dtype).at[a].min(ell).at[b].min(ell)
    pair = (ell == vmin[a]) & (ell == vmin[b]) & (ell < pair_below * jnp.mean(ell)) & (a != b)
    partner = jnp.arange(V).at[jnp.where(pair, a, V)].set(b, mode="drop").at[jnp.where(pair, b, V)].set(a, mode="drop")
    partner = jnp.where(partner[partner] == jnp.arange(V), partner, jnp.arange(V))  # mutual pairs only

    def gather(sel):
        seg = jnp.where(sel, 4 * vi + 2 * (rows % 2) + cols % 2, 4 * V)
        return jax.ops.segment_sum(jnp.where(sel, vals, 0.0), seg, num_segments=4 * V + 1)[:-1].reshape(V, 2, 2)

    D = gather(vi == vj)
    X = gather((vj == partner[vi]) & (vi != vj))
    paired = (partner != jnp.arange(V))[:, None, None]
    eye = jnp.broadcast_to(jnp.eye(2, dtype=d.dtype), D.shape)
    top = jnp.concatenate([D, X], axis=2)
    bottom = jnp.concatenate([jnp.where(paired, X[partner], 0.0), jnp.where(paired, D[partner], eye)], axis=2)
    return partner, jnp.concatenate([top, bottom], axis=1)


def two_level_preconditioner(hvp, y, space: _CoarseSpace, key=None, batch: int = 16, blocks=None):
    """``P ≈ H⁻¹`` (module docs) for the Hessian-vector product `hvp` at `y` (a pytree like
    the unknowns), as a positive definite lineax operator."""
    m = space.size
    dtype = jax.tree.leaves(y)[0].dtype

    def column(j):
        e = jnp.zeros(m, dtype).at[j].set(1.0)
        return space.restrict(hvp(space.prolong(e)))

    Ac = jax.lax.map(column, jnp.arange(m), batch_size=batch)  # rows are columns: symmetric
    Ac = 0.5 * (Ac + Ac.T)
    chol = jnp.linalg.cholesky(Ac + 1e-14 * jnp.trace(Ac) / m * jnp.eye(m, dtype=dtype))
    key = jax.random.PRNGKey(0) if key is None else key
    vert = y[0] if space.free_box else y

    def probe(k):
        z = jax.random.rademacher(k, vert.shape, dtype=dtype)
        zz = (z, jnp.zeros(3, dtype)) if space.free_box else z
        hz = hvp(zz)
        return jnp.sum(z * (hz[0] if space.free_box else hz))

    dbar = jnp.mean(jax.lax.map(probe, jax.random.split(key, 4))) / vert.size
    dbar = jnp.where(dbar > 0, dbar, 1.0)

    if blocks is not None:
        partner, B = blocks
        binv = jnp.linalg.inv(B + 1e-12 * dbar * jnp.eye(4, dtype=dtype))

    def smooth(v):
        if blocks is None:
            return v / dbar
        return jnp.einsum("vab,vb->va", binv[:, :2], jnp.concatenate([v, v[partner]], axis=1))

    def apply(v):
        c = jax.scipy.linalg.cho_solve((chol, True), space.restrict(v))
        coarse = space.prolong(c)
        if space.free_box:
            return (smooth(v[0]) + coarse[0], coarse[1])
        return smooth(v) + coarse

    struct = jax.eval_shape(lambda: y)
    return lx.FunctionLinearOperator(apply, struct, tags=(lx.symmetric_tag, lx.positive_semidefinite_tag))


class PreconditionedCG(lx.AbstractLinearSolver):
    """lineax's :class:`~lineax.CG` with a fixed preconditioner (optimistix's Newton and its
    implicit adjoint call a linear solver without options, so the preconditioner travels here)."""

    cg: lx.CG
    preconditioner: lx.AbstractLinearOperator

    def _opts(self, options):
        return {**options, "preconditioner": self.preconditioner}

    def init(self, operator, options):
        return self.cg.init(operator, self._opts(options))

    def compute(self, state, vector, options):
        return self.cg.compute(state, vector, self._opts(options))

    def transpose(self, state, options):
        return self.cg.transpose(state, self._opts(options))

    def conj(self, state, options):
        return self.cg.conj(state, self._opts(options))

    def assume_full_rank(self):
        return self.cg.assume_full_rank()


class TruncatedCG(lx.AbstractLinearSolver):
    """A CG solver (`solver`, capped at its ``max_steps``) whose last iterate is accepted when
    the cap is reached: truncated Newton. CG on a positive definite Hessian from zero gives a
    descent direction at every iteration, so a globalised Newton step needs no converged solve.
    Near a T1 the cored interfaces make the Hessian stiff (``τ/ε``), and an uncapped loose
    solve could run for a very large number of iterations there."""

    solver: lx.AbstractLinearSolver

    def init(self, operator, options):
        return self.solver.init(operator, options)

    def compute(self, state, vector, options):
        sol, result, stats = self.solver.compute(state, vector, options)
        result = lx.RESULTS.where(result == lx.RESULTS.max_steps_reached, lx.RESULTS.successful, result)
        return sol, result, stats

    def transpose(self, state, options):
        return self.solver.transpose(state, options)

    def conj(self, state, options):
        return self.solver.conj(state, options)

    def assume_full_rank(self):
        return self.solver.assume_full_rank()


# ---------------------------------------------------------------- the vertex Hessian, assembled
def vertex_hessian(tiling, d, corners, tensions, cell_energy, n0, edge_core=0.0):
    """COO ``(rows, cols, vals)`` of the vertex block ``∂²E/∂r²`` (the box held fixed) in the
    unknowns ``2v + a``, from the interface vectors `d` ``(E, 2)`` and the cells' corners
    ``(C, K, 2)``: per interface ``τ/ℓ (I - ê êᵀ)`` on its two vertices (ℓ with the core
    `edge_core`), per cell the Hessian of its pressure energy `cell_energy(A)` in its corners
    (``jax.hessian``, padded corners summed in). Singular: the translations have no stiffness."""
    ell = jnp.sqrt(jnp.sum(d * d, axis=-1) + edge_core ** 2 / n0)  # the core-smoothed length (energy docs)
    e = d / ell[:, None]
    Kb = (tensions / ell)[:, None, None] * (jnp.eye(2, dtype=d.dtype) - e[:, :, None] * e[:, None, :])
    a, b = tiling.edges[:, 0], tiling.edges[:, 1]
    comp = jnp.arange(2)

    def dofs(v):  # (..., ) -> (..., 2)
        return 2 * v[..., None] + comp

    da, db = dofs(a), dofs(b)  # (E, 2)
    blocks = [(da, da, Kb), (db, db, Kb), (da, db, -Kb), (db, da, -Kb)]
    rows = [jnp.broadcast_to(x[:, :, None], (x.shape[0], 2, 2)).reshape(-1) for x, _, _ in blocks]
    cols = [jnp.broadcast_to(y[:, None, :], (y.shape[0], 2, 2)).reshape(-1) for _, y, _ in blocks]
    vals = [k.reshape(-1) for _, _, k in blocks]

    def corner_energy(p):
        q = jnp.roll(p, -1, axis=0)
        return cell_energy(0.5 * jnp.sum(p[:, 0] * q[:, 1] - p[:, 1] * q[:, 0]))

    C, K = corners.shape[:2]
    Hc = jax.vmap(jax.hessian(corner_energy))(corners).reshape(C, 2 * K, 2 * K)
    dc = dofs(tiling.cell_vertices).reshape(C, 2 * K)
    rows.append(jnp.broadcast_to(dc[:, :, None], Hc.shape).reshape(-1))
    cols.append(jnp.broadcast_to(dc[:, None, :], Hc.shape).reshape(-1))
    vals.append(Hc.reshape(-1))
    return jnp.concatenate(rows), jnp.concatenate(cols), jnp.concatenate(vals)
