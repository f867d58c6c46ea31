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
import math
import time as _time
import warnings
from typing import Callable

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._mechanics import (CellEquilibrium, cell_centroids, interface_vectors, layout_from_map, periodic_equilibrium,
                         tensions_from_metric)
from .._stress import resolve_eos
from ._sampling import isothermal_lattice_labels, lattice_density
from ._t1 import local_t1s
from ._tiling import Tiling, periodic_tiling

_MIN_NX, _MIN_NY = 3, 4  # the smallest lattice whose periodic Delaunay triangulation is simple
# L-BFGS steps before Newton from a start near the answer (the continuum's layout, the last
# saved state); the full descent follows only if Newton then fails
_NEAR_START_DESCENT = 20


def _metric_on_grid(grid, g, name="g"):
    from .._validate import check_metric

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
        from .._statics import isothermal_coordinates

        try:
            bounded = grid.n_rims > 0
        except AttributeError:
            raise TypeError(f"cells.Tissue.from_metric: `grid` must be a grid of the package (a PeriodicGrid or a "
                            f"DiskGrid), got {type(grid).__name__}") from None
        if isinstance(n_cells, bool) or not isinstance(n_cells, (int, np.integer)):
            raise TypeError(f"cells.Tissue.from_metric: `n_cells` must be an integer, got {n_cells!r}")
        if n_cells < _MIN_NX * _MIN_NY:
            raise ValueError(f"cells.Tissue.from_metric: `n_cells` must be at least {_MIN_NX * _MIN_NY}, got {n_cells}")
        if not (np.isfinite(p0) and p0 > 0):
            raise ValueError(f"cells.Tissue.from_metric: `p0` must be positive, got {p0}")
        if rim_tension is not None and not bounded:
            raise ValueError("cells.Tissue.from_metric: `rim_tension` applies to a tissue with a rim (a DiskGrid)")
        g = _metric_on_grid(grid, g)
        iso = isothermal_coordinates(grid, g).map
        if bounded:
            from ._disk import disk_lattice_density, disk_lattice_labels, disk_tensions_from_metric, disk_tiling

            labels, ring, spacing = disk_lattice_labels(iso, int(n_cells))
            tiling = disk_tiling(labels, ring, embedding=iso)
            tau = disk_tensions_from_metric(tiling, _metric_interpolant(grid, g), p0, rim_tension)
            C = tiling.n_cells
            return cls(tiling, tau, C / np.pi, float(p0), grid, g, iso, disk_lattice_density(iso, spacing, C),
                       rim_tension)
        P1, P2 = (complex(p) for p in iso.periods)
        aspect = abs(P2.imag * P1.real - P2.real * P1.imag) / abs(P1) ** 2  # height / width of the period
        nx = max(_MIN_NX, round(math.sqrt(n_cells * math.sqrt(3) / (2 * aspect))))
        ny = max(_MIN_NY, 2 * round(n_cells / nx / 2))
        labels, per = isothermal_lattice_labels(iso, nx, ny)
        tiling = periodic_tiling(labels, per, embedding=iso)
        tau = tensions_from_metric(tiling, _metric_interpolant(grid, g), p0)
        L = float(grid.length)
        return cls(tiling, tau, tiling.n_cells / (L * L), float(p0), grid, g, iso, lattice_density(iso))

    @property
    def bounded(self) -> bool:
        """Whether the tissue has a rim (a :class:`DiskTiling`)."""
        from ._disk import DiskTiling

        return isinstance(self.tiling, DiskTiling)

    def with_metric(self, g) -> "Tissue":
        """The same cells (labels and topology) with tensions from another metric `g` (an
        array on :attr:`grid` or a callable of the labels)."""
        g = _metric_on_grid(self.grid, g)
        if self.bounded:
            from ._disk import disk_tensions_from_metric

            tau = disk_tensions_from_metric(self.tiling, _metric_interpolant(self.grid, g), self.p0, self.rim_tension)
        else:
            tau = tensions_from_metric(self.tiling, _metric_interpolant(self.grid, g), self.p0)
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


def equilibrium(tissue: Tissue, *, bulk_modulus=None, eos=None, box=None, start: str = "continuum",
                force_tol: float = 1e-9, max_steps: int = 20000, edge_core: float | None = None, rim: str = "free",
                rim_position=None, throw: bool = True) -> TissueEquilibrium:
    """The ATN equilibrium of `tissue` (paper, "Discrete theory: 2d tension networks"):
    vertex positions and periods minimising ``Σ τ_ij ℓ_ij + Σ_i W(A_i)``, with the continuum's
    equation of state (`bulk_modulus` or `eos`, ``p0`` of the tissue). See
    :func:`periodic_equilibrium` for `box`, `force_tol`, `max_steps`, `edge_core`, `throw`.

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
    """
    from .._statics import equilibrium as continuum_equilibrium

    if start not in ("continuum", "reference"):
        raise ValueError(f"cells.equilibrium: `start` must be 'continuum' or 'reference', got {start!r}")
    if tissue.bounded:
        return _disk_equilibrium(tissue, bulk_modulus, eos, start, force_tol, max_steps,
                                 _DISK_EDGE_CORE if edge_core is None else float(edge_core), rim, rim_position, throw)
    edge_core = 0.0 if edge_core is None else float(edge_core)
    if rim != "free" or rim_position is not None:
        raise ValueError("cells.equilibrium: `rim` and `rim_position` apply to a tissue with a rim (on a DiskGrid)")
    cont = None
    if start == "continuum":
        cont = continuum_equilibrium(tissue.grid, tissue.metric, density=tissue.density, bulk_modulus=bulk_modulus,
                                     eos=eos, p0=tissue.p0, throw=throw)
        initial = layout_from_map(tissue.tiling, cont.w)
    else:
        initial = layout_from_map(tissue.tiling, tissue.reference, n0=tissue.n0)
    eq = periodic_equilibrium(tissue.tiling, tissue.tensions, n0=tissue.n0, bulk_modulus=bulk_modulus, eos=eos,
                              p0=tissue.p0, box=box, initial=initial, force_tol=force_tol, max_steps=max_steps,
                              descent_steps=_NEAR_START_DESCENT, edge_core=edge_core, throw=throw)
    return TissueEquilibrium(eq, cell_centroids(tissue.tiling, eq.vertices, eq.box), cont)


def rim_line_tension(tissue: Tissue) -> np.ndarray:
    """The rim edges' tension of a disk tissue as a line tension ``Γ(θ)`` at the grid's rim
    nodes (periodic linear interpolation in the angle of each rim edge's midpoint): the
    continuum's rim cable that matches the cells' free rim."""
    til = tissue.tiling
    th = np.asarray(til.rim_theta)
    tau = np.asarray(tissue.tensions[til.interior_edges():])
    mid = np.angle(np.exp(1j * th) + np.exp(1j * np.roll(th, 1)))  # rim edge k joins rim vertices k-1, k
    o = np.argsort(mid)
    return np.interp(np.asarray(tissue.grid.theta), mid[o], tau[o], period=2 * np.pi)


def rim_from_options(grid, options) -> tuple[dict, float | None]:
    """The cells' rim that matches a continuum run with `options` (its ``ActiveSolid.options``):
    ``(keywords of simulate, rim_tension of Tissue.from_metric)``. On a domain without a rim:
    ``({}, None)``. A clamped rim holds the rim vertices where the continuum's ``Clamped`` does;
    a free rim with a constant cable ``Γ > 0`` gives the cells that rim tension (else the
    default, the tension the metric gives across the rim). A rim condition that changes in time
    is refused (the cells' rim tension is fixed)."""
    if grid.n_rims == 0:
        return {}, None
    from .. import disk as _disk_domain

    b = "free" if options is None else options.boundary
    if isinstance(b, _disk_domain.Clamped):
        return {"rim": "clamped", "rim_position": b.position}, None
    if isinstance(b, _disk_domain.Free):
        gam = np.asarray(b.line_tension, float)
        if gam.ndim == 0 and float(gam) > 0:
            return {"rim": "free"}, float(gam)
        return {"rim": "free"}, None
    if isinstance(b, str) and b == "free":
        return {"rim": "free"}, None
    raise ValueError(f"cells: the run's rim condition {b!r} has no cell counterpart (a free rim with a constant "
                     "cable, or a clamped rim)")


def _reference_rim(tissue: Tissue):
    """The isothermal reference's rim at the grid's rim nodes, scaled to the area ``π``."""
    return jnp.asarray(tissue.reference.boundary()) * np.sqrt(np.pi / _image_area(tissue))


def _disk_equilibrium(tissue, bulk_modulus, eos, start, force_tol, max_steps, edge_core, rim, rim_position, throw):
    from .. import disk as _disk_domain
    from .._statics import equilibrium as continuum_equilibrium
    from ._disk import disk_cell_equilibrium

    if rim not in ("free", "clamped"):
        raise ValueError(f"cells.equilibrium: `rim` must be 'free' or 'clamped', got {rim!r}")
    grid, til = tissue.grid, tissue.tiling
    if rim == "clamped":
        pos = _reference_rim(tissue) if rim_position is None else rim_position
        if callable(pos):
            pos = pos(np.asarray(grid.theta))
        pos = jnp.asarray(pos)
        if pos.shape != (grid.n_theta,) or not bool(jnp.all(jnp.isfinite(pos))):
            raise ValueError(f"cells.equilibrium: `rim_position` must be finite complex positions, one per rim node "
                             f"({grid.n_theta},), got shape {pos.shape}")
        boundary = _disk_domain.Clamped(position=pos)
    else:
        if rim_position is not None:
            raise ValueError("cells.equilibrium: `rim_position` applies to rim='clamped'")
        boundary = _disk_domain.Free(line_tension=jnp.asarray(rim_line_tension(tissue)))
    vl = til.vertex_labels()
    cont = None
    if start == "continuum" or rim == "clamped":
        cont = continuum_equilibrium(grid, tissue.metric, density=tissue.density, bulk_modulus=bulk_modulus, eos=eos,
                                     p0=tissue.p0, options=_disk_domain.DiskOptions(boundary=boundary),
                                     throw=throw)
    if start == "continuum":
        z = cont.w.interpolate(vl[:, 0] + 1j * vl[:, 1])
    else:
        z = tissue.reference.interpolate(vl[:, 0] + 1j * vl[:, 1]) * jnp.sqrt(jnp.pi / jnp.abs(_image_area(tissue)))
    if rim == "clamped":  # the rim vertices exactly on the prescribed rim
        zr = grid.interpolate_boundary(boundary.position, til.rim_theta)
        z = z.at[til.n_triangles:].set(zr)
    r0 = jnp.stack([jnp.real(z), jnp.imag(z)], -1)

    def solve(tis_, init, steps):
        return disk_cell_equilibrium(tis_.tiling, tis_.tensions, n0=tis_.n0, initial=init, rim=rim,
                                     bulk_modulus=bulk_modulus, eos=eos, p0=tis_.p0, force_tol=force_tol,
                                     max_steps=steps, descent_steps=_NEAR_START_DESCENT, edge_core=edge_core,
                                     throw=False)

    tis, events = tissue, []
    eq = solve(tis, r0, _NEAR_START_DESCENT)
    for _ in range(_DISK_T1_ROUNDS):
        # the Delaunay triangulation of the lattice is not always the one the tensions favour
        # where it was clipped against the rim: an interface there can want a negative length
        # (Newton then stalls with it at zero). Flip the interior interfaces below the T1
        # threshold and keep the flips where the energy falls (as `simulate` does).
        ell, mean = _disk_lengths(tis.tiling, eq)
        due = np.flatnonzero(ell < _DISK_T1_THRESHOLD)
        if due.size == 0:
            break
        tis2, init2, flipped = _flip_due_disk(tis, eq, due[np.argsort(ell[due])], 1.5 * _DISK_T1_THRESHOLD * mean)
        if not flipped:
            break
        eq2 = solve(tis2, init2, _NEAR_START_DESCENT)
        if not (np.isfinite(float(eq2.energy)) and float(eq2.energy) < float(eq.energy)
                and (bool(eq2.converged) or not bool(eq.converged))):
            break
        tis, eq = tis2, eq2
        events.extend((pq, kl) for _, pq, kl in flipped)
    if not bool(eq.converged) and int(max_steps) > _NEAR_START_DESCENT:
        eq = solve(tis, eq.vertices, int(max_steps))
    if throw and not bool(eq.converged):
        from .._errors import ConvergenceError

        raise ConvergenceError(f"cells.equilibrium: the disk tissue did not converge: largest force "
                               f"{float(eq.force):.1e} (relative to the mean tension), {len(events)} T1s")
    return TissueEquilibrium(eq, cell_centroids(tis.tiling, eq.vertices, eq.box),
                             cont if start == "continuum" else None, tis.tiling, tuple(events))


_DISK_T1_ROUNDS = 4
_DISK_EDGE_CORE = 1e-3
_DISK_T1_THRESHOLD = 0.05  # interior interfaces shorter than this × the mean are flipped when that lowers the energy


def _disk_lengths(tiling, eq):
    """Interior interfaces' lengths over the mean (rim edges and interfaces that end on the rim: inf), and the mean."""
    ell = np.linalg.norm(np.asarray(interface_vectors(tiling, eq.vertices, eq.box)), axis=-1)
    ends = np.asarray(tiling.edges)
    mean = float(ell.mean())
    rel = ell / mean
    rel[np.any(ends >= tiling.n_triangles, axis=1)] = np.inf
    return rel, mean


def _flip_due_disk(tis, eq, due, new_length, k_pad=None):
    """:func:`_flip_due` on a disk tiling: flip, place each flipped pair of vertices
    `new_length` apart along the line between the two cells that stopped touching, and take
    the new interfaces' tensions from the metric."""
    from ._disk import disk_flip_interfaces

    old = tis.tiling
    new, flipped = disk_flip_interfaces(old, due, k_pad)
    if not flipped:
        return tis, None, []
    r = np.array(eq.vertices)
    cen = np.asarray(cell_centroids(old, eq.vertices, eq.box))
    ends = np.asarray(old.edges)
    for e, (p, q), _ in flipped:
        v0, v1 = (int(x) for x in ends[e])
        mid = 0.5 * (r[v0] + r[v1])
        u = cen[p] - cen[q]
        u = u / np.linalg.norm(u)
        r[v0], r[v1] = mid + 0.5 * new_length * u, mid - 0.5 * new_length * u
    tis = dataclasses.replace(tis, tiling=new).with_metric(tis.metric)
    return tis, jnp.asarray(r), flipped


def _image_area(tissue):
    """The area of the isothermal reference's image of the disk (the shoelace formula on its rim)."""
    zb = np.asarray(tissue.reference.boundary_curve(16 * tissue.grid.n_theta))
    return 0.5 * np.sum(zb.real * np.roll(zb.imag, -1) - np.roll(zb.real, -1) * zb.imag)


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
        """Whether the run is on the disk (a tiling with a rim)."""
        from ._disk import DiskTiling

        return isinstance(self.tiling, DiskTiling)

    def aspect_ratio(self) -> np.ndarray:
        """The tissue's aspect ratio at each saved time, the continuum's measure
        (``grid.aspect_ratio(traj.boundary[k])`` of a continuum run): on the periodic cell the
        ratio ``|P1| / |P2|`` of the periods (the columns of `boxes`); on the disk the
        principal-axis ratio of the area enclosed by the rim vertices (a polygon, counter-clockwise)."""
        if self.bounded:
            from .._losses import curve_aspect_ratio

            T = self.tiling.n_triangles
            rim = self.vertices[:, T:, 0] + 1j * self.vertices[:, T:, 1]
            return np.asarray([float(curve_aspect_ratio(jnp.asarray(z))) for z in rim])
        b = np.asarray(self.boxes)
        return np.linalg.norm(b[:, :, 0], axis=-1) / np.linalg.norm(b[:, :, 1], axis=-1)


def _flip_due(tis: Tissue, eq: CellEquilibrium, due, metric_t, k_pad, new_length):
    """Flip the `due` interfaces (:func:`flip_interfaces`) and place each flipped pair of
    vertices `new_length` apart about the old interface's midpoint, along the line between the
    two cells that stopped touching; returns ``(tissue, initial layout, flipped)``."""
    from ._tiling import flip_interfaces

    old = tis.tiling
    new, flipped = flip_interfaces(old, due, k_pad)
    if not flipped:
        return tis, None, []
    r = np.array(eq.vertices)
    box = np.asarray(eq.box)
    d = np.asarray(interface_vectors(old, eq.vertices, eq.box))
    cen = np.asarray(cell_centroids(old, eq.vertices, eq.box))
    ends = np.asarray(old.edges)
    vc, vs = np.asarray(new.vertex_cells), np.asarray(new.vertex_cell_shift)
    for e, (p, q), _ in flipped:
        v0, v1 = (int(x) for x in ends[e])
        mid = r[v0] + 0.5 * d[e]
        # the images of p and q in v0's frame (their label shifts in the new triangles)
        sp = vs[v0][list(vc[v0]).index(p)]
        sq = vs[v1][list(vc[v1]).index(q)]
        u = (cen[p] + box @ sp) - (cen[q] + box @ sq)
        u = u / np.linalg.norm(u)
        r[v0], r[v1] = mid + 0.5 * new_length * u, mid - 0.5 * new_length * u
    tis = dataclasses.replace(tis, tiling=new).with_metric(metric_t)
    return tis, (jnp.asarray(r), eq.box), flipped


def simulate(tissue: Tissue, metric: Callable, times, *, bulk_modulus=None, eos=None, t1: bool = True,
             t1_threshold: float = 0.05, edge_core: float | None = None, force_tol: float = 1e-9,
             max_steps: int = 20000, rim: str = "free", rim_position=None,
             progress: bool = False) -> CellTrajectory:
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
    minimum that its flip does not lower, so a T1 is kept once the interface has collapsed. When the old topology has no equilibrium at the next time (a short
    interface went through zero in between), the interfaces that were short are flipped and
    the step solved again. Choose `times` fine enough that an interface does not go from
    above the threshold to below zero in one step.

    Under a growing anisotropy the equilibrium can pass through a window where a shrinking
    interface and its flipped replacement both want a negative length: the minimiser has
    four-fold vertices, where ``τ ℓ`` has a kink. `edge_core` (default ``1e-3`` with T1s, 0
    without; :func:`energy`) smooths the kink so that those states are smooth minima that
    Newton converges to; the flip is then kept once it lowers the energy. With `t1=False` the topology is fixed and the run stops when a T1 is due
    (``stop = "T1 due"``, with a warning naming the interfaces and the time). `progress`
    prints one line per saved time.

    On the disk (a tissue on a :class:`~activesolid_jax.disk.DiskGrid`), `rim` is ``"free"``
    or ``"clamped"`` (the rim vertices stay where the first equilibrium, :func:`equilibrium`
    with the same `rim` and `rim_position`, put them); the interface core is on by default (``1e-3``), and only
    interfaces between two non-rim vertices flip. The saved `boxes` are the identity."""
    if rim not in ("free", "clamped"):
        raise ValueError(f"cells.simulate: `rim` must be 'free' or 'clamped', got {rim!r}")
    if rim != "free" and not tissue.bounded:
        raise ValueError("cells.simulate: `rim` applies to a tissue with a rim (on a DiskGrid)")
    if rim_position is not None and rim != "clamped":
        raise ValueError("cells.simulate: `rim_position` applies to rim='clamped'")
    times = np.asarray(times, float)
    if times.ndim != 1 or times.size < 1 or not np.all(np.isfinite(times)) or np.any(np.diff(times) <= 0):
        raise ValueError("cells.simulate: `times` must be a non-empty, finite, increasing 1-D sequence")
    if not callable(metric):
        raise TypeError("cells.simulate: `metric` must be a callable (ξ, t) -> g of shape (..., 2, 2)")
    if not (0 < t1_threshold < 1):
        raise ValueError(f"cells.simulate: `t1_threshold` must lie in (0, 1), got {t1_threshold}")
    rec = {k: [] for k in ("vertices", "boxes", "centroids", "energy", "force", "shortest", "t1")}
    stop, due, initial, kept, events, prev = "t_end", (), None, [], [], None
    k_pad = int(tissue.tiling.cell_vertices.shape[1]) + 2  # room for T1s without a new program shape
    bounded = tissue.bounded
    core = (1e-3 if (t1 or bounded) else 0.0) if edge_core is None else float(edge_core)
    tis = tissue
    saved_tiling, saved_events = tissue.tiling, 0
    eos_r = resolve_eos(eos, bulk_modulus, tissue.p0)
    t_wall = _time.perf_counter()

    def relax(tis_, init, fallback=True):
        # a trial flip gets no L-BFGS fallback: if Newton (and the core continuation) cannot
        # relax it, it is refused, rather than paid for with up to `max_steps` descent steps
        steps = max_steps if fallback else _NEAR_START_DESCENT
        if bounded:  # on a clamped rim the rim vertices stay where the first solve put them
            from ._disk import disk_cell_equilibrium

            return disk_cell_equilibrium(tis_.tiling, tis_.tensions, n0=tis_.n0, initial=init[0], rim=rim,
                                         bulk_modulus=bulk_modulus, eos=eos, p0=tis_.p0, force_tol=force_tol,
                                         max_steps=steps, descent_steps=_NEAR_START_DESCENT, edge_core=core,
                                         throw=False)
        return periodic_equilibrium(tis_.tiling, tis_.tensions, n0=tis_.n0, bulk_modulus=bulk_modulus, eos=eos,
                                    p0=tis_.p0, initial=init, force_tol=force_tol, max_steps=steps,
                                    descent_steps=_NEAR_START_DESCENT, edge_core=core, throw=False)

    def lengths(tis_, eq_):
        if bounded:  # rim edges and the interfaces that end on the rim do not flip
            return _disk_lengths(tis_.tiling, eq_)
        ell = np.linalg.norm(np.asarray(interface_vectors(tis_.tiling, eq_.vertices, eq_.box)), axis=-1)
        return ell / ell.mean(), float(ell.mean())

    def flip(tis_, eq_, due_, metric_t, new_length):
        if bounded:
            tis2, r2, flipped_ = _flip_due_disk(tis_, eq_, due_, new_length, k_pad)  # tis_ has metric_t
            return tis2, (None if r2 is None else (r2, eq_.box)), flipped_
        return _flip_due(tis_, eq_, due_, metric_t, k_pad, new_length)

    def first(tis_):
        sol = equilibrium(tis_, bulk_modulus=bulk_modulus, eos=eos, force_tol=force_tol, max_steps=max_steps,
                          edge_core=core, throw=False,
                          **({"rim": rim, "rim_position": rim_position} if bounded else {}))
        if bounded and sol.tiling is not None and sol.tiling is not tis_.tiling:  # the statics flipped some
            tis_ = dataclasses.replace(tis_, tiling=sol.tiling).with_metric(tis_.metric)
        return tis_, sol.cells

    try:
        for k, t in enumerate(times):
            def metric_t(xi, t=t):
                return metric(xi, t)

            tis = tis.with_metric(metric_t)
            if initial is None:
                tis, eq = first(tis)
            else:
                eq = relax(tis, initial)
            if not bool(eq.converged) and t1 and prev is not None and np.any(prev[1] < t1_threshold):
                # an interface that was shrinking has gone through zero since the last state: this
                # topology has no equilibrium left; flip the short ones of the last state and solve again
                due_prev = np.flatnonzero(prev[1] < t1_threshold)
                tis2, init2, flipped = flip(tis, prev[0], due_prev[np.argsort(prev[1][due_prev])], metric_t,
                                            1.5 * t1_threshold * prev[2])
                if flipped:
                    eq2 = relax(tis2, init2)
                    if bool(eq2.converged):
                        tis, eq = tis2, eq2
                        events.extend((float(t), pq, kl) for _, pq, kl in flipped)
                        k_pad = max(k_pad, int(tis.tiling.cell_vertices.shape[1]))
            if not bool(eq.converged):
                stop = "not converged"
                warnings.warn(f"cells.simulate: the equilibrium at t = {t:g} did not converge (largest force "
                              f"{float(eq.force):.1e}); the run stops there", stacklevel=2)
                break
            short, mean = lengths(tis, eq)
            for _ in range(3 if t1 else 0):
                if not np.any(short < t1_threshold):
                    break
                # each due flip is kept where it lowers the energy with its own two vertices
                # relaxed (module _t1), then the kept ones are relaxed together
                tis2, r2, flipped = local_t1s(tis, eq.vertices, eq.box, lengths, flip, metric_t, t1_threshold,
                                              1.5 * t1_threshold * mean, eos_r, core)
                if not flipped:
                    break
                eq2 = relax(tis2, (jnp.asarray(r2), eq.box), fallback=False)
                if not (bool(eq2.converged) and float(eq2.energy) < float(eq.energy)):
                    break  # the flip does not relax to a lower energy: keep the old topology
                tis, eq = tis2, eq2
                events.extend((float(t), pq, kl) for _, pq, kl in flipped)
                k_pad = max(k_pad, int(tis.tiling.cell_vertices.shape[1]))
                short, mean = lengths(tis, eq)
            if np.any(short < t1_threshold) and not t1:
                stop, due = "T1 due", tuple(int(e) for e in np.flatnonzero(short < t1_threshold))
                warnings.warn(f"cells.simulate: a T1 is due at t = {t:g}: interface(s) {list(due)[:8]} fell below "
                              f"{t1_threshold:g} of the mean length; with t1=False the topology is fixed, so the run "
                              "stops before it", stacklevel=2)
                break
            kept.append(t)
            rec["vertices"].append(np.asarray(eq.vertices))
            rec["boxes"].append(np.asarray(eq.box))
            rec["centroids"].append(np.asarray(cell_centroids(tis.tiling, eq.vertices, eq.box)))
            rec["energy"].append(float(eq.energy))
            rec["force"].append(float(eq.force))
            rec["shortest"].append(float(short.min()))
            rec["t1"].append(len(events))
            initial = (eq.vertices, eq.box)
            prev = (eq, short, mean)
            saved_tiling, saved_events = tis.tiling, len(events)
            if progress:
                print(f"cells.simulate: t = {t:g} ({k + 1}/{times.size}), {len(events)} T1s, shortest interface "
                      f"{short.min():.3f} of the mean, {_time.perf_counter() - t_wall:.1f} s", flush=True)
    except KeyboardInterrupt:  # Ctrl-C: the states saved so far are the result
        stop = "interrupted"
        n = min([len(kept)] + [len(v) for v in rec.values()])
        del kept[n:]
        for v in rec.values():
            del v[n:]
        tis = dataclasses.replace(tis, tiling=saved_tiling) if n else tissue
        del events[saved_events if n else 0:]
        warnings.warn(f"cells.simulate: interrupted; returning the {n} states saved so far", stacklevel=2)

    V, C = tissue.tiling.n_vertices, tissue.n_cells

    def stack(name, shape):
        return np.stack(rec[name]) if rec[name] else np.zeros((0,) + shape)

    return CellTrajectory(np.asarray(kept), stack("vertices", (V, 2)), stack("boxes", (2, 2)),
                          stack("centroids", (C, 2)), np.asarray(rec["energy"]), np.asarray(rec["force"]),
                          np.asarray(rec["shortest"]), np.asarray(tissue.tiling.labels), stop, due,
                          np.asarray(rec["t1"], int), tuple(events), tis.tiling)


def write_tracks(path, trajectory: CellTrajectory, *, length_scale: float = 1.0, time_scale: float = 1.0) -> None:
    """Write the cell centroids of `trajectory` as tracks (one per cell, ``track_id`` the
    cell index) in the CSV that :func:`activesolid_jax.read_tracks` and ``activesolid infer``
    read: columns ``track_id, t, x, y``, positions times `length_scale` and times times
    `time_scale` (e.g. µm per simulation length, minutes per simulation time; the fit is then
    told those units, as for any CSV of tracks). Written atomically (no half-written file)."""
    from .._atomic import atomic_path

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


_DISK_TILING_ARRAYS = ("labels", "ring", "edges", "edge_cells", "cell_vertices", "vertex_cells", "rim_theta")
_TILING_ARRAYS = ("labels", "edges", "edge_shift", "edge_cells", "edge_cell_shift", "cell_vertices", "cell_shift",
                  "vertex_cells", "vertex_cell_shift")


def save_trajectory(path, trajectory: CellTrajectory) -> None:
    """Save a :class:`CellTrajectory` to an ``.npz`` file (written atomically), with its T1
    events and the topology at the last saved time; :func:`load_trajectory` reads it back."""
    from .._atomic import atomic_path

    tr = trajectory
    arrays = {k: np.asarray(getattr(tr, k)) for k in ("times", "vertices", "boxes", "centroids", "energy", "force",
                                                      "shortest", "labels")}
    arrays["t1_count"] = np.asarray(tr.t1_count if tr.t1_count is not None else np.zeros(tr.times.size, int))
    arrays["t1_edges"] = np.asarray(tr.t1_edges, int)
    arrays["t1_events"] = np.asarray([(t, p, q, k, l) for t, (p, q), (k, l) in tr.t1_events], float).reshape(-1, 5)
    arrays["stop"] = np.asarray(tr.stop)
    from ._disk import DiskTiling

    if isinstance(tr.tiling, DiskTiling):
        for k in _DISK_TILING_ARRAYS:
            arrays["tiling_" + k] = np.asarray(getattr(tr.tiling, k))
        arrays["tiling_kind"] = np.asarray(_DISK_TILING_KIND)
        arrays["tiling_n_vertices"] = np.asarray(tr.tiling.n_vertices)
    elif tr.tiling is not None:
        for k in _TILING_ARRAYS:
            v = getattr(tr.tiling, k)
            if v is not None:
                arrays["tiling_" + k] = np.asarray(v)
        arrays["tiling_period"] = np.asarray(tr.tiling.period, float)
        arrays["tiling_n_vertices"] = np.asarray(tr.tiling.n_vertices)
    with atomic_path(path, ".npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)


_DISK_TILING_KIND = "disk"  # a file's `tiling_kind` of a DiskTiling (a periodic tiling has none)


def load_trajectory(path) -> CellTrajectory:
    """Read a :class:`CellTrajectory` written by :func:`save_trajectory`."""
    with np.load(path, allow_pickle=False) as z:
        missing = [k for k in ("times", "vertices", "boxes", "centroids", "stop") if k not in z.files]
        if missing:
            raise ValueError(f"cells.load_trajectory: {path}: not a saved cell trajectory (missing {missing})")
        d = {k: z[k] for k in z.files}
    tiling = None
    if "tiling_kind" in d and str(d["tiling_kind"]) == _DISK_TILING_KIND:
        from ._disk import DiskTiling

        tiling = DiskTiling(n_vertices=int(d["tiling_n_vertices"]),
                            **{k: jnp.asarray(d["tiling_" + k]) for k in _DISK_TILING_ARRAYS})
    elif "tiling_edges" in d:
        kw = {k: jnp.asarray(d["tiling_" + k]) if "tiling_" + k in d else None for k in _TILING_ARRAYS}
        tiling = Tiling(period=tuple(float(x) for x in d["tiling_period"]), n_vertices=int(d["tiling_n_vertices"]), **kw)
    events = tuple((float(t), (int(p), int(q)), (int(k), int(l))) for t, p, q, k, l in d["t1_events"])
    return CellTrajectory(d["times"], d["vertices"], d["boxes"], d["centroids"], d["energy"], d["force"],
                          d["shortest"], d["labels"], str(d["stop"]), tuple(int(e) for e in d["t1_edges"]),
                          d["t1_count"], events, tiling)
