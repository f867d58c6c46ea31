"""Cells: a differentiable active tension network (ATN) of polygonal cells, the discrete
model that the continuum coarse-grains (paper, "Discrete theory: 2d tension networks" and the
"rectangular foam" appendix), on the periodic cell and on the disk (a free or clamped rim).
Tilings are built on the host (the Delaunay triangulation of the cell labels and its dual);
energy, stress and equilibrium are JAX. The front doors are written against
:class:`AbstractCellModel`, one registered per domain that has cells (:func:`cell_model`)."""

from ._coarse import (
    CoarseFields as CoarseFields,
    cell_adjacency_metrics as cell_adjacency_metrics,
    cell_label_density as cell_label_density,
    cell_tension_metrics as cell_tension_metrics,
    coarse_grain as coarse_grain,
)
from ._disk import (
    DiskTiling as DiskTiling,
    disk_cell_equilibrium as disk_cell_equilibrium,
    disk_label_density as disk_label_density,
    disk_lattice_density as disk_lattice_density,
    disk_lattice_labels as disk_lattice_labels,
    disk_tensions_from_metric as disk_tensions_from_metric,
    disk_tiling as disk_tiling,
)
from ._disk_model import (
    DiskCells as DiskCells,
    rim_line_tension as rim_line_tension,
)
from ._mechanics import (
    CellEquilibrium as CellEquilibrium,
    affine_fit as affine_fit,
    batchelor_stress as batchelor_stress,
    cell_areas as cell_areas,
    cell_centroids as cell_centroids,
    energy as energy,
    interface_vectors as interface_vectors,
    layout_from_map as layout_from_map,
    periodic_equilibrium as periodic_equilibrium,
    tensions_from_metric as tensions_from_metric,
)
from ._model import (
    AbstractCellModel as AbstractCellModel,
    cell_model as cell_model,
    register_cell_model as register_cell_model,
)
from ._periodic_model import PeriodicCells as PeriodicCells
from ._sampling import (
    isothermal_lattice_labels as isothermal_lattice_labels,
    lattice_density as lattice_density,
)
from ._tissue import (
    CellTrajectory as CellTrajectory,
    Tissue as Tissue,
    TissueEquilibrium as TissueEquilibrium,
    equilibrium as equilibrium,
    load_trajectory as load_trajectory,
    metric_path as metric_path,
    rim_from_options as rim_from_options,
    save_trajectory as save_trajectory,
    simulate as simulate,
    write_tracks as write_tracks,
)
from ._tiling import (
    Tiling as Tiling,
    flip_interfaces as flip_interfaces,
    tiling_from_triangles as tiling_from_triangles,
    periodic_tiling as periodic_tiling,
    rectangular_foam as rectangular_foam,
    triangular_lattice_labels as triangular_lattice_labels,
)
