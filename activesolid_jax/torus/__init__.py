"""The torus domain: a periodic cell ``[0, L)²`` of a large tissue, with Fourier spectral
solvers. Importing it registers the domain (see ``activesolid_jax._core.domain``)."""

from ._beltrami import (
    AbstractBeltramiSolver as AbstractBeltramiSolver,
    GMRES as GMRES,
    Neumann as Neumann,
    solve_beltrami as solve_beltrami,
)
from ._domain import TorusDomain as TorusDomain
from ._options import TorusOptions as TorusOptions
from ._equilibrium import TorusEquilibriumSolution as TorusEquilibriumSolution
from ._grid import PeriodicGrid as PeriodicGrid, PeriodicMap as PeriodicMap
from ._linear import (
    TorusLinearSolution as TorusLinearSolution,
    airy_source as airy_source,
    navier_displacement as navier_displacement,
    solve_biharmonic as solve_biharmonic,
)
