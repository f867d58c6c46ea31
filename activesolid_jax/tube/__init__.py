"""The tube domain: a tissue on a cylinder, periodic around the circumference (``ξ1``) and
bounded by two rims along its axis (``ξ2``); Fourier × Chebyshev collocation solvers
(docs/theory.md "The tube"). Its rims take the one family of rim conditions
(``asj.Free`` is ``asj.tube.Free``)."""

from ._beltrami import tube_isothermal as tube_isothermal
from ._domain import TubeDomain as TubeDomain
from ._grid import TubeGrid as TubeGrid, TubeMap as TubeMap
from ._options import TubeOptions as TubeOptions
from ._solutions import TubeEquilibriumSolution as TubeEquilibriumSolution
from ._rims import (
    AbstractRim as AbstractRim,
    Clamped as Clamped,
    Free as Free,
    Mixed as Mixed,
    Traction as Traction,
)
from ._linear import TubeLinearSolution as TubeLinearSolution, airy_periodic as airy_periodic
from ._bases import TubeRate as TubeRate
from ._tracks import unwrap_around as unwrap_around, unwrap_tracks as unwrap_tracks
from ._plot import plot_cylinder as plot_cylinder, plot_tube_state as plot_tube_state
