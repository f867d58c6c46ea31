"""Mechanics of a periodic active tension network: energy, Batchelor stress and equilibrium.

The ATN energy (paper, "Discrete theory: 2d tension networks"; the sign convention of
docs/theory.md §3.2) of vertex positions ``r`` in a periodic box ``Λ`` is

    E(r, Λ) = Σ_ij τ_ij ℓ_ij(r, Λ) + Σ_i W(A_i(r, Λ)),   W(A) = -∫ P(n(a)) da,

with interface lengths ``ℓ_ij``, cell areas ``A_i`` and the same equation of state as the
continuum: ``p_i = P(n_i)`` with ``n_i = 1 / (n0 A_i)`` the cell's density in units of the
reference density ``n0`` (cells per unit physical area at ``p = p0``), so ``p_i = -W'(A_i)``.
The continuum's density per unit ξ-area in units of ``n0`` is then ``n_ξ = (cells per unit
ξ-area) / n0``. Force balance ``∂E/∂r = 0`` is tension balance at the vertices against the
pressure difference across each interface; with a free box, ``∂E/∂Λ = 0`` also makes the
total Batchelor stress vanish (paper appendix "rectangular foam").

Tensions come from a tension metric ``g`` as ``τ_ij = p0 |ξ_j - ξ_i|_g`` (``g`` in units of
``p0²``, as in the continuum): :func:`tensions_from_metric`.
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import optimistix as optx
from jaxtyping import Array, Float
import numpy as np

from ._precondition import (PreconditionedCG, TruncatedCG, coarse_degree, coarse_space, two_level_preconditioner,
                            vertex_diagonal_blocks)

from .._core.stress import LinearEOS, Material, gather_material
from ._tiling import Tiling


def _positions(r, box, shift):
    return r + jnp.einsum("ab,...b->...a", box, shift.astype(r.dtype))


def interface_vectors(tiling: Tiling, r: Float[Array, "V 2"], box: Float[Array, "2 2"]) -> Float[Array, "E 2"]:
    """The physical vector of each interface, from its first vertex to its second."""
    a, b = tiling.edges[:, 0], tiling.edges[:, 1]
    return _positions(r[b], box, tiling.edge_shift) - r[a]


def _corners(tiling, r, box):
    return _positions(r[tiling.cell_vertices], box, tiling.cell_shift)  # (C, K, 2)


def cell_areas(tiling: Tiling, r: Float[Array, "V 2"], box: Float[Array, "2 2"]) -> Float[Array, " C"]:
    """Signed (counter-clockwise positive) polygon areas of the cells (the shoelace formula;
    the padded corners repeat the first one and add nothing)."""
    p = _corners(tiling, r, box)
    q = jnp.roll(p, -1, axis=1)
    return 0.5 * jnp.sum(p[..., 0] * q[..., 1] - p[..., 1] * q[..., 0], axis=1)


def crossed_cells(tiling: Tiling, r, box) -> np.ndarray:
    """The cells whose outline crosses itself (two of its edges cross properly), on the host:
    a folded cell that a positive signed area does not reveal (a bow-tie around a larger
    loop). Edges that share a corner, and the padded corners, never count."""
    p = np.asarray(_corners(tiling, jnp.asarray(r), jnp.asarray(box)))
    q = np.roll(p, -1, axis=1)
    i, j = np.triu_indices(p.shape[1], 1)
    a, b, c, d = p[:, i], q[:, i], p[:, j], q[:, j]  # (C, pairs, 2)

    def orient(u, v, w):
        return np.sign((v[..., 0] - u[..., 0]) * (w[..., 1] - u[..., 1]) - (v[..., 1] - u[..., 1]) * (w[..., 0] - u[..., 0]))

    hit = (orient(a, b, c) * orient(a, b, d) < 0) & (orient(c, d, a) * orient(c, d, b) < 0)
    return np.flatnonzero(np.any(hit, axis=1))


def check_unfolded_start(where: str, what: str, tiling: Tiling, r0, b0):
    """A starting layout whose every cell has a positive area and a simple outline (concrete
    inputs; a traced start is the caller's): else a one-line ``ValueError`` naming `what`."""
    A0 = cell_areas(tiling, r0, b0)
    if isinstance(A0, jax.core.Tracer):
        return
    if not bool(jnp.all(A0 > 0)):
        k = int(jnp.argmin(A0))
        raise ValueError(f"{where}: the starting layout {what} folds: cell {k} has area {float(A0[k]):.3g} ≤ 0 "
                         "(its corners are not counter-clockwise)")
    crossed = crossed_cells(tiling, r0, b0)
    if crossed.size:
        k = int(crossed[0])
        raise ValueError(f"{where}: the starting layout {what} folds: the outline of cell {k} crosses itself "
                         f"(its area {float(A0[k]):.3g} is positive, but two of its edges cross; {crossed.size} "
                         "cell(s) in all)")


def cell_centroids(tiling: Tiling, r: Float[Array, "V 2"], box: Float[Array, "2 2"]) -> Float[Array, "C 2"]:
    """Area centroids of the cell polygons (not wrapped into the box)."""
    p = _corners(tiling, r, box)
    q = jnp.roll(p, -1, axis=1)
    c = p[..., 0] * q[..., 1] - p[..., 1] * q[..., 0]
    A = 0.5 * jnp.sum(c, axis=1)
    return jnp.sum((p + q) * c[..., None], axis=1) / (6 * A[:, None])


def cell_pressure_energy(A, eos, n0):
    """``W(A) = -∫_{1/n0}^{A} P(1/(n0 a)) da``, the per-cell pressure energy (module docs);
    closed form for the linear EOS, a Gauss–Legendre rule for any other."""
    J = n0 * A
    if isinstance(eos, LinearEOS):
        B, p0 = eos.bulk_modulus, eos.p0
        return -p0 * ((1 - B) * (J - 1) + B * jnp.log(J)) / n0
    from .._core.stress import pressure_energy_density

    return pressure_energy_density(J, 1.0, eos) / n0


def tensions_from_metric(tiling: Tiling, g: Callable, p0=1.0) -> Float[Array, " E"]:
    """``τ_ij = p0 |ξ_j - ξ_i|_g`` with ``g`` evaluated at the edge midpoint (module docs).

    `g` is a callable of complex labels ``ξ = ξ_1 + i ξ_2`` (any shape) returning the metric
    ``(..., 2, 2)`` in units of ``p0²``, periodic with the tiling's period (the midpoints are
    not wrapped)."""
    d = tiling.label_edge_vectors()
    m = tiling.label_midpoints()
    G = jnp.asarray(g(m[:, 0] + 1j * m[:, 1]))
    if G.shape != (tiling.n_edges, 2, 2):
        raise ValueError(f"tensions_from_metric: `g` must return shape (..., 2, 2) for (...) labels; got {G.shape} "
                         f"for {tiling.n_edges} midpoints")
    q = jnp.einsum("ea,eab,eb->e", d, G, d)
    return p0 * jnp.sqrt(q)


def energy(tiling: Tiling, r, box, tensions, eos, n0, edge_core: float = 0.0):
    """The ATN energy ``E(r, Λ)`` (module docs); ``inf`` once a cell turns inside out.

    `edge_core` ``ε ≥ 0``: each interface counts as ``√(ℓ² + ε²/n0)`` (a core of ``ε`` cell
    sizes), which smooths the kink of ``τ ℓ`` at ``ℓ = 0`` so that four-fold vertices (a T1 in
    progress) are smooth minima; it lengthens an interface's energy by ``ε²/(2 n0 ℓ)``."""
    d = interface_vectors(tiling, r, box)
    bare = isinstance(edge_core, (int, float)) and edge_core == 0  # (a traced core is never bare)
    ell = jnp.linalg.norm(d, axis=-1) if bare else jnp.sqrt(jnp.sum(d * d, axis=-1) + edge_core ** 2 / n0)
    A = cell_areas(tiling, r, box)
    ok = jnp.all(A > 0)
    Asafe = jnp.where(A > 0, A, 1.0)
    E = jnp.sum(tensions * ell) + jnp.sum(cell_pressure_energy(Asafe, eos, n0))
    return jnp.where(ok, E, jnp.inf)


def batchelor_stress(tiling: Tiling, r, box, tensions, eos, n0) -> Float[Array, "2 2"]:
    """The total stress of the periodic tiling, Batchelor's formula (paper eq.
    Batchelor_rectangular) with the cell pressures: ``σ_tot = (Σ_ij τ_ij ℓ_ij ê⊗ê - Σ_i p_i A_i I) / |Λ|``,
    ``|Λ| = det Λ`` the box area. It equals ``(∂E/∂Λ) Λᵀ / |Λ|`` at force balance."""
    d = interface_vectors(tiling, r, box)
    ell = jnp.linalg.norm(d, axis=-1)
    A = cell_areas(tiling, r, box)
    p = eos(1.0 / (n0 * A))
    area = jnp.linalg.det(box)
    tens = jnp.einsum("e,ea,eb->ab", tensions / ell, d, d)
    return (tens - jnp.sum(p * A) * jnp.eye(2, dtype=r.dtype)) / area


class CellEquilibrium(eqx.Module):
    """A force-balanced periodic tiling (:func:`periodic_equilibrium`).

    **Fields:** `vertices` ``(V, 2)``; `box` ``(2, 2)`` (columns: the physical periods);
    `energy`; `force` the largest vertex force ``|∂E/∂r|`` (and box force with a free box)
    relative to the typical tension; `converged`; `steps` (quasi-Newton, Newton: the globalised
    steps and the plain ones together).
    """

    vertices: Float[Array, "V 2"]
    box: Float[Array, "2 2"]
    energy: Float[Array, ""]
    force: Float[Array, ""]
    converged: Array
    steps: tuple


_CG_RTOL = 1e-6  # the Newton steps' CG tolerance (inexact Newton)
_ARMIJO_GTOL = 1e-6  # the globalised Newton hands over to plain Newton below this force (× the mean tension)
# its steps' CG tolerance: loose (an inexact Newton step, still a descent direction), since
# only the last steps, in plain Newton, need the tight one
_ARMIJO_CG_RTOL = 1e-2
_ARMIJO_CG_STEPS = 300  # and at most this many CG steps (truncated Newton: the iterate is a descent direction)
# the plain Newton stage's CG (tight) stops after this many steps, and the solve then fails (the
# continuation and the fallback follow): near a mass of T1s the cored interfaces make the Hessian
# so stiff that an uncapped solve runs for minutes (2000 cells: more than 5 min for one solve,
# against 16 s through the continuation with the cap)
_NEWTON_CG_STEPS = 2000


def _silent(**kwargs):
    del kwargs


def _tolerances(dtype, n_dof: int) -> dict:
    """The minimiser's tolerances: the float64 constants above, and in float32 multiples of
    eps where those lie below its roundoff (L-BFGS: 100 eps; the hand-over to plain Newton:
    1000 eps; plain Newton: a step of 100 eps and a force change of ``50 eps √n_dof`` of the
    mean tension, the forces' roundoff floor (:func:`default_force_tol`); its CG: 10⁴ eps,
    truncated at 300 steps, since near that floor the Hessian-vector products are noise to
    the right-hand side and a float32 CG stalls; the energy's acceptance: 100 eps)."""
    tol = {"lbfgs": 1e-8, "cg": _CG_RTOL, "adjoint": 1e-8, "armijo": _ARMIJO_GTOL, "newton": 1e-10,
           "newton_atol": 1e-10, "energy": 1e-9}
    if jnp.finfo(dtype).bits == 64:
        return tol
    eps = float(jnp.finfo(dtype).eps)
    floor = {"lbfgs": 100, "cg": 1e4, "adjoint": 1e3, "armijo": 1000, "newton": 100,
             "newton_atol": 50 * float(n_dof) ** 0.5, "energy": 100}
    return {k: max(v, floor[k] * eps) for k, v in tol.items()}


class _ArmijoNewton(optx.AbstractQuasiNewton):
    """Newton's method for the minimum of the ATN energy: the exact Hessian (matrix-free, each
    step one preconditioned CG solve) and a backtracking Armijo search on the energy itself.
    It is optimistix's quasi-Newton machinery (``NewtonDescent`` + ``BacktrackingArmijo``)
    with the Hessian "update" replaced by the Hessian at the accepted point. Far from the
    minimum (a large step of the tensions, a relaxation after a T1) the search shortens the
    step until the energy falls; near it the full step is taken and convergence is quadratic."""

    rtol: float
    atol: float
    norm: Callable
    use_inverse: bool
    descent: optx.NewtonDescent
    search: optx.BacktrackingArmijo
    verbose: Callable
    hessian: lx.JacobianLinearOperator  # the Hessian at some point; moved to each new point
    gtol: float  # stop once the largest gradient component is below this (plain Newton finishes)

    def terminate(self, fn, y, args, options, state, tags):
        near = jnp.logical_and(~state.first_step, self.norm(state.f_info.grad) < self.gtol)
        return state.terminate | near, state.result

    def _hessian(self, y):
        # the same closure-converted gradient each time, so that every step's state has one structure
        return eqx.tree_at(lambda op: op.x, self.hessian, y)

    def init_hessian(self, y, f, grad):
        return optx.FunctionInfo.EvalGradHessian(f, grad, self._hessian(y)), None

    def update_hessian(self, y, y_eval, f_info, f_eval_info, hessian_update_state):
        return optx.FunctionInfo.EvalGradHessian(f_eval_info.f, f_eval_info.grad, self._hessian(y_eval)), None


def default_force_tol(n_cells: int, dtype) -> float:
    """The default acceptance of the cell equilibria, a largest force relative to the mean
    tension: 1e-9, or ``100 eps √C`` where that is larger (float32). The vertex positions
    are absolute, so an interface vector carries a roundoff of ``eps L`` with the tissue's
    size ``L ~ √C`` cell spacings: in float32 a 400-cell torus stops at a force of 4e-5 to 1.5e-4."""
    return max(1e-9, 100 * float(jnp.finfo(dtype).eps) * float(n_cells) ** 0.5)


def _box_from(params):
    a, b, c = params
    return jnp.array([[a, b], [jnp.zeros_like(a), c]])


def _minimise(objective, y0, args, tens_scale, max_steps, make_preconditioner=None, energy_of=None):
    """The minimiser shared by the periodic and the bounded tilings: a few L-BFGS steps, then
    Newton-CG with an Armijo search on the energy (globalised: it reaches the basin from a far
    start, e.g. after a T1), then plain Newton, which converges quadratically and whose root the
    implicit adjoint differentiates. CG is inexact (rtol 1e-6): a tighter CG tolerance is not
    reached in float64 above ~10³ cells, where the forces' rounding floor is ~1e-12 of the mean
    tension. `make_preconditioner(hvp, y, args)` (or None) builds the CG preconditioner where
    Newton starts. `energy_of(y, args)` (default `objective`) decides whether plain Newton's root
    is kept. Returns ``(y, force, take, L-BFGS steps, Newton steps)``, `force` the largest
    gradient component over `tens_scale`, `take` whether plain Newton succeeded."""
    energy_of = objective if energy_of is None else energy_of
    sargs = jax.lax.stop_gradient(args)
    dtype = jax.tree.leaves(y0)[0].dtype
    double = jnp.finfo(dtype).bits == 64
    n_dof = sum(leaf.size for leaf in jax.tree.leaves(y0))
    tol = _tolerances(dtype, n_dof)
    qn = optx.minimise(objective, optx.LBFGS(rtol=tol["lbfgs"], atol=tol["lbfgs"], history_length=20), y0, sargs,
                       max_steps=max_steps, throw=False)
    yq = jax.lax.stop_gradient(qn.value)
    grad = jax.grad(objective)
    cg_cap = _NEWTON_CG_STEPS if double else _ARMIJO_CG_STEPS  # float32: truncated below (see _tolerances)
    cg = lx.CG(rtol=tol["cg"], atol=1e-16 * tens_scale, max_steps=min(20 * n_dof, cg_cap))
    cg_loose = lx.CG(rtol=_ARMIJO_CG_RTOL, atol=1e-16 * tens_scale, max_steps=min(20 * n_dof, _ARMIJO_CG_STEPS))
    cg_adjoint = lx.CG(rtol=tol["adjoint"], atol=1e-14, max_steps=20 * n_dof)  # the gradient's one Hessian solve, matrix-free
    if make_preconditioner is not None:
        hvp = lambda v: jax.jvp(lambda y_: grad(y_, sargs), (yq,), (v,))[1]  # noqa: E731
        pre = make_preconditioner(hvp, yq, sargs)
        cg, cg_loose, cg_adjoint = (PreconditionedCG(c, pre) for c in (cg, cg_loose, cg_adjoint))
    tags = frozenset({lx.symmetric_tag, lx.positive_semidefinite_tag})
    # globalised Newton (an Armijo search on the energy) to where plain Newton converges ...
    damped = _ArmijoNewton(rtol=1e-12, atol=1e-12, norm=optx.max_norm, use_inverse=False,
                           descent=optx.NewtonDescent(linear_solver=TruncatedCG(cg_loose)),
                           search=optx.BacktrackingArmijo(decrease_factor=0.5, slope=1e-4), verbose=_silent,
                           hessian=lx.JacobianLinearOperator(grad, yq, sargs, tags=tags),
                           gtol=tol["armijo"] * tens_scale)
    dm = optx.minimise(objective, damped, yq, sargs, max_steps=40, throw=False, tags=tags)
    yq = jax.lax.stop_gradient(jax.tree.map(lambda a, b: jnp.where(jnp.isfinite(a), a, b), dm.value, yq))
    # ... then plain Newton on the force to the roundoff floor (the energy's line search
    # cannot resolve the last digits), which is also the implicit adjoint's root condition
    cg_newton = cg if double else TruncatedCG(cg)
    nt = optx.root_find(grad, optx.Newton(rtol=tol["newton"], atol=tol["newton_atol"] * tens_scale,
                                          linear_solver=cg_newton), yq, args,
                        max_steps=30, throw=False, adjoint=optx.ImplicitAdjoint(linear_solver=cg_adjoint), tags=tags)

    def force(y):
        return jnp.max(jnp.stack([jnp.max(jnp.abs(leaf)) for leaf in jax.tree.leaves(grad(y, args))])) / tens_scale

    # plain Newton is kept only where it lands on a root of lower energy; otherwise the iterate
    # of the globalised stage is returned, not converged
    En, Eq = energy_of(nt.value, args), energy_of(yq, args)
    take = (nt.result == optx.RESULTS.successful) & jnp.isfinite(En) & (En <= Eq + tol["energy"] * jnp.abs(Eq))
    y = jax.tree.map(lambda a, b: jnp.where(take, a, b), nt.value, yq)
    return y, force(y), take, qn.stats["num_steps"], dm.stats["num_steps"] + nt.stats["num_steps"]


@eqx.filter_jit
def _solve(tiling, energy_of, start, free_box, budget, pre=(None, True)):
    """The compiled core of :func:`periodic_equilibrium` (one program per tiling shape):
    `energy_of` ``(tensions, eos, n0, edge_core)``, `start` ``(box, vertices)``, `budget`
    ``(force_tol, max_steps)``, `pre` ``(coarse degree, block Jacobi)``."""
    (tensions, eos, n0, edge_core), (b0, r0), (force_tol, max_steps), (coarse, block_jacobi) = (
        energy_of, start, budget, pre)
    tens_scale = jax.lax.stop_gradient(jnp.mean(tensions))
    r_mean = jax.lax.stop_gradient(jnp.mean(r0, axis=0))

    def unpack(y, fixed):
        return (y[0], _box_from(y[1])) if free_box else (y, fixed)

    def bare(y, args):
        tau, e, fixed = args
        r, bx = unpack(y, fixed)
        return energy(tiling, r, bx, tau, e, n0, edge_core)

    def objective(y, args):
        r, _ = unpack(y, args[2])
        pin = 0.5 * tens_scale * jnp.sum((jnp.mean(r, axis=0) - r_mean) ** 2) * tiling.n_cells
        return bare(y, args) + pin

    y0 = (r0, jnp.array([b0[0, 0], b0[0, 1], b0[1, 1]])) if free_box else r0
    degree = coarse_degree(r0.shape[0]) if coarse is None else int(coarse)
    make_pre = None
    if degree > 0:  # a two-level preconditioner, built once where Newton starts (module _precondition)
        def make_pre(hvp, yq, sargs):
            space = coarse_space(_initial_vertices(tiling, r0.dtype), tiling.period, degree, free_box, r0.dtype)
            rq, bq0 = unpack(yq, b0)
            tau_s, eos_s = sargs[:2]
            blocks = (vertex_diagonal_blocks(tiling, interface_vectors(tiling, rq, bq0), _corners(tiling, rq, bq0),
                                             tau_s, lambda A: cell_pressure_energy(A, eos_s, n0), n0, edge_core)
                      if block_jacobi else None)
            return two_level_preconditioner(hvp, yq, space, blocks=blocks)

    args = (tensions, eos, b0)
    y, force, take, qsteps, nsteps = _minimise(objective, y0, args, tens_scale, max_steps, make_pre, bare)
    r, bx = unpack(y, b0)
    E = energy(tiling, r, bx, tensions, eos, n0, edge_core)
    ok = take & (force <= force_tol)
    return r, bx, E, force, ok, qsteps, nsteps


def _stop_gradient(tree):
    return jax.tree_util.tree_map(jax.lax.stop_gradient, tree)


def _periodic_start(tiling, n0, initial, box, dtype):
    """``(vertices, box)`` the periodic solve starts from: `initial`, or the tiling's Lagrangian
    layout scaled to the mean cell area ``1/n0``; an imposed `box` replaces the box. A start
    whose outlines fold is refused."""
    if initial is None:
        L = jnp.asarray(tiling.period, dtype)
        scale = jnp.sqrt(1.0 / (n0 * (L[0] * L[1] / tiling.n_cells)))
        b0 = jnp.diag(L) * scale
        if tiling.vertex_cells is None:
            raise ValueError("periodic_equilibrium: this tiling has no tension triangles; pass `initial`")
        r0 = _initial_vertices(tiling, dtype) * scale
    else:
        r0, b0 = (jnp.asarray(x, dtype) for x in initial)
    if box is not None:
        b0 = jnp.asarray(box, dtype)
    check_unfolded_start("periodic_equilibrium", "(`initial`, or the labels)", tiling, r0, b0)
    return r0, b0


def cell_eos(material, keywords: dict, who: str, p0=None):
    """The equation of state of the cells' front door `who`: that of `material` (a
    :class:`Material`) or of the keyword shorthand in `keywords` (``bulk_modulus=``,
    ``eos=``, ``p0=``; any other keyword is an error). `p0`: the tissue's own reference
    pressure, which a given material must match (its tensions are in units of ``p0``). The
    cells' density is their tiling's, so a material `density` is refused."""
    material = gather_material(material, keywords, who, defaults=None if p0 is None else {"p0": p0})
    if keywords:
        raise TypeError(f"{who}() got an unexpected keyword argument {sorted(keywords)[0]!r}")
    if not (isinstance(material.density, (int, float)) and float(material.density) == 1.0):
        raise ValueError(f"{who}: `material.density` does not apply to cells (their density is the tiling's)")
    if p0 is not None and isinstance(material.p0, (int, float)) and float(material.p0) != float(p0):
        raise ValueError(f"{who}: `material.p0` = {float(material.p0):g} differs from the tissue's p0 = {float(p0):g} "
                         "(its tensions are in units of p0): build the tissue with that p0, or give the same one")
    try:
        return material.resolved_eos()
    except (ValueError, TypeError) as err:
        raise type(err)(f"{who}: {err}") from None


def periodic_equilibrium(
    tiling: Tiling,
    tensions: Float[Array, " E"],
    material: Material | None = None,
    *,
    n0: float,
    box: Float[Array, "2 2"] | None = None,
    initial: tuple | None = None,
    force_tol: float | None = None,
    max_steps: int = 20000,
    descent_steps: int = 500,
    preconditioner_degree: int | None = None,
    edge_core: float = 0.0,
    throw: bool = True,
    **keywords,
) -> CellEquilibrium:
    """Vertex positions (and, by default, the periods) that minimise the ATN energy.

    **Arguments:**

    - `tiling`: a periodic :class:`Tiling`; `tensions` ``(E,)``, positive.
    - `n0`: the reference cell density (cells per unit physical area at ``p = p0``).
    - `material`: the :class:`~activesolid_jax.Material` whose equation of state the cells
      use, as in the continuum (``P(n) = p0 (1 + B (n - 1))``, ``n`` in units of ``n0``);
      the keywords ``bulk_modulus=``, ``eos=``, ``p0=`` are a shorthand for it.
    - `box`: impose the physical periods (a 2×2 matrix, columns the periods); default: free
      periods, the box shape minimising the energy (zero total stress), upper triangular
      (the rotation gauge).
    - `initial`: ``(vertices, box)`` to start from; default: the tiling's Lagrangian layout
      scaled so that the mean cell area is ``1/n0``.

    L-BFGS descends the energy (`descent_steps`; if Newton then fails: with an interface core,
    the solve is repeated from the same start with a 10× core and then with the core itself
    from there (a continuation); then up to `max_steps` more L-BFGS steps),
    then Newton-CG with an Armijo search on the energy brings the largest force below 1e-6 of
    the mean tension (1000 eps in float32), and plain Newton converges until it is below
    `force_tol` (default :func:`default_force_tol`: 1e-9 in float64, ``100 eps √C`` in float32; conjugate
    gradients on the Hessian-vector product, preconditioned by a coarse space of trigonometric
    degree `preconditioner_degree` in the labels and the vertices' Hessian blocks, 4×4 for the
    two ends of a short interface; None: 3 from 1500 vertices on, else none). Gradients with respect to the tensions and
    the EOS parameters flow through the Newton root by the implicit adjoint (one CG solve).
    `edge_core` smooths the interfaces' length at zero (:func:`energy`; 0: the bare ATN).
    """
    tensions = _checked_inputs("periodic_equilibrium", tiling, tensions, n0, edge_core)
    eos = cell_eos(material, keywords, "periodic_equilibrium")
    dtype = tensions.dtype
    force_tol = default_force_tol(tiling.n_cells, dtype) if force_tol is None else force_tol
    free_box = box is None
    r0, b0 = _periodic_start(tiling, n0, initial, box, dtype)
    n0 = jnp.asarray(n0, dtype)

    def core(c):  # a traced core: one program for every core size (the continuation below)
        return jnp.asarray(c, dtype) if c > 0 else 0.0

    first = max(1, min(int(descent_steps), int(max_steps)))
    pre = (preconditioner_degree, True)
    r, bx, E, force, ok, qsteps, nsteps = _solve(tiling, (tensions, eos, n0, core(edge_core)), (b0, r0), free_box,
                                                 (float(force_tol), first), pre)
    if edge_core > 0 and not _known_true(ok):
        # Near a T1 the cored interface is stiff (τ/ε) within ε of zero length, and Newton
        # from further away takes many short steps, one after another for each such interface.
        # Continuation: the same start with a 10× core (smooth), then the core itself from there.
        r, bx = r0, b0
        for c in (min(10 * edge_core, 0.49), edge_core):
            r, bx, E, force, ok, q2, n2 = _solve(tiling, (tensions, eos, n0, core(c)),
                                                 _stop_gradient((bx, r)), free_box, (float(force_tol), first), pre)
            qsteps, nsteps = qsteps + q2, nsteps + n2
    if int(max_steps) > int(descent_steps) and not _known_true(ok):  # under jit: one attempt only
        r, bx, E, force, ok, q2, nsteps = _solve(tiling, (tensions, eos, n0, core(edge_core)),
                                                 _stop_gradient((bx, r)), free_box, (float(force_tol), int(max_steps)),
                                                 pre)
        qsteps = qsteps + q2
    if throw:
        from .._errors import ConvergenceError

        if not bool(ok):
            raise ConvergenceError(f"periodic_equilibrium: not converged: largest force {float(force):.1e} (relative "
                                   f"to the mean tension) after {int(qsteps)} L-BFGS and "
                                   f"{int(nsteps)} Newton steps; energy {float(E):.6g}")
    return CellEquilibrium(r, bx, E, force, ok, (qsteps, nsteps))


def _checked_inputs(name, tiling, tensions, n0, edge_core):
    """The checks shared by the periodic and the disk solves: `edge_core` in [0, 0.5), `tensions`
    one per interface, finite and positive, `n0` a positive number. Returns the tensions (an
    array, with the runtime checks attached)."""
    if not (np.isfinite(edge_core) and 0 <= edge_core < 0.5):
        raise ValueError(f"{name}: `edge_core` must lie in [0, 0.5) (cell sizes), got {edge_core}")
    tensions = jnp.asarray(tensions)
    if tensions.shape != (tiling.n_edges,):
        raise ValueError(f"{name}: `tensions` must have shape ({tiling.n_edges},), got {tensions.shape}")
    if not isinstance(tensions, jax.core.Tracer):  # concrete: a one-line ValueError now, not a runtime error later
        tau = np.asarray(tensions)
        if not np.all(np.isfinite(tau)):
            raise ValueError(f"{name}: `tensions` contains NaN or inf (interface {int(np.flatnonzero(~np.isfinite(tau))[0])})")
        if not np.all(tau > 0):
            k = int(np.flatnonzero(tau <= 0)[0])
            raise ValueError(f"{name}: `tensions` must be positive (an ATN interface pulls): {int(np.sum(tau <= 0))} of "
                             f"{tau.size} are not, e.g. interface {k} = {tau[k]:g}")
    tensions = eqx.error_if(tensions, ~jnp.all(jnp.isfinite(tensions)), f"{name}: `tensions` contains NaN or inf")
    tensions = eqx.error_if(tensions, ~jnp.all(tensions > 0),
                            f"{name}: `tensions` must be positive (an ATN interface pulls)")
    if not (np.ndim(n0) == 0 and np.isfinite(float(n0)) and float(n0) > 0):
        raise ValueError(f"{name}: `n0` must be a positive number, got {n0}")
    return tensions


def _known_true(x) -> bool:
    """``bool(x)``, or True where `x` is traced under ``jit`` (no retry can be decided there)."""
    try:
        return bool(x)
    except jax.errors.ConcretizationTypeError:
        return True


def _initial_vertices(tiling: Tiling, dtype):
    """Each vertex at the centroid of its tension triangle in label space (an embedding of
    the tiling by the identity map of the labels)."""
    L = jnp.asarray(tiling.period, dtype)
    p = tiling.labels[tiling.vertex_cells].astype(dtype) + tiling.vertex_cell_shift.astype(dtype) * L
    return jnp.mean(p, axis=1)


def layout_from_map(tiling: Tiling, wmap, n0=None) -> tuple[Float[Array, "V 2"], Float[Array, "2 2"]]:
    """A starting layout ``(vertices, box)`` for :func:`periodic_equilibrium` from a continuum
    map of the labels (a torus map: e.g. ``equilibrium(...).w`` or ``isothermal_coordinates(...).map``
    on a :class:`PeriodicGrid` whose period is the tiling's): each vertex at the map's image of
    its tension triangle's label centroid, the box from the map's periods, rotated so that the
    first period lies along x (the box gauge). With `n0`, the layout is scaled so that the mean
    cell area is ``1/n0`` (for a map of arbitrary scale, such as the isothermal reference)."""
    if tiling.vertex_cells is None:
        raise ValueError("layout_from_map: this tiling has no tension triangles")
    if not np.allclose(tiling.period, (wmap.grid.length, wmap.grid.length)):
        raise ValueError(f"layout_from_map: the tiling's period {tiling.period} is not the map's grid period "
                         f"{wmap.grid.length}")
    lab = _initial_vertices(tiling, tiling.labels.dtype)
    z = wmap.interpolate(lab[:, 0] + 1j * lab[:, 1])
    P1, P2 = wmap.periods
    rot = jnp.exp(-1j * jnp.angle(P1))
    z, P1, P2 = z * rot, P1 * rot, P2 * rot
    box = jnp.array([[jnp.real(P1), jnp.real(P2)], [jnp.imag(P1) * 0, jnp.imag(P2)]])
    r = jnp.stack([jnp.real(z), jnp.imag(z)], -1)
    if n0 is not None:
        s = jnp.sqrt(tiling.n_cells / n0 / jnp.abs(jnp.linalg.det(box)))
        r, box = r * s, box * s
    return r, box


def affine_fit(labels, centroids):
    """The least-squares affine map ``ξ ↦ M ξ + c`` of `labels` ``(C, 2)`` onto `centroids`
    ``(C, 2)``; returns ``(M, c, largest residual)``. Cell ``i``'s centroid (from its corners'
    shifts) lies next to label ``i`` of the central period, so no unwrapping is needed."""
    X = jnp.concatenate([labels, jnp.ones((labels.shape[0], 1), labels.dtype)], axis=1)
    sol, *_ = jnp.linalg.lstsq(X, centroids)
    res = jnp.max(jnp.abs(X @ sol - centroids))
    return sol[:2].T, sol[2], res
