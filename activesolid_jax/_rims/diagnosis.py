"""What limits the resolution of a free rim: the diagnosis of a converged but unresolved
equilibrium (docs/theory.md, "The free rim").

A free rim under strong hoop compression can *crease*: an inward notch whose curvature grows
with the grid, and a boundary curve that crosses itself (the model has no self-contact). The
solution is singular there and no grid resolves it, so "try a finer grid" is the wrong advice.
:func:`diagnose_disk` measures, on a converged solution:

- where the truncation error of ``w`` concentrates: the node ``(r*, θ*)`` at which the
  spectral tail ``w - P_a w`` (the top band of the resolution estimate) peaks;
- the hoop stress at each rim node, ``σ^tot_tt / p`` with ``t`` the physical tangent
  (negative: compression; a free rim has ``σ^tot n = 0``, so this is the whole rim stress);
- the curvature of the physical rim times its mean radius (1 for a circle);
- whether the rim curve (spectrally upsampled 8×) crosses itself;
- the surface-stability (Lopatinskii) margin of the traction-free boundary at each rim node:
  with the incremental moduli ``A = ∂P/∂F`` frozen at the node, the decaying solutions
  ``u(x_N) e^{i x_T}`` of ``A ∂∂u = 0`` in the half-plane ``x_N < 0`` (``N`` the outward
  Lagrangian normal, ``T`` the tangent) span a 2-dimensional subspace of the Stroh
  variables ``(u, t)``, ``t = A^{N·} ∂u`` the traction on the rim; the condition holds when
  no decaying solution is traction-free. With an orthonormal basis ``[U; T]`` of that
  subspace (from the matrix sign function of the Stroh matrix, robust where the roots are
  repeated, as in an isotropic state), the margin is the smallest singular value of ``T``,
  in ``[0, 1]``, with ``A`` scaled to unit norm: 0 where the condition fails (a surface
  instability of wavelength much shorter than the grid can follow);
- the smallest eigenvalue of the acoustic tensor ``Q(n) = A_{iαjβ} n_α n_β`` over the nodes
  and 32 directions, relative to ``|A|`` (negative: the interior loses ellipticity).

A rim line tension ``Γ`` (``Free(line_tension=Γ)``) adds ``Γ k² n n / |∂_θ w|`` to the rim's
boundary operator at θ-wavenumber ``k`` (``n`` the physical normal): it stabilises the short
rim waves. With a cable the margin is that of the boundary operator at the grid's shortest
rim wave, ``k = n_θ/2 - 1``, divided by ``√(1 + c²)`` for the cable's weight ``c``.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from .._core.stress import Material

#: below this Lopatinskii margin the rim's surface stability counts as weak: on the random
#: plane-wave patterns of ``benchmarks/bench_robust.py`` the rims that resolve have margins
#: 0.12-0.17 and those that crease 0.000-0.05
LOPATINSKII_WEAK = 0.08
#: a compressed rim whose max |curvature| × mean radius exceeds this counts as creased (a
#: circle: 1; resolved random patterns stay below 8, creasing ones reach 20-100)
CREASE_CURVATURE = 8.0
#: the bending stiffness the diagnosis advises for a creased disk rim, in units of p0 R³: on the
#: strong plane-wave patterns of benchmarks/bench_robust.py (hoop stress σ_tt/p from -0.37 to
#: -0.70) K = 0.003 or 0.01 made 7 of 10 creasing cases converge spectrally (RESULTS.md)
BENDING_ADVICE = 0.01
#: the error "is at the rim" when r* is at least this label radius
RIM_RADIUS = 0.8
#: a failed solve whose last iterate's rim crosses itself stops `refine=True` on grids of at
#: least this many radial nodes (on coarser ones the next grid is tried from a fresh start)
CREASE_CALIBRATED_N_R = 32


class RimDiagnosis(eqx.Module):
    """The diagnosis of a disk equilibrium (:func:`diagnose_disk`); attached to an
    unresolved :class:`EquilibriumSolution` as ``solution.diagnosis``.

    **Fields:** `error_radius`, `error_theta` (the label node ``(r*, θ*)`` where the
    truncation error of ``w`` peaks), `hoop` (``σ^tot_tt / p`` at each rim node; negative:
    compression), `curvature` (the rim's curvature × its mean radius, per rim node),
    `lopatinskii` (the surface-stability margin per rim node, in ``[0, 1]``),
    `self_overlap` (the rim curve crosses itself), `acoustic_min` (the smallest eigenvalue
    of the acoustic tensor relative to the moduli, over all nodes and directions; negative:
    loss of ellipticity), `acoustic_radius`, `acoustic_theta` (where), `line_tension` (the
    rim's Γ; 0 for a bare rim) and `free` (whether the rim is free: the crease is a free-rim
    phenomenon), `fold_min` (``min det Dw`` over the nodes relative to its mean: negative,
    the map folds), `converged` (whether the diagnosed state is an equilibrium), `rim` (on
    the tube, the diagnosed rim, 0 or 1: there `error_radius` is ``|2ξ2*/H - 1|``, 1 at a rim,
    and the curvature is scaled by the radius of a circle of the rim's period; None on the disk).

    A solve that does not converge is diagnosed on its last iterate: there only a rim that
    crosses itself under hoop compression counts as a crease (the tissue has no equilibrium
    without self-contact, which the model does not have); margins and curvature of a state
    out of balance say nothing.
    """

    error_radius: Float[Array, ""]
    error_theta: Float[Array, ""]
    hoop: Float[Array, " n_theta"]
    curvature: Float[Array, " n_theta"]
    lopatinskii: Float[Array, " n_theta"]
    self_overlap: Bool[Array, ""]
    acoustic_min: Float[Array, ""]
    acoustic_radius: Float[Array, ""]
    acoustic_theta: Float[Array, ""]
    line_tension: Float[Array, ""]
    free: bool = eqx.field(static=True, default=True)
    loaded: bool = eqx.field(static=True, default=False)
    fold_min: Float[Array, ""] = eqx.field(default_factory=lambda: jnp.asarray(1.0))
    converged: bool = eqx.field(static=True, default=True)
    rim: int | None = eqx.field(static=True, default=None)  # the tube's diagnosed rim (0 or 1); None: the disk
    bending: Float[Array, ""] = eqx.field(default_factory=lambda: jnp.asarray(0.0))  # the rim cable's max K

    @property
    def rim_name(self) -> str:
        """``"free rim"``, ``"loaded rim"`` (an unclamped rim under applied tractions) or
        ``"rim"`` (partly clamped), as the messages name it."""
        name = "rim" if not self.free else ("loaded rim" if self.loaded else "free rim")
        return name if self.rim is None else f"{name} {self.rim} (ξ2 = {'0' if self.rim == 0 else 'H'})"

    def _remedy(self) -> str:
        if self.rim is not None:
            return ("add a bending cable on the rim (Free(bending=K)), clamp it (Clamped, Mixed) or use a smoother "
                    "tension pattern")
        cable = "Traction(..., bending=K)" if self.loaded else "boundary=Free(bending=K)"
        return (f"add a bending cable ({cable}; K ≥ {BENDING_ADVICE:g} p0 R³ resolved 7 of 10 strongly creasing "
                "patterns, hoop stress σ_tt/p down to -0.7) or clamp the rim")

    def _point(self, radius, theta) -> str:
        if self.rim is not None:
            return f"|2ξ2/H - 1| = {float(radius):.2f}, θ = {float(theta):.2f} rad"
        return f"r = {float(radius):.2f}, θ = {float(theta):.2f} rad"

    @property
    def crease_index(self) -> int:
        """The most compressed rim node (min ``σ^tot_tt/p``): where a rim creases. On the
        creasing cases of the random-pattern benchmark it is also where the Lopatinskii
        margin is smallest."""
        return int(np.argmin(np.asarray(self.hoop)))

    @property
    def crease_theta(self) -> float:
        return float(2 * np.pi * self.crease_index / np.size(self.hoop))

    @property
    def at_rim(self) -> bool:
        return float(self.error_radius) >= RIM_RADIUS

    @property
    def hoop_min(self) -> float:
        """The strongest hoop compression, ``min σ^tot_tt / p`` over the rim nodes."""
        return float(np.min(np.asarray(self.hoop)))

    @property
    def curvature_max(self) -> float:
        return float(np.max(np.abs(np.asarray(self.curvature))))

    @property
    def lopatinskii_min(self) -> float:
        return float(np.min(np.asarray(self.lopatinskii)))

    @property
    def ellipticity_lost(self) -> bool:
        return self.converged and float(self.acoustic_min) <= 0.0

    @property
    def folded(self) -> bool:
        """``det Dw ≤ 0`` somewhere: the map folds (only a failed solve's iterate can)."""
        return float(self.fold_min) <= 0.0

    @property
    def creased(self) -> bool:
        """The rim creases: the truncation error sits at a free rim under hoop compression
        whose curve self-overlaps or, on a bare rim (no line tension), bends sharply
        (|curvature| × radius above :data:`CREASE_CURVATURE`) or has lost most of its surface
        stability (Lopatinskii margin below :data:`LOPATINSKII_WEAK`). Refining the grid
        cannot converge then. On the tube (`rim` set) a free rim that crosses itself is a
        crease whatever its stress and wherever the error peaks. The self-overlap is decisive; the margin and the curvature are
        indications only (on the plane-wave benchmark 3 of 7 such verdicts on 32×64 were
        wrong), so `refine=True` confirms them on the next doubling. A rim cable regularises the crease (the solution converges
        under refinement although the rim stays close to its instability), so with one only
        a self-overlapping curve counts."""
        if self.rim is not None and self.free and bool(self.self_overlap):
            return True  # the tube: a free rim that crosses itself overlaps the tissue, whatever its stress
        if not self.converged:
            return self.free and self.hoop_min < 0 and bool(self.self_overlap)
        if not (self.free and self.at_rim) or self.hoop_min >= 0:
            return False
        if bool(self.self_overlap):
            return True
        return not self.has_cable and (self.lopatinskii_min < LOPATINSKII_WEAK
                                                  or self.curvature_max > CREASE_CURVATURE)

    @property
    def has_cable(self) -> bool:
        """The rim carries a cable (a line tension or a bending stiffness)."""
        return float(self.line_tension) > 0 or float(self.bending) > 0

    @property
    def refinement_cannot_converge(self) -> bool:
        """The solution is singular (a creased rim, or an interior that lost ellipticity):
        a finer grid will not resolve it."""
        return self.creased or self.ellipticity_lost

    def message(self) -> str:
        """One sentence naming the cause, and what to do."""
        th = float(self.error_theta)
        if self.creased:
            parts = [f"hoop stress σ_tt/p = {self.hoop_min:.2f}",
                     f"surface-stability (Lopatinskii) margin {self.lopatinskii_min:.2g}",
                     f"max curvature × radius {self.curvature_max:.0f}"]
            if bool(self.self_overlap):
                parts.append("the boundary curve self-overlaps")
            if not self.converged:
                return (f"its last iterate has a {self.rim_name} that crosses itself at θ* = {self.crease_theta:.2f} "
                        f"rad under hoop compression (σ_tt/p = {self.hoop_min:.2f})"
                        + (", and the map folds (det Dw ≤ 0)" if self.folded else "")
                        + ": the rim creases into itself and the model (no self-contact) has no equilibrium; "
                        f"refining the grid will not converge; {self._remedy()}")
            return (f"the {self.rim_name} creases at θ* = {self.crease_theta:.2f} rad: " + ", ".join(parts)
                    + f"; refining the grid will not converge; {self._remedy()}")
        if self.ellipticity_lost:
            return (f"the interior loses ellipticity at {self._point(self.acoustic_radius, self.acoustic_theta)} "
                    f"(acoustic tensor eigenvalue {float(self.acoustic_min):.1e}"
                    " of the moduli): the force balance is not elliptic there and refining the grid will not "
                    "converge")
        where = (f"at the {'rim' if self.rim is None else self.rim_name} (θ* = {th:.2f} rad; rim hoop stress "
                 f"σ_tt/p ≥ {self.hoop_min:.2f})" if self.at_rim
                 else f"in the interior ({self._point(self.error_radius, th)})")
        return f"the truncation error concentrates {where}"


def _stroh_margin(A: np.ndarray, N: np.ndarray, T: np.ndarray, cable: float = 0.0, n_phys=None) -> float:
    """The Lopatinskii margin of the traction-free boundary with frozen moduli
    ``A[i, α, j, β]`` (module docstring). `cable`: ``Γ k / |∂_θ w|`` of a rim line tension at
    θ-wavenumber ``k`` (units of ``A``), whose boundary operator adds ``cable · n nᵀ u``
    (``n_phys`` the physical unit normal). One node of :func:`_stroh_margins`."""
    return float(_stroh_margins(np.asarray(A)[None], np.asarray(N)[None], np.asarray(T)[None],
                                np.asarray([cable], float), None if n_phys is None else np.asarray(n_phys)[None])[0])


def _stroh_margins(A: np.ndarray, N: np.ndarray, T: np.ndarray, cable=None, n_phys=None) -> np.ndarray:
    """:func:`_stroh_margin` at ``m`` nodes at once: `A` ``(m, 2, 2, 2, 2)``, `N`, `T` and
    `n_phys` ``(m, 2)``, `cable` ``(m,)`` (None: no cable). A node whose matrices are singular
    gets 0 (the condition fails there)."""
    A = np.asarray(A, float)
    m = A.shape[0]
    N = np.broadcast_to(np.asarray(N, float), (m, 2))
    T = np.broadcast_to(np.asarray(T, float), (m, 2))
    scale = np.max(np.abs(A.reshape(m, -1)), axis=1)
    A = A / scale[:, None, None, None, None]
    c = np.zeros(m) if cable is None else np.broadcast_to(np.asarray(cable, float), (m,)) / scale
    AN = np.einsum("niajb,na,nb->nij", A, N, N)
    ANT = np.einsum("niajb,na,nb->nij", A, N, T)
    ATN = np.einsum("niajb,na,nb->nij", A, T, N)
    ATT = np.einsum("niajb,na,nb->nij", A, T, T)
    try:
        Ki = np.linalg.inv(AN)
        # d/dx_N (u, t) = M (u, t) for u ∝ e^{i x_T}: t = AN u' + i ANT u, t' = (ATT - ATN Ki ANT) u - i ATN Ki t
        top = np.concatenate([-1j * Ki @ ANT, Ki.astype(complex)], -1)
        bottom = np.concatenate([(ATT - ATN @ Ki @ ANT).astype(complex), -1j * ATN @ Ki], -1)
        S = np.concatenate([top, bottom], -2)
        done = np.zeros(m, bool)
        for _ in range(100):  # Newton's iteration for the matrix sign function (scaled), per node
            Si = np.linalg.inv(S)
            sc = np.sqrt(np.linalg.norm(Si, axis=(-2, -1)) / np.linalg.norm(S, axis=(-2, -1)))[:, None, None]
            S_new = 0.5 * (sc * S + Si / sc)
            conv = np.linalg.norm(S_new - S, axis=(-2, -1)) <= 1e-13 * np.linalg.norm(S_new, axis=(-2, -1))
            S = np.where(done[:, None, None], S, S_new)
            done |= conv
            if done.all():
                break
    except np.linalg.LinAlgError:
        if m == 1:
            return np.zeros(1)
        return np.concatenate([_stroh_margins(A[i:i + 1], N[i:i + 1], T[i:i + 1], c[i:i + 1],
                                              None if n_phys is None else np.asarray(n_phys)[i:i + 1])
                               for i in range(m)])
    P = 0.5 * (np.eye(4) + S)  # projector on the solutions growing with x_N: decaying inside (x_N < 0)
    U = np.linalg.svd(P)[0]
    basis = U[..., :2]
    Bop = basis[:, 2:]
    if np.any(c):
        n_phys = np.broadcast_to(np.asarray(n_phys, float), (m, 2))
        nn = np.einsum("ni,nj->nij", n_phys, n_phys)
        Bop = (Bop + c[:, None, None] * nn @ basis[:, :2]) / np.sqrt(1 + c**2)[:, None, None]
    return np.linalg.svd(Bop, compute_uv=False)[:, -1]


def _segments_cross(a: np.ndarray, b: np.ndarray, gap: int, closed: bool = False) -> bool:
    """Whether two segments ``a_k → b_k`` (complex start and end points) of a polyline at least
    `gap` apart cross; `closed`: the first and the last are neighbours too."""
    ax, ay, bx, by = a.real, a.imag, b.real, b.imag

    def orient(px, py, qx, qy, rx, ry):
        return np.sign((qx - px) * (ry - py) - (qy - py) * (rx - px))

    # candidate pairs: segments whose x-ranges overlap (sorted by their left ends), not all pairs
    lo, hi = np.minimum(ax, bx), np.maximum(ax, bx)
    order = np.argsort(lo, kind="stable")
    ends = np.searchsorted(lo[order], hi[order], side="right")  # sorted positions with lo <= hi_a
    counts = ends - np.arange(a.size) - 1
    first = np.repeat(np.arange(a.size), np.maximum(counts, 0))
    offset = np.arange(first.size) - np.repeat(np.cumsum(np.maximum(counts, 0)) - np.maximum(counts, 0),
                                              np.maximum(counts, 0))
    i, j = order[first], order[first + 1 + offset]
    keep = np.abs(i - j) >= gap
    if closed:
        keep &= np.abs(i - j) != a.size - 1  # adjacent through the closing segment
    ylo, yhi = np.minimum(ay, by), np.maximum(ay, by)
    keep &= (ylo[i] <= yhi[j]) & (ylo[j] <= yhi[i])
    i, j = i[keep], j[keep]
    o1 = orient(ax[i], ay[i], bx[i], by[i], ax[j], ay[j])
    o2 = orient(ax[i], ay[i], bx[i], by[i], bx[j], by[j])
    o3 = orient(ax[j], ay[j], bx[j], by[j], ax[i], ay[i])
    o4 = orient(ax[j], ay[j], bx[j], by[j], bx[i], by[i])
    return bool(np.any((o1 * o2 < 0) & (o3 * o4 < 0)))


def _self_overlap(curve: np.ndarray) -> bool:
    """Whether the closed polygon `curve` (complex, counter-clockwise) crosses itself."""
    return _segments_cross(curve, np.roll(curve, -1), 2, closed=True)


@eqx.filter_jit
def _moduli(F, g, density, eos, p0):
    """``A = ∂P/∂F`` at every node, ``(..., 2, 2, 2, 2)`` indexed ``[i, α, j, β]``."""
    from .._core.stress import first_piola

    def one(F_, g_, d_):
        return jax.jacfwd(lambda X: first_piola(X, g_, d_, eos, p0))(F_)

    flat = jax.vmap(one)(F.reshape(-1, 2, 2), g.reshape(-1, 2, 2), density.reshape(-1))
    return flat.reshape(F.shape[:-2] + (2, 2, 2, 2))


def _fold_min(F) -> float:
    """``min det F`` over the nodes relative to the mean ``|det F|`` (negative: the map folds)."""
    detF = np.asarray(F[..., 0, 0] * F[..., 1, 1] - F[..., 0, 1] * F[..., 1, 0])
    return float(np.min(detF) / max(float(np.mean(np.abs(detF))), np.finfo(float).tiny))


def _acoustic_min(A: np.ndarray) -> np.ndarray:
    """Per node, the smallest eigenvalue of the acoustic tensor ``Q(n) = A_{iαjβ} n_α n_β``
    over 32 directions, relative to ``max|A|`` (negative: the force balance is not elliptic)."""
    phi = np.linspace(0, np.pi, 32, endpoint=False)
    n = np.stack([np.cos(phi), np.sin(phi)], -1)
    Q = np.einsum("...iajb,da,db->...dij", A, n, n)
    Q = 0.5 * (Q + np.swapaxes(Q, -1, -2))
    ev = np.linalg.eigvalsh(Q)[..., 0] / np.max(np.abs(A), axis=(-4, -3, -2, -1))[..., None]
    return ev.min(-1)


def _cable_arrays(cable, shape):
    """``(Γ, K)`` per rim node (numpy) of a rim cable: a :class:`~activesolid_jax._rims.cable.RimCable`,
    a line tension alone (a number or an array), or None."""
    from .cable import RimCable

    if isinstance(cable, RimCable):
        gam, bend = cable.tension, cable.bending
    else:
        gam, bend = cable, None
    f = lambda v: np.broadcast_to(np.zeros(()) if v is None else np.asarray(v, float), shape)  # noqa: E731
    return f(gam), f(bend)


def diagnose_disk(grid, g, material, solution, line_tension=0.0, free=True, loaded=False,
                  converged=True) -> RimDiagnosis:
    """The :class:`RimDiagnosis` of a disk equilibrium (eager; module docstring). `g` and
    `material` (a :class:`Material`) as given to the solve; `solution` its result;
    `line_tension` the rim's cable (a :class:`RimCable` or Γ); `free`: no part of the rim is clamped;
    `loaded`: tractions are applied to it (the messages then say "loaded rim");
    `converged`: False to diagnose the last iterate of a solve that failed."""
    from .._core.resolution import tail_fractions

    w = solution.w.values
    _, hi = tail_fractions(grid)
    tail = np.abs(np.asarray(w - grid.dealias(w, hi)))
    kr, kt = np.unravel_index(int(np.argmax(tail)), tail.shape)
    r = np.asarray(grid.r)
    theta = np.asarray(grid.theta)

    # the rim: tangent, hoop stress, curvature (the map's boundary geometry), self-overlap
    tangent, normal_c, speed, kappa = (np.asarray(x) for x in solution.w.boundary_geometry())
    tvec = np.stack([tangent.real, tangent.imag], -1)
    sig = np.asarray(solution.total_stress[0])
    p = np.asarray(solution.pressure[0])
    hoop = np.einsum("ka,kab,kb->k", tvec, sig, tvec) / p
    length = float(np.sum(speed) * 2 * np.pi / speed.size)
    curvature = kappa * (length / (2 * np.pi))
    fine_theta = jnp.linspace(0, 2 * np.pi, 8 * speed.size, endpoint=False)  # spectral upsampling
    overlap = _self_overlap(np.asarray(grid.interpolate_boundary(solution.w.boundary(), fine_theta)))

    # moduli: the rim's Lopatinskii margin, the interior's acoustic tensor
    F = solution.w.jacobian()
    fold = _fold_min(F)
    mat = material.at(grid, g) if isinstance(material, Material) else material  # or the solve's MaterialField
    A = np.asarray(_moduli(F, mat.g, jnp.broadcast_to(jnp.asarray(mat.density, F.dtype), grid.shape), mat.eos,
                           jnp.asarray(mat.p0, F.dtype)))
    gam, bend = _cable_arrays(line_tension, theta.shape)
    k_top = speed.size // 2 - 1  # the grid's shortest rim wave: is it stabilised by the cable?
    cab = gam * k_top / speed + bend * k_top**3 / speed**3  # Γ k² / |w'| + K k⁴ / |w'|³, over k
    normal = np.stack([normal_c.real, normal_c.imag], -1)
    lop = _stroh_margins(A[0], np.stack([np.cos(theta), np.sin(theta)], -1),
                         np.stack([-np.sin(theta), np.cos(theta)], -1), cab, normal)
    ev_node = _acoustic_min(A)
    ar, at = np.unravel_index(int(np.argmin(ev_node)), ev_node.shape)
    f = jnp.asarray
    return RimDiagnosis(f(r[kr]), f(theta[kt]), f(hoop), f(curvature), f(lop), f(overlap), f(ev_node.min()),
                        f(r[ar]), f(theta[at]), f(float(np.max(gam))), bool(free), bool(loaded), f(fold),
                        bool(converged), bending=f(float(np.max(bend))))
