"""The cell model of the disk (a :class:`~activesolid_jax.disk.DiskGrid`): a
:class:`DiskTiling` with a free or clamped rim (module docs of :mod:`._disk`), and the
continuum rim condition that matches it (docs/theory.md §4, "Cells and continuum")."""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from .._core.validate import is_concrete

from ..disk._grid import DiskGrid
from ._disk import (DiskTiling, disk_cell_equilibrium, disk_flip_interfaces, disk_label_density, disk_lattice_labels,
                    disk_tensions_from_metric, disk_tiling)
from ._mechanics import cell_centroids, interface_vectors
from ._model import AbstractCellModel, register_cell_model

_DISK_T1_ROUNDS = 4
_DISK_EDGE_CORE = 1e-3
_DISK_T1_THRESHOLD = 0.05  # interior interfaces shorter than this × the mean are flipped when that lowers the energy
_TILING_ARRAYS = ("labels", "ring", "edges", "edge_cells", "cell_vertices", "vertex_cells", "rim_theta")


def _mirror_tension(tissue) -> np.ndarray:
    """The metric's tension across the rim at each rim edge, ``τ_m = p0 |2(ξ_m - ξ_i)|_g`` (the
    rim edges' default tension, whatever `rim_tension` the tissue was given)."""
    E_in = tissue.tiling.interior_edges()
    if tissue.rim_tension is None:
        return np.asarray(tissue.tensions[E_in:])
    return np.asarray(dataclasses.replace(tissue, rim_tension=None).with_metric(tissue.metric).tensions[E_in:])


def rim_line_tension(tissue) -> np.ndarray:
    """The continuum's rim cable ``Γ(θ)`` that matches a disk tissue's free rim, at the grid's
    rim nodes (periodic linear interpolation in the angle of each rim edge's midpoint):
    ``Γ = τ_rim - τ_m/2``, the rim edges' tension less half the metric's tension across the
    rim ``τ_m = p0 |2(ξ_m - ξ_i)|_g`` (the rim edges' default tension, so that the default
    rim is the cable ``τ_m/2``).

    Why half (docs/theory.md "Cells on the disk"): the interfaces of the label tiling are
    normal to the label edges ``d = ξ_j - ξ_i``, and its cells tile the disk, so
    ``Σ_interfaces ℓ |d| n̂⊗n̂ + Σ_rim edges ℓ (|d_m|/2) n̂⊗n̂ = A I`` (the divergence theorem
    on each cell, ``|d_m|/2`` the distance from a ring cell's label to its rim edge). With
    ``τ = p0 |d|``, the tension network's stress is the continuum's, ``p0`` over the area
    ``A``, plus ``(τ_rim - p0|d_m|/2) ℓ t̂⊗t̂`` along the rim: a cable of that tension."""
    til = tissue.tiling
    if not isinstance(til, DiskTiling):
        raise ValueError("cells.rim_line_tension: `tissue` has no rim (a tissue on a DiskGrid has one)")
    th = np.asarray(til.rim_theta)
    mirror = _mirror_tension(tissue)
    tau = np.asarray(tissue.tensions[til.interior_edges():]) - 0.5 * mirror
    if np.any(tau < -1e-12 * mirror.max()):
        raise ValueError(f"cells.rim_line_tension: the rim edges' tension is below half the metric's tension across "
                         f"the rim (by {float(-tau.min()):.3g} at worst): the matching continuum cable would push; "
                         "give the tissue a larger `rim_tension`")
    tau = np.maximum(tau, 0.0)
    mid = np.angle(np.exp(1j * th) + np.exp(1j * np.roll(th, 1)))  # rim edge k joins rim vertices k-1, k
    o = np.argsort(mid)
    return np.interp(np.asarray(tissue.grid.theta), mid[o], tau[o], period=2 * np.pi)


class CellRim(NamedTuple):
    """A disk tissue's rim, resolved (:meth:`DiskCells.resolve_rim`): `kind` ``"free"`` or
    ``"clamped"``, the clamped `position` (or None), the free rim's `bending` stiffness at the
    rim vertices ``(B,)`` and at the grid's rim nodes (for the continuum), or None."""

    kind: str
    position: object = None
    bending: object = None
    bending_grid: object = None


def _at_angles(caller, name, value, theta, grid):
    """A rim datum (a number, one value per rim node of the grid ``(n_theta,)``, or a callable of
    θ) at the angles `theta`, checked finite and ≥ 0."""
    if callable(value):
        v = jnp.asarray(value(jnp.asarray(theta)))
    else:
        v = jnp.asarray(value)
        if v.ndim == 1:
            if v.shape != (grid.n_theta,):
                raise ValueError(f"{caller}: `rim.{name}` must be a number, one value per rim node of the grid "
                                 f"({grid.n_theta},) or a callable of θ, got shape {v.shape}")
            v = jnp.interp(jnp.asarray(theta), grid.theta, v, period=2 * np.pi)
    v = jnp.broadcast_to(v, np.shape(theta)).astype(jnp.result_type(float))
    if is_concrete(v):
        bad = ~np.isfinite(np.asarray(v)) | (np.asarray(v) < 0)
        if np.any(bad):
            raise ValueError(f"{caller}: `rim.{name}` must be finite and ≥ 0, got {np.asarray(v)[bad][0]:g}")
    return v


def _image_area(tissue):
    """The area of the isothermal reference's image of the disk (the shoelace formula on its rim)."""
    zb = np.asarray(tissue.reference.boundary_curve(16 * tissue.grid.n_theta))
    return 0.5 * np.sum(zb.real * np.roll(zb.imag, -1) - np.roll(zb.real, -1) * zb.imag)


def _reference_rim(tissue):
    """The isothermal reference's rim at the grid's rim nodes, scaled to the area ``π``."""
    return jnp.asarray(tissue.reference.boundary()) * np.sqrt(np.pi / _image_area(tissue))


class DiskCells(AbstractCellModel):
    """Cells on the unit disk of labels, with a rim (module docs)."""

    name = "disk"
    tiling_type = DiskTiling
    n_rims = 1
    aspect_label = "of the rim"

    def tile(self, grid, g, iso, metric_at, n_cells, p0, rim_tension):
        """A ring of cells lines the rim and the rim edges close the ring cells
        (:func:`disk_lattice_labels`, :class:`DiskTiling`); ``n0 = C/π``; the continuum's
        density is the cells' own (:func:`disk_label_density`)."""
        labels, ring, _ = disk_lattice_labels(iso, int(n_cells))
        tiling = disk_tiling(labels, ring, embedding=iso)
        tau = disk_tensions_from_metric(tiling, metric_at, p0, rim_tension)
        C = tiling.n_cells
        return tiling, tau, C / np.pi, disk_label_density(tiling, grid)

    def tensions(self, tiling, metric_at, p0, rim_tension):
        return disk_tensions_from_metric(tiling, metric_at, p0, rim_tension)

    def check_rim(self, caller, rim, rim_position):
        if isinstance(rim, CellRim):
            return
        if not isinstance(rim, str):
            if not hasattr(type(rim), "clamps"):
                raise TypeError(f"{caller}: `rim` must be 'free', 'clamped' or a rim condition (asj.Free, "
                                f"asj.Clamped), got {type(rim).__name__}")
            if rim_position is not None:
                raise ValueError(f"{caller}: `rim_position` applies to rim='clamped'; a rim condition carries its own "
                                 "(asj.Clamped(position))")
            return
        if rim not in ("free", "clamped"):
            raise ValueError(f"{caller}: `rim` must be 'free' or 'clamped', got {rim!r}")
        if rim_position is not None and rim != "clamped":
            raise ValueError(f"{caller}: `rim_position` applies to rim='clamped'")

    def prepare_rim(self, caller, tissue, rim, rim_position):
        return self.resolve_rim(caller, tissue, rim, rim_position)[1]

    def resolve_rim(self, caller, tissue, rim, rim_position, tensions=True):
        """``(CellRim, tissue)``: `rim` ``"free"``, ``"clamped"`` or a condition of the rim family
        read by its capabilities (a held rim, ``Clamped(position)``, or a free one,
        ``Free(line_tension, bending)``; docs/theory.md "Cells on the disk"). A free rim means
        what it means on the continuum: its cable ``Γ ≥ 0`` is carried by rim edges of tension
        ``τ_m/2 + Γ`` (at their midpoints' angles; ``τ_m`` the metric's tension across the rim,
        half of which the cut network carries itself, :func:`rim_line_tension`), and its
        `bending` ``K`` is the rim vertices' bending stiffness (:func:`rim_bending_energy`).
        The string ``"free"`` keeps the tissue's own rim tension (default ``τ_m``: the cable
        ``τ_m/2``)."""
        self.check_rim(caller, rim, rim_position)
        if isinstance(rim, CellRim):
            return rim, tissue
        if isinstance(rim, str):
            return CellRim(rim, rim_position), tissue
        if rim.clamps and rim.energy == "clamped":
            return CellRim("clamped", rim.position), tissue
        if rim.clamps or rim.loaded:
            raise ValueError(f"{caller}: the rim condition {type(rim).__name__} has no cell counterpart (a free rim, "
                             "asj.Free(line_tension, bending), or a clamped one, asj.Clamped(position))")
        til, grid = tissue.tiling, tissue.grid
        if tensions:
            th = np.asarray(til.rim_theta)
            mid = np.angle(np.exp(1j * th) + np.exp(1j * np.roll(th, 1)))
            gam = np.asarray(_at_angles(caller, "line_tension", rim.line_tension, mid, grid))
            tau = 0.5 * _mirror_tension(tissue) + gam
            tissue = dataclasses.replace(tissue, rim_tension=tau).with_metric(tissue.metric)
        K = rim.bending
        if is_concrete(K) and not callable(K) and np.all(np.asarray(K) == 0):
            return CellRim("free"), tissue
        Kv = _at_angles(caller, "bending", K, np.asarray(til.rim_theta), grid)
        Kg = _at_angles(caller, "bending", K, np.asarray(grid.theta), grid) if callable(K) or jnp.ndim(K) else K
        return CellRim("free", None, Kv, Kg), tissue

    def default_edge_core(self, t1, statics):
        return _DISK_EDGE_CORE

    def equilibrium(self, tissue, material, how):
        box, start, force_tol, max_steps, edge_core, rim, rim_position, throw = how
        from .. import disk as _disk_domain
        from .._core.statics import equilibrium as continuum_equilibrium
        from ._tissue import _NEAR_START_DESCENT, TissueEquilibrium

        cell_rim, tissue = self.resolve_rim("cells.equilibrium", tissue, rim, rim_position)
        rim, rim_position = cell_rim.kind, cell_rim.position
        grid, til = tissue.grid, tissue.tiling
        if rim == "clamped":
            pos = _reference_rim(tissue) if rim_position is None else rim_position
            if callable(pos):
                pos = pos(np.asarray(grid.theta))
            pos = jnp.asarray(pos)
            if pos.shape != (grid.n_theta,) or not bool(jnp.all(jnp.isfinite(pos))):
                raise ValueError(f"cells.equilibrium: `rim_position` must be finite complex positions, one per rim "
                                 f"node ({grid.n_theta},), got shape {pos.shape}")
            boundary = _disk_domain.Clamped(position=pos)
        else:
            boundary = _disk_domain.Free(line_tension=jnp.asarray(rim_line_tension(tissue)),
                                         bending=0.0 if cell_rim.bending is None else cell_rim.bending_grid)
        vl = til.vertex_labels()
        cont = None
        if start == "continuum" or rim == "clamped":
            cont = continuum_equilibrium(grid, tissue.metric, dataclasses.replace(material, density=tissue.density),
                                         options=_disk_domain.DiskOptions(boundary=boundary), throw=throw)
        if start == "continuum":
            z = cont.w.interpolate(vl[:, 0] + 1j * vl[:, 1])
        else:
            z = tissue.reference.interpolate(vl[:, 0] + 1j * vl[:, 1]) * jnp.sqrt(jnp.pi / jnp.abs(_image_area(tissue)))
        if rim == "clamped":  # the rim vertices exactly on the prescribed rim
            zr = grid.interpolate_boundary(boundary.position, til.rim_theta)
            z = z.at[til.n_triangles:].set(zr)
        r0 = jnp.stack([jnp.real(z), jnp.imag(z)], -1)

        def solve(tis_, init, steps):
            return self.relax(tis_, (init, None), material, rim=cell_rim, force_tol=force_tol,
                              max_steps=steps, descent_steps=_NEAR_START_DESCENT, edge_core=edge_core)

        tis, events = tissue, []
        eq = solve(tis, r0, _NEAR_START_DESCENT)
        for _ in range(_DISK_T1_ROUNDS):
            # the Delaunay triangulation of the lattice is not always the one the tensions favour
            # where it was clipped against the rim: an interface there can want a negative length
            # (Newton then stalls with it at zero). Flip the interior interfaces below the T1
            # threshold and keep the flips where the energy falls (as `simulate` does).
            ell, mean = self.lengths(tis.tiling, eq)
            due = np.flatnonzero(ell < _DISK_T1_THRESHOLD)
            if due.size == 0:
                break
            tis2, init2, flipped = self.flip(tis, eq, due[np.argsort(ell[due])], tis.metric,
                                             1.5 * _DISK_T1_THRESHOLD * mean, None)
            if not flipped:
                break
            eq2 = solve(tis2, init2[0], _NEAR_START_DESCENT)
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

    def relax(self, tissue, initial, material, *, rim, force_tol, max_steps, descent_steps, edge_core):
        # on a clamped rim the rim vertices stay where `initial` puts them
        cell_rim = self.resolve_rim("cells.simulate", tissue, rim, None, tensions=False)[0]
        return disk_cell_equilibrium(tissue.tiling, tissue.tensions, material, n0=tissue.n0, initial=initial[0],
                                     rim=cell_rim.kind, bending=cell_rim.bending, force_tol=force_tol,
                                     max_steps=max_steps, descent_steps=descent_steps, edge_core=edge_core,
                                     throw=False)

    def lengths(self, tiling, eq):
        """Interior interfaces' lengths over the mean (rim edges and interfaces that end on the rim: inf)."""
        ell = np.linalg.norm(np.asarray(interface_vectors(tiling, eq.vertices, eq.box)), axis=-1)
        ends = np.asarray(tiling.edges)
        mean = float(ell.mean())
        rel = ell / mean
        rel[np.any(ends >= tiling.n_triangles, axis=1)] = np.inf
        return rel, mean

    def flip(self, tissue, eq, due, metric_t, new_length, k_pad):
        """:func:`disk_flip_interfaces`, each flipped pair of vertices placed `new_length` apart
        along the line between the two cells that stopped touching; the new interfaces'
        tensions from the metric."""
        old = tissue.tiling
        new, flipped = disk_flip_interfaces(old, due, k_pad)
        if not flipped:
            return tissue, None, []
        r = np.array(eq.vertices)
        cen = np.asarray(cell_centroids(old, eq.vertices, eq.box))
        ends = np.asarray(old.edges)
        for e, (p, q), _ in flipped:
            v0, v1 = (int(x) for x in ends[e])
            mid = 0.5 * (r[v0] + r[v1])
            u = cen[p] - cen[q]
            u = u / np.linalg.norm(u)
            r[v0], r[v1] = mid + 0.5 * new_length * u, mid - 0.5 * new_length * u
        tissue = dataclasses.replace(tissue, tiling=new).with_metric(metric_t)
        return tissue, (jnp.asarray(r), eq.box), flipped

    def rim_from_options(self, grid, options):
        """A clamped rim holds the rim vertices where the continuum's ``Clamped`` does; a free rim
        is the run's own condition, its cable and bending included (:meth:`resolve_rim`: the rim
        edges pull with ``τ_m/2 + Γ``). Other conditions are refused."""
        b = "free" if options is None else options.boundary
        if isinstance(b, str) and b == "free":
            from .._rims.conditions import Free

            return {"rim": Free()}, None
        if b.clamps and b.energy == "clamped":  # a fully held rim
            return {"rim": "clamped", "rim_position": b.position}, None
        if not b.clamps and not b.loaded:  # a free rim, with its cable
            return {"rim": b}, None
        raise ValueError(f"cells: the run's rim condition {b!r} has no cell counterpart (a free rim with a constant "
                         "cable, or a clamped rim)")

    def aspect_ratio(self, trajectory):
        """The principal-axis ratio of the area enclosed by the rim vertices (a polygon)."""
        from .._design.losses import curve_aspect_ratio

        T = trajectory.tiling.n_triangles
        rim = trajectory.vertices[:, T:, 0] + 1j * trajectory.vertices[:, T:, 1]
        return np.asarray([float(curve_aspect_ratio(jnp.asarray(z))) for z in rim])

    def displacement(self, d, box):
        return d

    def tiling_arrays(self, tiling):
        out = {k: np.asarray(getattr(tiling, k)) for k in _TILING_ARRAYS}
        out["n_vertices"] = np.asarray(tiling.n_vertices)
        return out

    def tiling_from_arrays(self, arrays):
        return DiskTiling(n_vertices=int(arrays["n_vertices"]), **{k: jnp.asarray(arrays[k]) for k in _TILING_ARRAYS})


DISK_CELLS = register_cell_model(DiskGrid, DiskCells())
