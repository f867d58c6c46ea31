"""The disk domain: a tissue on the Lagrangian unit disk with a free, loaded or clamped
boundary, Fourier–Chebyshev collocation solvers. Importing it registers the domain (see
``activesolid_jax._core.domain``)."""

from ._beltrami import (
    DiskNormalization as DiskNormalization,
    disk_normalization as disk_normalization,
    greens_flow as greens_flow,
    harmonic_extension as harmonic_extension,
    log_conformal_factor as log_conformal_factor,
)
from ._domain import DiskDomain as DiskDomain
from ._options import DiskOptions as DiskOptions
from ._equilibrium import AbstractBoundary as AbstractBoundary, Clamped as Clamped, Free as Free, Mixed as Mixed, StressTraction as StressTraction, Traction as Traction
from ._linear_theory import airy_disk as airy_disk, conformal_isogonal_decomposition as conformal_isogonal_decomposition, linear_stress as linear_stress
from ._solutions import DiskEquilibriumSolution as DiskEquilibriumSolution, DiskLinearSolution as DiskLinearSolution
from ._grid import DiskGrid as DiskGrid, DiskMap as DiskMap
from ._riemann import OutlineMap as OutlineMap, riemann_map as riemann_map
from ._modes import (
    AbstractDiskSolver as AbstractDiskSolver,
    DenseCollocation as DenseCollocation,
    KrylovCollocation as KrylovCollocation,
)
