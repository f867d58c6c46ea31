"""activesolid_jax: a JAX-differentiable simulator of active solids.

Implements the continuum theory of "Emergent Elasticity and Quasiconformal Flow
in Active Solids" (Claussen, Brauns, Shraiman): tension metric ``g`` → isothermal
reference ``z`` (Beltrami solve) → force-balanced configuration ``w``.
"""

import importlib.metadata

from ._beltrami import (
    AbstractBeltramiSolver as AbstractBeltramiSolver,
    BeltramiSolution as BeltramiSolution,
    GMRES as GMRES,
    Neumann as Neumann,
    beltrami_flow as beltrami_flow,
    conformal_factor as conformal_factor,
    isothermal_coordinates as isothermal_coordinates,
    solve_beltrami as solve_beltrami,
)
from ._bases import (
    AbstractRateBasis as AbstractRateBasis,
    BoundRate as BoundRate,
    FourierRate as FourierRate,
    ZernikeRate as ZernikeRate,
    squash_shear as squash_shear,
)
from ._design import (
    DesignResult as DesignResult,
    DesignState as DesignState,
    design as design,
    load_design_state as load_design_state,
    save_design_state as save_design_state,
)
from ._disk import DiskGrid as DiskGrid, DiskMap as DiskMap
from ._errors import (
    ConfigError as ConfigError,
    ConvergenceError as ConvergenceError,
    ResolutionError as ResolutionError,
    ResolutionWarning as ResolutionWarning,
    SimulationError as SimulationError,
)
from ._disk_modes import (
    AbstractDiskSolver as AbstractDiskSolver,
    DenseCollocation as DenseCollocation,
    KrylovCollocation as KrylovCollocation,
)
from ._losses import (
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
from ._examples import (
    FlowInference as FlowInference,
    ShapeDesign as ShapeDesign,
    convergent_extension as convergent_extension,
    shape_aspect_ratio as shape_aspect_ratio,
)
from ._disk_equilibrium import (
    AbstractBoundary as AbstractBoundary,
    Clamped as Clamped,
    DiskEquilibriumSolution as DiskEquilibriumSolution,
    DiskLinearSolution as DiskLinearSolution,
    Free as Free,
    Mixed as Mixed,
    StressTraction as StressTraction,
    Traction as Traction,
    airy_disk as airy_disk,
    airy_stress_disk as airy_stress_disk,
    conformal_isogonal_decomposition as conformal_isogonal_decomposition,
    linear_disk_equilibrium as linear_disk_equilibrium,
    linear_stress as linear_stress,
)
from ._disk_beltrami import (
    DiskNormalization as DiskNormalization,
    disk_normalization as disk_normalization,
    greens_flow as greens_flow,
    harmonic_extension as harmonic_extension,
    log_conformal_factor as log_conformal_factor,
)
from ._dynamics import (
    ActiveSolid as ActiveSolid,
    Fields as Fields,
    Trajectory as Trajectory,
    derive_fields as derive_fields,
    eulerian_qc_rate as eulerian_qc_rate,
    integrate as integrate,
    load_trajectory as load_trajectory,
    rate_from_complex as rate_from_complex,
    save_trajectory as save_trajectory,
    shear_rate_tensor as shear_rate_tensor,
    simulate as simulate,
)
from ._io import (
    load_trajectory_netcdf as load_trajectory_netcdf,
    save_trajectory_netcdf as save_trajectory_netcdf,
    trajectory_from_dataset as trajectory_from_dataset,
    trajectory_to_dataset as trajectory_to_dataset,
)
from ._sweep import sweep as sweep, sweep_cache_size as sweep_cache_size
from ._equilibrium import EquilibriumSolution as EquilibriumSolution, equilibrium as equilibrium
from ._geometry import (
    beltrami_coefficient as beltrami_coefficient,
    complex_components as complex_components,
    gaussian_curvature as gaussian_curvature,
    jacobian_from_wirtinger as jacobian_from_wirtinger,
    metric_from_beltrami as metric_from_beltrami,
    pullback as pullback,
    tensor_from_complex as tensor_from_complex,
)
from ._grid import PeriodicGrid as PeriodicGrid
from ._linear import (
    LinearSolution as LinearSolution,
    airy_source as airy_source,
    airy_stress as airy_stress,
    linear_equilibrium as linear_equilibrium,
    navier_displacement as navier_displacement,
    solve_biharmonic as solve_biharmonic,
)
from ._maps import PeriodicMap as PeriodicMap
from ._stress import (
    LinearEOS as LinearEOS,
    cauchy_stress as cauchy_stress,
    physical_density as physical_density,
    pressure as pressure,
    tension_energy_density as tension_energy_density,
    total_stress as total_stress,
)

try:
    __version__ = importlib.metadata.version("activesolid_jax")
except importlib.metadata.PackageNotFoundError:  # running from a source tree
    __version__ = "0.1.0"
