"""activesolid_jax: a JAX-differentiable simulator of active solids.

Implements the continuum theory of "Emergent Elasticity and Quasiconformal Flow
in Active Solids" (Claussen, Brauns, Shraiman): tension metric ``g`` → isothermal
reference ``z`` (Beltrami solve) → force-balanced configuration ``w``.
"""

import importlib.metadata

from ._xla import configure as _configure_xla

_configure_xla()  # before JAX's CPU backend starts: see _xla (the thread-pool deadlock)

from . import disk as disk, torus as torus, tube as tube  # the domains (importing them registers them)
from ._dynamics.bases import (
    AbstractRateBasis as AbstractRateBasis,
    BoundRate as BoundRate,
    squash_shear as squash_shear,
)
from ._design.design import (
    DesignResult as DesignResult,
    DesignState as DesignState,
    design as design,
    load_design_state as load_design_state,
    save_design_state as save_design_state,
)
from ._core.domain import (
    AbstractDomain as AbstractDomain,
    AbstractGrid as AbstractGrid,
    AbstractMap as AbstractMap,
    AbstractOptions as AbstractOptions,
    grid_from_metadata as grid_from_metadata,
)
from ._dynamics.dynamics import (
    ActiveSolid as ActiveSolid,
    Fields as Fields,
    derive_fields as derive_fields,
    integrate as integrate,
    map_velocity as map_velocity,
    rate_from_complex as rate_from_complex,
    shear_rate_tensor as shear_rate_tensor,
)
from ._dynamics.runs import (
    Trajectory as Trajectory,
    eulerian_qc_rate as eulerian_qc_rate,
    load_trajectory as load_trajectory,
    save_trajectory as save_trajectory,
    simulate as simulate,
)
from ._dynamics.progress import (
    AbstractProgressMeter as AbstractProgressMeter,
    NoProgressMeter as NoProgressMeter,
    TextProgressMeter as TextProgressMeter,
    TqdmProgressMeter as TqdmProgressMeter,
)
from ._errors import (
    CommandError as CommandError,
    ConfigError as ConfigError,
    DataError as DataError,
    FitError as FitError,
    ConvergenceError as ConvergenceError,
    ResolutionError as ResolutionError,
    ResolutionWarning as ResolutionWarning,
    SimulationError as SimulationError,
)
from ._dynamics.examples import (
    convergent_extension as convergent_extension,
    shape_aspect_ratio as shape_aspect_ratio,
)
from ._core.geometry import (
    beltrami_coefficient as beltrami_coefficient,
    complex_components as complex_components,
    gaussian_curvature as gaussian_curvature,
    jacobian_from_wirtinger as jacobian_from_wirtinger,
    metric_from_beltrami as metric_from_beltrami,
    pullback as pullback,
    tensor_from_complex as tensor_from_complex,
)
from ._inference.inference import FitHistory as FitHistory, InferenceResult as InferenceResult
from ._inference.velocity_fit import VelocityInference as VelocityInference
from ._inference.track_fit import TrackInference as TrackInference
from ._inference.observed import (
    ObservedTracks as ObservedTracks,
    ObservedVelocities as ObservedVelocities,
)
from ._results.io import (
    load_trajectory_netcdf as load_trajectory_netcdf,
    save_trajectory_netcdf as save_trajectory_netcdf,
    trajectory_from_dataset as trajectory_from_dataset,
    trajectory_to_dataset as trajectory_to_dataset,
)
from ._inference.lsq import (
    LMState as LMState,
    levenberg_marquardt as levenberg_marquardt,
)
from ._design.losses import (
    area_centroid as area_centroid,
    bean_curve as bean_curve,
    boundary_error as boundary_error,
    boundary_loss as boundary_loss,
    curve_aspect_ratio as curve_aspect_ratio,
    ellipse_curve as ellipse_curve,
    field_loss as field_loss,
    landmark_loss as landmark_loss,
    rigid_align as rigid_align,
    upsample_closed_curve as upsample_closed_curve,
)
from ._inference.observations import (
    Tracks as Tracks,
    Units as Units,
    calibrate as calibrate,
    read_tracks as read_tracks,
)
from ._inference.outlines import Outline as Outline, read_outline as read_outline
from ._inference.piv import PIVField as PIVField, read_piv as read_piv
from ._inference.screening import (
    ScreeningReport as ScreeningReport,
    screen_tracks as screen_tracks,
)
from ._core.solutions import (
    BeltramiSolution as BeltramiSolution,
    EquilibriumSolution as EquilibriumSolution,
    LinearSolution as LinearSolution,
)
from ._core.statics import (
    beltrami_flow as beltrami_flow,
    conformal_factor as conformal_factor,
    equilibrium as equilibrium,
    isothermal_coordinates as isothermal_coordinates,
    linear_equilibrium as linear_equilibrium,
)
from ._core.stress import (
    LinearEOS as LinearEOS,
    Material as Material,
    airy_stress as airy_stress,
    cauchy_stress as cauchy_stress,
    physical_density as physical_density,
    pressure as pressure,
    tension_energy_density as tension_energy_density,
    total_stress as total_stress,
)
from ._distributed.distributed import connect as connect
from ._distributed.sweep import sweep as sweep, sweep_cache_size as sweep_cache_size
from .disk import (
    AbstractBoundary as AbstractBoundary,
    AbstractDiskSolver as AbstractDiskSolver,
    Clamped as Clamped,
    DenseCollocation as DenseCollocation,
    DiskEquilibriumSolution as DiskEquilibriumSolution,
    DiskGrid as DiskGrid,
    DiskLinearSolution as DiskLinearSolution,
    DiskMap as DiskMap,
    DiskNormalization as DiskNormalization,
    DiskOptions as DiskOptions,
    Free as Free,
    KrylovCollocation as KrylovCollocation,
    Mixed as Mixed,
    OutlineMap as OutlineMap,
    StressTraction as StressTraction,
    Traction as Traction,
    airy_disk as airy_disk,
    conformal_isogonal_decomposition as conformal_isogonal_decomposition,
    disk_normalization as disk_normalization,
    greens_flow as greens_flow,
    harmonic_extension as harmonic_extension,
    linear_stress as linear_stress,
    log_conformal_factor as log_conformal_factor,
    riemann_map as riemann_map,
)
from ._rims.diagnosis import RimDiagnosis as RimDiagnosis, diagnose_disk as diagnose_disk
from .disk._bases import ZernikeRate as ZernikeRate
from .disk._examples import ShapeDesign as ShapeDesign
from .torus import (
    GMRES as GMRES,
    AbstractBeltramiSolver as AbstractBeltramiSolver,
    Neumann as Neumann,
    PeriodicGrid as PeriodicGrid,
    PeriodicMap as PeriodicMap,
    TorusEquilibriumSolution as TorusEquilibriumSolution,
    TorusLinearSolution as TorusLinearSolution,
    TorusOptions as TorusOptions,
    airy_source as airy_source,
    navier_displacement as navier_displacement,
    solve_beltrami as solve_beltrami,
    solve_biharmonic as solve_biharmonic,
)
from .tube import TubeGrid as TubeGrid, TubeMap as TubeMap, TubeOptions as TubeOptions
from .torus._bases import FourierRate as FourierRate
from .torus._examples import FlowInference as FlowInference

try:
    __version__ = importlib.metadata.version("activesolid_jax")
except importlib.metadata.PackageNotFoundError:  # running from a source tree
    __version__ = "0.2.0"
