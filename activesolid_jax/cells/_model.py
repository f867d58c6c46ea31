"""The cell model behind the domain interface: what a domain's cell tiling provides.

The front doors of :mod:`activesolid_jax.cells` (:class:`Tissue`, :func:`equilibrium`,
:func:`simulate`, :func:`save_trajectory`, ...) are written once, against
:class:`AbstractCellModel`. Each domain that has a cell model registers one instance for its
grid class and its tiling class (:func:`register_cell_model`): the periodic cell
(:class:`~activesolid_jax.PeriodicGrid`, a :class:`Tiling`) and the disk
(:class:`~activesolid_jax.disk.DiskGrid`, a :class:`DiskTiling`). A domain without one (the
tube) is refused by name (:func:`cell_model`), as the domain interface refuses an unknown grid.
"""

from __future__ import annotations

import abc
from typing import ClassVar, NamedTuple

import numpy as np


class CellSolve(NamedTuple):
    """The settings of one :func:`activesolid_jax.cells.equilibrium` call, as the domain's
    cell model receives them (the front door's keywords)."""

    box: object
    start: str
    force_tol: float | None
    max_steps: int
    edge_core: float
    rim: str
    rim_position: object
    throw: bool


class AbstractCellModel(abc.ABC):
    """The tiling, mechanics and T1s of cells on one domain (module docs)."""

    name: ClassVar[str]
    """The tiling kind, as written to a saved trajectory (``tiling_kind``)."""
    tiling_type: ClassVar[type]
    n_rims: ClassVar[int]
    """How many rims the tissue has (as ``grid.n_rims``)."""
    aspect_label: ClassVar[str]
    """What :meth:`aspect_ratio` measures, for a figure's legend."""

    @abc.abstractmethod
    def tile(self, grid, g, iso, metric_at, n_cells: int, p0: float, rim_tension) -> tuple:
        """``(tiling, tensions, n0, density)`` of about `n_cells` cells laid out regularly in the
        isothermal frame `iso` of `g` (see :meth:`Tissue.from_metric`)."""

    @abc.abstractmethod
    def tensions(self, tiling, metric_at, p0: float, rim_tension):
        """The interfaces' tensions ``τ_ij = p0 |ξ_j - ξ_i|_g`` of `tiling` from the metric."""

    def check_rim(self, caller: str, rim: str, rim_position) -> None:
        """Refuse a rim condition this tissue cannot carry (by default: any but a free rim)."""
        if not isinstance(rim, str):
            raise ValueError(f"{caller}: `rim` applies to a tissue with a rim (on a DiskGrid)")
        if rim not in ("free", "clamped"):
            raise ValueError(f"{caller}: `rim` must be 'free' or 'clamped', got {rim!r}")
        if rim != "free" or rim_position is not None:
            raise ValueError(f"{caller}: `rim` and `rim_position` apply to a tissue with a rim (on a DiskGrid)")

    def prepare_rim(self, caller: str, tissue, rim, rim_position):
        """`tissue` ready for a run with `rim` (checked; on the disk a free rim's line tension
        becomes the rim edges' tension)."""
        if not isinstance(rim, str):
            raise ValueError(f"{caller}: `rim` applies to a tissue with a rim (on a DiskGrid)")
        self.check_rim(caller, rim, rim_position)
        return tissue

    @abc.abstractmethod
    def default_edge_core(self, t1: bool, statics: bool) -> float:
        """The interface core of :func:`energy` when the caller gives none."""

    @abc.abstractmethod
    def equilibrium(self, tissue, material, how: CellSolve):
        """:func:`activesolid_jax.cells.equilibrium` on this domain (a :class:`TissueEquilibrium`)."""

    @abc.abstractmethod
    def relax(self, tissue, initial, material, *, rim, force_tol, max_steps, descent_steps, edge_core):
        """The cell equilibrium of `tissue` from the layout ``initial = (vertices, box)``, no
        error on failure (the quasi-static step of :func:`simulate`)."""

    @abc.abstractmethod
    def lengths(self, tiling, eq) -> tuple[np.ndarray, float]:
        """``(ℓ / mean ℓ, mean ℓ)`` of the interfaces that may flip (the others: ``inf``)."""

    @abc.abstractmethod
    def flip(self, tissue, eq, due, metric_t, new_length: float, k_pad):
        """Flip the `due` interfaces of the equilibrium `eq`: ``(tissue, initial, flipped)``
        with the new tissue's tensions from `metric_t`, the new vertices `new_length` apart."""

    def rim_from_options(self, grid, options) -> tuple[dict, float | None]:
        """The cells' rim matching a continuum run with `options`: ``(keywords of simulate,
        rim_tension)``; none on a domain without a rim."""
        return {}, None

    @abc.abstractmethod
    def aspect_ratio(self, trajectory) -> np.ndarray:
        """The tissue's aspect ratio at each saved time, the continuum's measure."""

    @abc.abstractmethod
    def displacement(self, d, box):
        """The displacement `d` between two cell centroids as drawn (the nearest image on a
        periodic cell)."""

    @abc.abstractmethod
    def tiling_arrays(self, tiling) -> dict:
        """The tiling as named arrays (``save_trajectory``), without the ``tiling_`` prefix."""

    @abc.abstractmethod
    def tiling_from_arrays(self, arrays: dict):
        """The inverse of :meth:`tiling_arrays`."""


_BY_GRID: dict[type, AbstractCellModel] = {}
_BY_TILING: dict[type, AbstractCellModel] = {}
_BY_NAME: dict[str, AbstractCellModel] = {}


def register_cell_model(grid_type: type, model: AbstractCellModel) -> AbstractCellModel:
    """Register `model` as the cell model of the grids of `grid_type` and of its tilings."""
    _BY_GRID[grid_type] = model
    _BY_TILING[model.tiling_type] = model
    _BY_NAME[model.name] = model
    return model


def _registered() -> str:
    return ", ".join(sorted(f"{t.__name__} ({m.name})" for t, m in _BY_GRID.items()))


def cell_model(grid) -> AbstractCellModel:
    """The cell model of `grid`'s domain; a ``ValueError`` naming the domain if it has none."""
    for cls in type(grid).__mro__:
        if cls in _BY_GRID:
            return _BY_GRID[cls]
    raise ValueError(f"cells: the cell model has no tiling of a {type(grid).__name__}; it tiles {_registered()}")


def cell_model_of_tiling(tiling) -> AbstractCellModel:
    """The cell model whose tilings `tiling` is one of."""
    for cls in type(tiling).__mro__:
        if cls in _BY_TILING:
            return _BY_TILING[cls]
    raise TypeError(f"cells: {type(tiling).__name__} is not a tiling of a registered cell model ({_registered()})")


def cell_model_named(name: str) -> AbstractCellModel:
    """The cell model whose saved ``tiling_kind`` is `name`."""
    try:
        return _BY_NAME[name]
    except KeyError:
        raise ValueError(f"cells: unknown tiling kind {name!r} (known: {sorted(_BY_NAME)})") from None
