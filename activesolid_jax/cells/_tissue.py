"""The front door of the cell model: a tissue of cells built from a continuum tension metric,
its equilibrium started from the continuum's, a quasi-static run under a changing metric, and
the export of its centroid tracks in the CSV that :func:`activesolid_jax.read_tracks` reads.

Units and conventions (docs/theory.md §4, "Cells and continuum"): labels ``ξ`` in the
Lagrangian cell ``[0, L)²`` of the continuum grid; the tension metric ``g`` in units of
``p0²``, so that an interface between cells ``i, j`` carries ``τ_ij = p0 |ξ_j - ξ_i|_g``
(paper, "Discrete theory: 2d tension networks"); the reference density ``n0 = N / L²`` (cells
per unit physical area at ``p = p0``); the equation of state is the continuum's.
"""

from __future__ import annotations

import dataclasses
import time as _time
import warnings
from typing import Callable

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._core.stress import Material, gather_material
from ._mechanics import CellEquilibrium, cell_centroids, cell_eos
from ._model import CellSolve, cell_model, cell_model_named, cell_model_of_tiling
from ._t1 import local_t1s
from ._tiling import Tiling

_MIN_CELLS = 12  # the smallest periodic lattice (3 × 4) whose Delaunay triangulation is simple
# L-BFGS steps before Newton from a start near the answer (the continuum's layout, the last
# saved state); the full descent follows only if Newton then fails
_NEAR_START_DESCENT = 20


def _metric_on_grid(grid, g, name="g"):
    from .._core.validate import check_metric

    if callable(g):
        g = g(grid.xi)
    return check_metric(grid, jnp.asarray(g), name)


def _metric_interpolant(grid, g):
    """``ξ ↦ g(ξ)`` by spectral interpolation of the grid values (the three independent parts)."""
    def at(xi):
        parts = [grid.interpolate(g[..., a, b], xi).real for a, b in ((0, 0), (0, 1), (1, 1))]
        return jnp.stack([jnp.stack([parts[0], parts[1]], -1), jnp.stack([parts[1], parts[2]], -1)], -2)
    return at


def metric_path(grid, times, g) -> Callable:
    """``(ξ, t) ↦ g(ξ, t)`` from a continuum run's saved tension metrics (e.g. ``traj.ts`` and
    ``traj.g`` of :func:`activesolid_jax.simulate`): spectral interpolation in the labels and
    linear interpolation in time between the saved times (a convex combination of positive
    definite matrices stays positive definite). `g` ``(T, *grid.shape, 2, 2)``; a time outside
    ``[times[0], times[-1]]`` is an error. The drive of :func:`simulate` from a continuum run."""
    times = np.asarray(times, float)
    g = jnp.asarray(g)
    if times.ndim != 1 or times.size < 1 or np.any(np.diff(times) <= 0):
        raise ValueError("cells.metric_path: `times` must be an increasing 1-D sequence")
    if g.shape != (times.size,) + tuple(grid.shape) + (2, 2):
        raise ValueError(f"cells.metric_path: `g` must have shape {(times.size,) + tuple(grid.shape) + (2, 2)} "
                         f"(one metric per saved time), got {g.shape}")
    at = [_metric_interpolant(grid, g[k]) for k in range(times.size)]

    def metric(xi, t):
        t = float(t)
        span = 1e-12 * max(1.0, abs(times[-1]))
        if not (times[0] - span <= t <= times[-1] + span):
            raise ValueError(f"cells.metric_path: t = {t:g} is outside the saved times [{times[0]:g}, {times[-1]:g}]")
        k = int(np.clip(np.searchsorted(times, t) - 1, 0, max(times.size - 2, 0)))
        if times.size == 1:
            return at[0](xi)
        s = float(np.clip((t - times[k]) / (times[k + 1] - times[k]), 0.0, 1.0))
        if s == 0.0:
            return at[k](xi)
        if s == 1.0:
            return at[k + 1](xi)
        return (1 - s) * at[k](xi) + s * at[k + 1](xi)

    return metric


class Tissue(eqx.Module):
    """A periodic tissue of polygonal cells whose interfacial tensions sample a continuum
    tension metric (:meth:`from_metric`).

    **Fields:** `tiling` (:class:`Tiling`); `tensions` ``(E,)`` in units of ``p0``; `n0` the
    reference cell density (cells per unit physical area at ``p = p0``); `p0`; `grid` the
    continuum :class:`~activesolid_jax.PeriodicGrid` and `metric` ``g`` on it; `reference` the
    isothermal map of ``g`` that laid out the cells; `density` the continuum label density of
    these cells in units of ``n0`` (:func:`lattice_density`, mean 1), to give the continuum
    solve of the same tissue; `rim_tension` the rim edges' tension on the disk (None: the
    metric's, module docs of :mod:`._disk`).

    On the disk (a :class:`~activesolid_jax.disk.DiskGrid`) the tiling is a
    :class:`DiskTiling` and ``n0 = C/π`` (the labels fill the unit disk).
    """

    tiling: Tiling
    tensions: Float[Array, " E"]
    n0: float = eqx.field(static=True)
    p0: float = eqx.field(static=True)
    grid: object = eqx.field(static=True)
    metric: Float[Array, "n n 2 2"]
    reference: object
    density: Float[Array, "n n"]
    rim_tension: object = None

    @property
    def n_cells(self) -> int:
        return self.tiling.n_cells

    @classmethod
    def from_metric(cls, grid, g, *, n_cells: int, p0: float = 1.0, rim_tension=None) -> "Tissue":
        """About `n_cells` cells on a triangular lattice that is regular in the isothermal
        frame of `g` (so that the tension triangles are near-equilateral, docs/theory.md §4),
        pulled back to labels; the tiling is the dual of their Delaunay triangulation and the
        tensions are ``τ_ij = p0 |ξ_j - ξ_i|_g`` at the interface midpoints.

        `grid`: a :class:`~activesolid_jax.PeriodicGrid` or a
        :class:`~activesolid_jax.disk.DiskGrid`; `g`: the tension metric on it
        ``(*grid.shape, 2, 2)`` or a callable of the complex labels.

        - On the periodic cell the lattice has ``nx × ny`` cells, ``ny`` even, with ``nx·ny``
          the nearest such product to `n_cells` that keeps the lattice near-equilateral; at
          least 3 × 4.
        - On the disk (:func:`disk_lattice_labels`) a ring of cells lines the rim and the
          rim edges close the ring cells (:class:`DiskTiling`); `rim_tension` is their tension
          (a line tension along the free rim, units ``p0`` × length; default the metric's
          tension across the rim). At least 12 cells."""
        from .._core.statics import isothermal_coordinates

        if not hasattr(grid, "n_rims"):
            raise TypeError(f"cells.Tissue.from_metric: `grid` must be a grid of the package (a PeriodicGrid or a "
                            f"DiskGrid), got {type(grid).__name__}")
        model = cell_model(grid)  # a domain without a cell model (the tube) is refused by name
        if isinstance(n_cells, bool) or not isinstance(n_cells, (int, np.integer)):
            raise TypeError(f"cells.Tissue.from_metric: `n_cells` must be an integer, got {n_cells!r}")
        if n_cells < _MIN_CELLS:
            raise ValueError(f"cells.Tissue.from_metric: `n_cells` must be at least {_MIN_CELLS}, got {n_cells}")
        if not (np.isfinite(p0) and p0 > 0):
            raise ValueError(f"cells.Tissue.from_metric: `p0` must be positive, got {p0}")
        _check_rim_tension("cells.Tissue.from_metric", rim_tension)
        g = _metric_on_grid(grid, g)
        iso = isothermal_coordinates(grid, g).map
        tiling, tau, n0, density = model.tile(grid, g, iso, _metric_interpolant(grid, g), int(n_cells), float(p0),
                                              rim_tension)
        return cls(tiling, tau, float(n0), float(p0), grid, g, iso, density, rim_tension)

    @property
    def bounded(self) -> bool:
        """Whether the tissue has a rim (its cell model's ``n_rims > 0``: a :class:`DiskTiling`)."""
        return cell_model_of_tiling(self.tiling).n_rims > 0

    def with_metric(self, g) -> "Tissue":
        """The same cells (labels and topology) with tensions from another metric `g` (an
        array on :attr:`grid` or a callable of the labels)."""
        g = _metric_on_grid(self.grid, g)
        tau = cell_model_of_tiling(self.tiling).tensions(self.tiling, _metric_interpolant(self.grid, g), self.p0,
                                                         self.rim_tension)
        return dataclasses.replace(self, tensions=tau, metric=g)


class TissueEquilibrium(eqx.Module):
    """A force-balanced tissue (:func:`equilibrium`): the cell equilibrium `cells`
    (:class:`CellEquilibrium`), the cell `centroids` ``(C, 2)``, and the `continuum`
    equilibrium of the same metric and density that started it (or None). On the disk,
    `tiling` is the topology of the equilibrium (the tissue's, after the T1s `t1_events`,
    each ``((p, q), (k, l))``: cells ``p, q`` stopped touching and ``k, l`` started)."""

    cells: CellEquilibrium
    centroids: Float[Array, "C 2"]
    continuum: object = None
    tiling: object = None
    t1_events: tuple = ()

    @property
    def converged(self):
        return self.cells.converged


def _check_tissue(where: str, tissue) -> None:
    """`tissue` a :class:`Tissue` whose tensions are positive and finite (an interface pulls;
    a tension ≤ 0 has no equilibrium), checked on the host before any solve: a one-line
    ``ValueError`` naming the argument."""
    if not isinstance(tissue, Tissue):
        raise TypeError(f"{where}: `tissue` must be a cells.Tissue (cells.Tissue.from_metric), got "
                        f"{type(tissue).__name__}")
    from .._core.validate import is_concrete

    if not is_concrete(tissue.tensions):  # traced (a gradient through the cells): the caller's to check
        return
    tau = np.asarray(tissue.tensions, float)
    bad = np.flatnonzero(~(np.isfinite(tau) & (tau > 0)))
    if bad.size:
        k = int(bad[0])
        raise ValueError(f"{where}: `tissue.tensions` must be positive and finite (an interface pulls): {bad.size} "
                         f"of {tau.size} are not, e.g. interface {k} = {tau[k]:g}")
    _check_rim_tension(where, tissue.rim_tension)


def _check_rim_tension(where: str, rim_tension) -> None:
    if rim_tension is None or callable(rim_tension):
        return
    r = np.asarray(rim_tension, float)
    if not np.all(np.isfinite(r) & (r > 0)):
        raise ValueError(f"{where}: `rim_tension` must be positive and finite (the rim edges pull), got min "
                         f"{np.nanmin(r) if np.any(np.isfinite(r)) else r.ravel()[0]:g}")


def equilibrium(tissue: Tissue, material: Material | None = None, *, box=None, start: str = "continuum",
                force_tol: float | None = None, max_steps: int = 20000, edge_core: float | None = None, rim: str = "free",
                rim_position=None, throw: bool = True, **keywords) -> TissueEquilibrium:
    """The ATN equilibrium of `tissue` (paper, "Discrete theory: 2d tension networks"):
    vertex positions and periods minimising ``Σ τ_ij ℓ_ij + Σ_i W(A_i)``, with the continuum's
    equation of state: that of `material` (a :class:`~activesolid_jax.Material`, whose `p0`
    must be the tissue's; the keywords ``bulk_modulus=`` or ``eos=`` are a shorthand for
    ``Material(bulk_modulus=..., p0=tissue.p0)``). See
    :func:`periodic_equilibrium` for `box`, `force_tol` (default :func:`default_force_tol`), `max_steps`,
    `edge_core`, `throw`.

    `start`: ``"continuum"`` (default) solves the continuum equilibrium of the same metric and
    density first (:func:`activesolid_jax.equilibrium`) and starts the cells from its map at
    their labels, a layout within the discretisation error of the answer, so that Newton
    needs no descent; ``"reference"`` starts from the isothermal reference, scaled to the
    reference density.

    `edge_core` (:func:`energy`): default 0 on the periodic cell and ``1e-3`` on the disk.
    There the lattice, clipped against the rim, has a few near-square tension quadrilaterals
    (opposite angles summing to nearly 180°), whose interface wants a length near zero, of
    either sign; the core makes that a smooth minimum (an interface below 5% of the mean is
    also flipped where that lowers the energy, `t1_events`).

    On the disk (module docs of :mod:`._disk`), `rim`:

    - ``"free"``: the rim edges pull with their tension; the continuum solve has the matching
      rim cable, ``Free(line_tension=Γ)`` with ``Γ(θ)`` the rim edges' tension at their angles.
    - ``"clamped"``: the rim vertices are held at `rim_position` (complex, one per rim node of
      the grid, ``(n_theta,)``, or a callable of the Lagrangian angle θ; default the rim of
      the isothermal reference scaled to the reference area ``π``), and the continuum solve
      has ``Clamped(rim_position)``.
    - a condition of the rim family: ``asj.Free(line_tension=Γ, bending=K)`` (a positive Γ is
      the rim edges' tension; K a bending cable on the rim vertices, docs/theory.md "Cells on
      the disk") or ``asj.Clamped(position)``.
    """
    _check_tissue("cells.equilibrium", tissue)
    material = _tissue_material(tissue, material, keywords, "cells.equilibrium")
    if start not in ("continuum", "reference"):
        raise ValueError(f"cells.equilibrium: `start` must be 'continuum' or 'reference', got {start!r}")
    model = cell_model_of_tiling(tissue.tiling)
    edge_core = model.default_edge_core(False, True) if edge_core is None else float(edge_core)
    return model.equilibrium(tissue, material, CellSolve(box, start, force_tol, max_steps, edge_core, rim,
                                                         rim_position, throw))


def _tissue_material(tissue, material, keywords: dict, who: str) -> Material:
    """The :class:`Material` of a cells front door (`material` or the keyword shorthand, with
    the tissue's `p0`), checked at once (:func:`cell_eos`)."""
    material = gather_material(material, keywords, who, defaults={"p0": tissue.p0})
    cell_eos(material, keywords, who, p0=tissue.p0)
    return material


def rim_from_options(grid, options) -> tuple[dict, float | None]:
    """The cells' rim that matches a continuum run with `options` (its ``ActiveSolid.options``):
    ``(keywords of simulate, rim_tension of Tissue.from_metric)``. On a domain without a rim:
    ``({}, None)``. On the disk a clamped rim holds the rim vertices where the continuum's
    ``Clamped`` does; a free rim with a constant cable ``Γ > 0`` gives the cells that rim
    tension (else the default, the tension the metric gives across the rim). A rim condition
    that changes in time is refused (the cells' rim tension is fixed)."""
    return cell_model(grid).rim_from_options(grid, options)


@dataclasses.dataclass(frozen=True)
class CellTrajectory:
    """A quasi-static cell run (:func:`simulate`), on the host (NumPy).

    **Fields:** `times` ``(T,)``; `vertices` ``(T, V, 2)``; `boxes` ``(T, 2, 2)`` (columns the
    physical periods); `centroids` ``(T, C, 2)``; `energy`, `force` (the largest vertex force
    relative to the mean tension) and `shortest` (the shortest interface over the mean) per
    saved time; `t1_count` ``(T,)`` the T1s so far; `labels` ``(C, 2)`` the cells' labels;
    `stop` why the run ended: ``"t_end"``, ``"T1 due"`` (with ``t1=False``: an interface fell
    below the threshold and the topology is kept fixed), ``"not converged"`` or ``"interrupted"``
    (Ctrl-C: the states saved before it); `t1_edges` the
    interfaces due at such a stop; `t1_events` each T1 as ``(t, (p, q), (k, l))``: the cells
    ``p, q`` stopped touching and ``k, l`` started; `tiling` the topology at the last saved time."""

    times: np.ndarray
    vertices: np.ndarray
    boxes: np.ndarray
    centroids: np.ndarray
    energy: np.ndarray
    force: np.ndarray
    shortest: np.ndarray
    labels: np.ndarray
    stop: str
    t1_edges: tuple = ()
    t1_count: np.ndarray | None = None
    t1_events: tuple = ()
    tiling: Tiling | None = None

    @property
    def bounded(self) -> bool:
        """Whether the run's tissue has a rim (on the disk)."""
        return cell_model_of_tiling(self.tiling).n_rims > 0

    def aspect_ratio(self) -> np.ndarray:
        """The tissue's aspect ratio at each saved time, the continuum's measure
        (``grid.aspect_ratio(traj.boundary[k])`` of a continuum run): on the periodic cell the
        ratio ``|P1| / |P2|`` of the periods (the columns of `boxes`); on the disk the
        principal-axis ratio of the area enclosed by the rim vertices (a polygon, counter-clockwise)."""
        return cell_model_of_tiling(self.tiling).aspect_ratio(self)

    @property
    def aspect_label(self) -> str:
        """What :meth:`aspect_ratio` measures (``"|P1|/|P2|"``, ``"of the rim"``)."""
        return cell_model_of_tiling(self.tiling).aspect_label

    def displacement(self, d, box):
        """A displacement `d` between two cells as a figure draws it (the nearest periodic image
        on the periodic cell, `d` itself on the disk)."""
        return cell_model_of_tiling(self.tiling).displacement(d, box)


def simulate(tissue: Tissue, metric: Callable, times, material: Material | None = None, *, t1: bool = True,
             t1_threshold: float = 0.05, edge_core: float | None = None, force_tol: float | None = None,
             max_steps: int = 20000, rim: str = "free", rim_position=None,
             progress: bool = False, **keywords) -> CellTrajectory:
    """Quasi-static tension dynamics of the cells: at each of `times` the tensions follow the
    metric ``metric(ξ, t)`` (a callable of the complex labels and the time returning
    ``(..., 2, 2)``, e.g. ``g(t)`` of a continuum run, whose ``∂t log g = m`` is the active
    tension dynamics of the paper) and the vertices are force-balanced, each solve started
    from the last (the first from the continuum, :func:`equilibrium`).

    **T1s** (`t1=True`): when an interface is shorter than `t1_threshold` times the mean, it
    is a candidate for a flip (:func:`flip_interfaces`, between quasi-static steps, outside
    ``jit``): the new interface, between the two cells that now touch, starts at 1.5 × that
    length and takes its tension from the metric like every other. Each flip is decided on
    its own: it is kept when it lowers the energy with its two vertices relaxed and every
    other vertex held (an exact energy difference of four cells; flips with disjoint cells are
    decided together, shortest interfaces first), and refused otherwise. The kept flips are
    then relaxed together, which lowers the energy further; this is repeated up to three
    times per saved time. An interface at equilibrium above its core length is a local
    minimum that its flip does not lower, so a T1 is kept once the interface has collapsed.
    When the old topology has no equilibrium at the next time (a short interface went through
    zero in between), the short interfaces are flipped and the step solved again: choose
    `times` fine enough that no interface goes from above the threshold to below zero in one.

    Under a growing anisotropy the equilibrium can pass through a window where a shrinking
    interface and its flipped replacement both want a negative length: the minimiser has
    four-fold vertices, where ``τ ℓ`` has a kink. `edge_core` (default ``1e-3`` with T1s, 0
    without; :func:`energy`) smooths the kink so that those states are smooth minima that
    Newton converges to; the flip is then kept once it lowers the energy. With `t1=False`
    the topology is fixed and the run stops when a T1 is due (``stop = "T1 due"``, with a
    warning naming the interfaces and the time). `progress` prints a line per saved time.

    On the disk (a tissue on a :class:`~activesolid_jax.disk.DiskGrid`), `rim` is ``"free"``
    or ``"clamped"`` (the rim vertices stay where the first equilibrium, :func:`equilibrium`
    with the same `rim` and `rim_position`, put them); the interface core is on by default (``1e-3``), and only
    interfaces between two non-rim vertices flip. The saved `boxes` are the identity."""
    _check_tissue("cells.simulate", tissue)
    model = cell_model_of_tiling(tissue.tiling)
    tissue = model.prepare_rim("cells.simulate", tissue, rim, rim_position)
    times = _checked_times(times, metric, t1_threshold)
    run = _CellRun(model, _tissue_material(tissue, material, keywords, "cells.simulate"), (rim, rim_position),
                   (force_tol, max_steps, model.default_edge_core(t1, False) if edge_core is None else float(edge_core)),
                   t1_threshold, int(tissue.tiling.cell_vertices.shape[1]) + 2)
    rec = _CellRecord(tissue)
    stop, due, initial, prev = "t_end", (), None, None
    tis = tissue
    t_wall = _time.perf_counter()
    try:
        for k, t in enumerate(times):
            def metric_t(xi, t=t):
                return metric(xi, t)

            tis, eq = run.solve_at(tis.with_metric(metric_t), initial, prev, float(t), metric_t, t1, rec.events)
            if not bool(eq.converged):
                stop = "not converged"
                warnings.warn(f"cells.simulate: the equilibrium at t = {t:g} did not converge (largest force "
                              f"{float(eq.force):.1e}); the run stops there", stacklevel=2)
                break
            tis, eq, short, mean = run.t1_rounds(tis, eq, float(t), metric_t, 3 if t1 else 0, rec.events)
            if np.any(short < t1_threshold) and not t1:
                stop, due = "T1 due", tuple(int(e) for e in np.flatnonzero(short < t1_threshold))
                warnings.warn(f"cells.simulate: a T1 is due at t = {t:g}: interface(s) {list(due)[:8]} fell below "
                              f"{t1_threshold:g} of the mean length; with t1=False the topology is fixed, so the run "
                              "stops before it", stacklevel=2)
                break
            rec.append(float(t), tis, eq, short)
            initial, prev = (eq.vertices, eq.box), (eq, short, mean)
            if progress:
                print(f"cells.simulate: t = {t:g} ({k + 1}/{times.size}), {len(rec.events)} T1s, shortest interface "
                      f"{short.min():.3f} of the mean, {_time.perf_counter() - t_wall:.1f} s", flush=True)
    except KeyboardInterrupt:  # Ctrl-C: the states saved so far are the result
        stop = "interrupted"
        n = rec.truncate()
        warnings.warn(f"cells.simulate: interrupted; returning the {n} states saved so far", stacklevel=2)
    return rec.trajectory(stop, due)


def _checked_times(times, metric, t1_threshold) -> np.ndarray:
    """The saved times of :func:`simulate` (non-empty, finite, increasing), with its `metric`
    (a callable) and `t1_threshold` (in (0, 1)) checked."""
    times = np.asarray(times, float)
    if times.ndim != 1 or times.size < 1 or not np.all(np.isfinite(times)) or np.any(np.diff(times) <= 0):
        raise ValueError("cells.simulate: `times` must be a non-empty, finite, increasing 1-D sequence")
    if not callable(metric):
        raise TypeError("cells.simulate: `metric` must be a callable (ξ, t) -> g of shape (..., 2, 2)")
    if not (0 < t1_threshold < 1):
        raise ValueError(f"cells.simulate: `t1_threshold` must lie in (0, 1), got {t1_threshold}")
    return times


class _CellRun:
    """What the quasi-static steps of one :func:`simulate` call share: the domain's cell
    model, the material, the solver settings, and the corner padding of the tiling (room for
    T1s without a new program shape)."""

    def __init__(self, model, material, rim_of, solve, threshold, k_pad):
        """`rim_of`: ``(rim, rim_position)``; `solve`: ``(force_tol, max_steps, edge core)``."""
        self.model, self.material, (self.rim, self.rim_position) = model, material, rim_of
        (self.force_tol, self.max_steps, self.core), self.threshold = solve, threshold
        self.k_pad, self.eos = k_pad, material.resolved_eos()

    def relax(self, tis, init, fallback=True):
        # a trial flip gets no L-BFGS fallback: if Newton (and the core continuation) cannot
        # relax it, it is refused, rather than paid for with up to `max_steps` descent steps
        return self.model.relax(tis, init, self.material, rim=self.rim, force_tol=self.force_tol,
                                max_steps=self.max_steps if fallback else _NEAR_START_DESCENT,
                                descent_steps=_NEAR_START_DESCENT, edge_core=self.core)

    def lengths(self, tis, eq):  # on the disk rim edges and the interfaces that end on the rim do not flip
        return self.model.lengths(tis.tiling, eq)

    def flip(self, tis, eq, due, metric_t, new_length):
        return self.model.flip(tis, eq, due, metric_t, new_length, self.k_pad)

    def _kept(self, tis, flipped, t, events):
        events.extend((t, pq, kl) for _, pq, kl in flipped)
        self.k_pad = max(self.k_pad, int(tis.tiling.cell_vertices.shape[1]))

    def solve_at(self, tis, initial, prev, t, metric_t, t1, events):
        """The equilibrium at time `t`: the first from the continuum (:func:`equilibrium`), the
        others from the last state `initial`. When the old topology has none (an interface that
        was shrinking, in `prev`, went through zero), its short interfaces are flipped and the
        step solved again."""
        if initial is None:
            sol = equilibrium(tis, self.material, force_tol=self.force_tol, max_steps=self.max_steps,
                              edge_core=self.core, throw=False, rim=self.rim, rim_position=self.rim_position)
            if sol.tiling is not None and sol.tiling is not tis.tiling:  # the statics flipped some
                tis = dataclasses.replace(tis, tiling=sol.tiling).with_metric(tis.metric)
            return tis, sol.cells
        eq = self.relax(tis, initial)
        if not bool(eq.converged) and t1 and prev is not None and np.any(prev[1] < self.threshold):
            due_prev = np.flatnonzero(prev[1] < self.threshold)
            tis2, init2, flipped = self.flip(tis, prev[0], due_prev[np.argsort(prev[1][due_prev])], metric_t,
                                             1.5 * self.threshold * prev[2])
            if flipped:
                eq2 = self.relax(tis2, init2)
                if bool(eq2.converged):
                    tis, eq = tis2, eq2
                    self._kept(tis, flipped, t, events)
        return tis, eq

    def t1_rounds(self, tis, eq, t, metric_t, rounds, events):
        """Up to `rounds` rounds of T1s at time `t`: each due flip is kept where it lowers the
        energy with its own two vertices relaxed (module ``_t1``), then the kept ones are
        relaxed together, and kept if that lowers the energy. Returns ``(tissue, equilibrium,
        interface lengths / mean, mean)``."""
        short, mean = self.lengths(tis, eq)
        for _ in range(rounds):
            if not np.any(short < self.threshold):
                break
            tis2, r2, flipped = local_t1s(tis, (eq.vertices, eq.box), (self.lengths, self.flip), metric_t,
                                          (self.threshold, 1.5 * self.threshold * mean), (self.eos, self.core))
            if not flipped:
                break
            eq2 = self.relax(tis2, (jnp.asarray(r2), eq.box), fallback=False)
            if not (bool(eq2.converged) and float(eq2.energy) < float(eq.energy)):
                break  # the flip does not relax to a lower energy: keep the old topology
            tis, eq = tis2, eq2
            self._kept(tis, flipped, t, events)
            short, mean = self.lengths(tis, eq)
        return tis, eq, short, mean


class _CellRecord:
    """The saved states of a :func:`simulate` run, and its T1 events."""

    _NAMES = ("vertices", "boxes", "centroids", "energy", "force", "shortest", "t1")

    def __init__(self, tissue):
        self.tissue, self.times, self.events = tissue, [], []
        self.rec = {k: [] for k in self._NAMES}
        self.saved_tiling, self.saved_events = tissue.tiling, 0

    def append(self, t, tis, eq, short):
        r = self.rec
        self.times.append(t)
        r["vertices"].append(np.asarray(eq.vertices))
        r["boxes"].append(np.asarray(eq.box))
        r["centroids"].append(np.asarray(cell_centroids(tis.tiling, eq.vertices, eq.box)))
        r["energy"].append(float(eq.energy))
        r["force"].append(float(eq.force))
        r["shortest"].append(float(short.min()))
        r["t1"].append(len(self.events))
        self.saved_tiling, self.saved_events = tis.tiling, len(self.events)

    def truncate(self) -> int:
        """Drop what an interrupt left half-appended; the number of whole states."""
        n = min([len(self.times)] + [len(v) for v in self.rec.values()])
        del self.times[n:]
        for v in self.rec.values():
            del v[n:]
        if not n:
            self.saved_tiling, self.saved_events = self.tissue.tiling, 0
        del self.events[self.saved_events:]
        return n

    def trajectory(self, stop, due) -> CellTrajectory:
        tissue, rec = self.tissue, self.rec
        V, C = tissue.tiling.n_vertices, tissue.n_cells

        def stack(name, shape):
            return np.stack(rec[name]) if rec[name] else np.zeros((0,) + shape)

        return CellTrajectory(np.asarray(self.times), stack("vertices", (V, 2)), stack("boxes", (2, 2)),
                              stack("centroids", (C, 2)), np.asarray(rec["energy"]), np.asarray(rec["force"]),
                              np.asarray(rec["shortest"]), np.asarray(tissue.tiling.labels), stop, due,
                              np.asarray(rec["t1"], int), tuple(self.events), self.saved_tiling)


def write_tracks(path, trajectory: CellTrajectory, *, length_scale: float = 1.0, time_scale: float = 1.0) -> None:
    """Write the cell centroids of `trajectory` as tracks (one per cell, ``track_id`` the
    cell index) in the CSV that :func:`activesolid_jax.read_tracks` and ``activesolid infer``
    read: columns ``track_id, t, x, y``, positions times `length_scale` and times times
    `time_scale` (e.g. µm per simulation length, minutes per simulation time; the fit is then
    told those units, as for any CSV of tracks). Written atomically (no half-written file)."""
    from .._results.atomic import atomic_path

    if trajectory.times.size == 0:
        raise ValueError("cells.write_tracks: `trajectory` has no saved states")
    for name, v in (("length_scale", length_scale), ("time_scale", time_scale)):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"cells.write_tracks: `{name}` must be positive, got {v}")
    T, C = trajectory.centroids.shape[:2]
    tid = np.repeat(np.arange(C), T)
    t = np.tile(trajectory.times * time_scale, C)
    xy = np.transpose(trajectory.centroids, (1, 0, 2)).reshape(-1, 2) * length_scale
    with atomic_path(path, ".csv") as tmp:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write("track_id,t,x,y\n")
            for row in zip(tid, t, xy[:, 0], xy[:, 1]):
                fh.write(f"{int(row[0])},{float(row[1])!r},{float(row[2])!r},{float(row[3])!r}\n")


def save_trajectory(path, trajectory: CellTrajectory) -> None:
    """Save a :class:`CellTrajectory` to an ``.npz`` file (written atomically), with its T1
    events and the topology at the last saved time; :func:`load_trajectory` reads it back."""
    from .._results.atomic import atomic_path

    tr = trajectory
    arrays = {k: np.asarray(getattr(tr, k)) for k in ("times", "vertices", "boxes", "centroids", "energy", "force",
                                                      "shortest", "labels")}
    arrays["t1_count"] = np.asarray(tr.t1_count if tr.t1_count is not None else np.zeros(tr.times.size, int))
    arrays["t1_edges"] = np.asarray(tr.t1_edges, int)
    arrays["t1_events"] = np.asarray([(t, p, q, k, l) for t, (p, q), (k, l) in tr.t1_events], float).reshape(-1, 5)
    arrays["stop"] = np.asarray(tr.stop)
    if tr.tiling is not None:
        model = cell_model_of_tiling(tr.tiling)
        arrays.update({"tiling_" + k: v for k, v in model.tiling_arrays(tr.tiling).items()})
        arrays["tiling_kind"] = np.asarray(model.name)
    with atomic_path(path, ".npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)



def load_trajectory(path) -> CellTrajectory:
    """Read a :class:`CellTrajectory` written by :func:`save_trajectory`."""
    with np.load(path, allow_pickle=False) as z:
        missing = [k for k in ("times", "vertices", "boxes", "centroids", "stop") if k not in z.files]
        if missing:
            raise ValueError(f"cells.load_trajectory: {path}: not a saved cell trajectory (missing {missing})")
        d = {k: z[k] for k in z.files}
    tiling = None
    if "tiling_edges" in d:  # files of 0.2 and before carry no `tiling_kind` for a periodic tiling
        kind = str(d["tiling_kind"]) if "tiling_kind" in d else "periodic"
        tiling = cell_model_named(kind).tiling_from_arrays(
            {k[len("tiling_"):]: v for k, v in d.items() if k.startswith("tiling_") and k != "tiling_kind"})
    events = tuple((float(t), (int(p), int(q)), (int(k), int(l))) for t, p, q, k, l in d["t1_events"])
    return CellTrajectory(d["times"], d["vertices"], d["boxes"], d["centroids"], d["energy"], d["force"],
                          d["shortest"], d["labels"], str(d["stop"]), tuple(int(e) for e in d["t1_edges"]),
                          d["t1_count"], events, tiling)
