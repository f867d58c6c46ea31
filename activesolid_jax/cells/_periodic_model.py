"""The cell model of the periodic cell (the torus, a :class:`~activesolid_jax.PeriodicGrid`):
a :class:`Tiling` of the Lagrangian period with free or imposed physical periods (docs/theory.md
§4, "Cells and continuum")."""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np

from ..torus._grid import PeriodicGrid
from ._mechanics import cell_centroids, interface_vectors, layout_from_map, periodic_equilibrium, tensions_from_metric
from ._model import AbstractCellModel, register_cell_model
from ._sampling import isothermal_lattice_labels, lattice_density
from ._tiling import Tiling, flip_interfaces, periodic_tiling

_MIN_NX, _MIN_NY = 3, 4  # the smallest lattice whose periodic Delaunay triangulation is simple
_TILING_ARRAYS = ("labels", "edges", "edge_shift", "edge_cells", "edge_cell_shift", "cell_vertices", "cell_shift",
                  "vertex_cells", "vertex_cell_shift")


class PeriodicCells(AbstractCellModel):
    """Cells on the periodic cell ``[0, L)²`` (module docs)."""

    name = "periodic"
    tiling_type = Tiling
    n_rims = 0
    aspect_label = "|P1|/|P2|"

    def tile(self, grid, g, iso, metric_at, n_cells, p0, rim_tension):
        """An ``nx × ny`` triangular lattice in the isothermal frame, ``ny`` even, with ``nx·ny``
        the nearest such product to `n_cells` that keeps it near-equilateral; at least 3 × 4."""
        if rim_tension is not None:
            raise ValueError("cells.Tissue.from_metric: `rim_tension` applies to a tissue with a rim (a DiskGrid)")
        P1, P2 = (complex(p) for p in iso.periods)
        aspect = abs(P2.imag * P1.real - P2.real * P1.imag) / abs(P1) ** 2  # height / width of the period
        nx = max(_MIN_NX, round(math.sqrt(n_cells * math.sqrt(3) / (2 * aspect))))
        ny = max(_MIN_NY, 2 * round(n_cells / nx / 2))
        labels, per = isothermal_lattice_labels(iso, nx, ny)
        tiling = periodic_tiling(labels, per, embedding=iso)
        tau = tensions_from_metric(tiling, metric_at, p0)
        L = float(grid.length)
        return tiling, tau, tiling.n_cells / (L * L), lattice_density(iso)

    def tensions(self, tiling, metric_at, p0, rim_tension):
        return tensions_from_metric(tiling, metric_at, p0)

    def default_edge_core(self, t1, statics):
        return 0.0 if statics else (1e-3 if t1 else 0.0)

    def equilibrium(self, tissue, material, how):
        box, start, force_tol, max_steps, edge_core, rim, rim_position, throw = how
        from .._core.statics import equilibrium as continuum_equilibrium
        from ._tissue import _NEAR_START_DESCENT, TissueEquilibrium

        self.check_rim("cells.equilibrium", rim, rim_position)
        cont = None
        if start == "continuum":
            cont = continuum_equilibrium(tissue.grid, tissue.metric, dataclasses.replace(material, density=tissue.density),
                                         throw=throw)
            initial = layout_from_map(tissue.tiling, cont.w)
        else:
            initial = layout_from_map(tissue.tiling, tissue.reference, n0=tissue.n0)
        eq = periodic_equilibrium(tissue.tiling, tissue.tensions, material, n0=tissue.n0, box=box, initial=initial,
                                  force_tol=force_tol, max_steps=max_steps,
                                  descent_steps=_NEAR_START_DESCENT, edge_core=edge_core, throw=throw)
        return TissueEquilibrium(eq, cell_centroids(tissue.tiling, eq.vertices, eq.box), cont)

    def relax(self, tissue, initial, material, *, rim, force_tol, max_steps, descent_steps, edge_core):
        return periodic_equilibrium(tissue.tiling, tissue.tensions, material, n0=tissue.n0, initial=initial,
                                    force_tol=force_tol, max_steps=max_steps,
                                    descent_steps=descent_steps, edge_core=edge_core, throw=False)

    def lengths(self, tiling, eq):
        ell = np.linalg.norm(np.asarray(interface_vectors(tiling, eq.vertices, eq.box)), axis=-1)
        return ell / ell.mean(), float(ell.mean())

    def flip(self, tissue, eq, due, metric_t, new_length, k_pad):
        """:func:`flip_interfaces`, each flipped pair of vertices placed `new_length` apart about
        the old interface's midpoint, along the line between the two cells that stopped touching."""
        old = tissue.tiling
        new, flipped = flip_interfaces(old, due, k_pad)
        if not flipped:
            return tissue, None, []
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
        tissue = dataclasses.replace(tissue, tiling=new).with_metric(metric_t)
        return tissue, (jnp.asarray(r), eq.box), flipped

    def aspect_ratio(self, trajectory):
        """``|P1| / |P2|``, the ratio of the physical periods (the columns of `boxes`)."""
        b = np.asarray(trajectory.boxes)
        return np.linalg.norm(b[:, :, 0], axis=-1) / np.linalg.norm(b[:, :, 1], axis=-1)

    def displacement(self, d, box):
        return d - box @ np.round(np.linalg.inv(box) @ d)

    def tiling_arrays(self, tiling):
        out = {k: np.asarray(getattr(tiling, k)) for k in _TILING_ARRAYS if getattr(tiling, k) is not None}
        out["period"] = np.asarray(tiling.period, float)
        out["n_vertices"] = np.asarray(tiling.n_vertices)
        return out

    def tiling_from_arrays(self, arrays):
        kw = {k: jnp.asarray(arrays[k]) if k in arrays else None for k in _TILING_ARRAYS}
        return Tiling(period=tuple(float(x) for x in arrays["period"]), n_vertices=int(arrays["n_vertices"]), **kw)


PERIODIC_CELLS = register_cell_model(PeriodicGrid, PeriodicCells())
