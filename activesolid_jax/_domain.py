"""The domain interface: what every Lagrangian domain (torus, disk, …) provides.

The torus and the disk are implemented behind three abstractions, each domain in its own
subpackage (``activesolid_jax.torus``, ``activesolid_jax.disk``):

- :class:`AbstractGrid`: the Lagrangian labels ``ξ`` and their spectral operators
  (``d``, ``dbar``, ``gradient``, ``jacobian``, ``laplacian``, ``integrate``, …), the
  node shape, field checks, plain-data metadata and :meth:`AbstractGrid.map`, which builds
  the domain's map from node positions (e.g. ``traj.w[k]``).
- :class:`AbstractMap`: a map ``f(ξ)`` of the domain into the plane (node positions,
  Wirtinger derivatives, Jacobian, spectral-tail resolution, outline).
- :class:`AbstractDomain`: the solvers of the domain (isothermal map, flow form,
  nonlinear and linear force balance) and the hooks the dynamics need. One instance per
  grid class, registered with :func:`register_domain` by the domain's subpackage.

The public statics (``isothermal_coordinates``, ``equilibrium``, …) validate once and
dispatch once, through :func:`domain_of`; nothing outside the domain subpackages tests a
grid's type. Each domain's solver accepts exactly its own options: an option of another
domain raises a ``TypeError`` that names it (:func:`reject_options`). A third domain (an
annulus, a sphere cap) is added by writing one subpackage that implements these classes
and registers its domain.
"""


import abc
from typing import ClassVar

import equinox as eqx
from jaxtyping import Array, Complex, Float


class AbstractGrid(eqx.Module):
    """A Lagrangian grid: nodes ``xi`` of shape ``shape`` and spectral operators on them.

    Fields on a grid are plain arrays of shape ``(*grid.shape, *trailing)``; tensor fields
    are in Cartesian components (docs/theory.md §1).
    """

    has_boundary: ClassVar[bool]
    """Whether the domain has a boundary curve (the disk) or is closed (the torus)."""

    @property
    @abc.abstractmethod
    def shape(self) -> tuple[int, ...]:
        """Node shape of a scalar field."""

    @property
    @abc.abstractmethod
    def xi(self) -> Complex[Array, "..."]:
        """Complex node labels ``ξ = ξ1 + i ξ2``."""

    @property
    @abc.abstractmethod
    def spectral_modes(self) -> int:
        """Number of resolved modes along the grid's worst-resolved direction."""

    @abc.abstractmethod
    def check_field(self, f: Array, name: str, trailing: tuple[int, ...] = ()) -> None:
        """Raise a ``ValueError`` naming `name` if `f` does not live on this grid."""

    @abc.abstractmethod
    def metadata(self) -> dict:
        """The grid as plain data, with key ``grid_kind`` (see :func:`grid_from_metadata`)."""

    @abc.abstractmethod
    def map(self, values: Complex[Array, "..."]) -> "AbstractMap":
        """The domain's map whose node positions are `values`."""

    @abc.abstractmethod
    def aspect_ratio(self, outline: Array, n_points: int | None = None) -> Array:
        """Aspect ratio of a configuration from its outline (``map.outline()``,
        ``traj.boundary[k]``): principal-axis ratio of the boundary curve on the disk, the
        ratio of the period lengths ``|P1|/|P2|`` on the torus."""


class AbstractMap(eqx.Module):
    """A map ``f(ξ)`` of a domain into the plane, sampled at the grid's nodes."""

    grid: eqx.AbstractVar[AbstractGrid]
    values: eqx.AbstractVar[Complex[Array, "..."]]
    """Node positions ``f(ξ)`` (complex)."""

    @property
    def affine(self):
        """``(a, b)`` of the affine part ``a ξ + b ξ̄`` where the domain has one (the torus), else None."""
        return None

    @abc.abstractmethod
    def wirtinger(self) -> tuple[Complex[Array, "..."], Complex[Array, "..."]]:
        """``(∂f, ∂̄f)`` at the nodes."""

    @abc.abstractmethod
    def jacobian(self) -> Float[Array, "... 2 2"]:
        """Cartesian Jacobian ``∂f_a/∂ξ_b`` at the nodes."""

    @abc.abstractmethod
    def resolution(self) -> Array:
        """Spectral-tail estimate of the map's truncation error."""

    @abc.abstractmethod
    def outline(self) -> Complex[Array, " k"]:
        """What bounds the configuration: the boundary curve (disk nodes ``e^{iθ_k}``) or the
        two lattice periods ``(P1, P2)`` (torus). Saved per state as ``fields.boundary``."""

    @abc.abstractmethod
    def interpolate(self, points: Complex[Array, "..."]) -> Complex[Array, "..."]:
        """The map at arbitrary Lagrangian labels (spectral interpolation; differentiable)."""

    def beltrami_coefficient(self) -> Complex[Array, "..."]:
        """``μ_f = ∂̄f / ∂f``."""
        fz, fzb = self.wirtinger()
        return fzb / fz


class AbstractDomain(abc.ABC):
    """The solvers of one domain and the hooks the dynamics need.

    Each method receives the grid first; the public functions call them after validating
    the common arguments once. Options that belong to one domain only are keyword arguments
    of that domain's method; :func:`reject_options` turns any other keyword into a
    ``TypeError`` that names it.
    """

    name: ClassVar[str]
    """The ``grid_kind`` of the domain's metadata (``"torus"``, ``"disk"``)."""
    grid_type: ClassVar[type]

    @abc.abstractmethod
    def grid_from_metadata(self, meta: dict) -> AbstractGrid:
        """Rebuild a grid from :meth:`AbstractGrid.metadata`."""

    @abc.abstractmethod
    def isothermal(self, grid, g, *, solver, throw: bool, **options):
        """The g-isothermal map (paper eq. beltrami_g): a ``BeltramiSolution``."""

    @abc.abstractmethod
    def beltrami_flow(self, grid, z, f, *, solver, throw: bool, **options):
        """The flow form ``∂̄_z ż = f`` (paper eq. beltrami_flow_Eulerian)."""

    @abc.abstractmethod
    def equilibrium(self, grid, g, **kwargs):
        """The nonlinear force balance (paper eqs. stress-metric-relation, div_sigma_tot)."""

    @abc.abstractmethod
    def linear_equilibrium(self, grid, log_lambda, delta_n, bulk_modulus, p0, **kwargs):
        """The linearised force balance through the Airy function (corrected eq. Airy_linear)."""

    @abc.abstractmethod
    def rate_basis(self, grid, order: int, **kwargs):
        """The domain's low-dimensional basis for the drive ``m`` up to `order` (Fourier modes
        ``|k| ≤ order`` on the torus, Zernike polynomials ``n ≤ order`` on the disk)."""

    # ---- hooks of the dynamics (docs/theory.md §3.3) ----
    @abc.abstractmethod
    def check_model_options(self, model) -> bool:
        """Reject the model options of other domains; return whether the tissue's area is
        free (the stability bound ``B > 1/2`` then applies)."""

    @abc.abstractmethod
    def mechanics(self, grid, g, density, model, warm=None, t=None):
        """The force balance of the dynamics at time `t` (``throw=False``): an equilibrium
        solution (`t` matters for time-dependent boundary data)."""

    def dynamics_isothermal_options(self) -> dict:
        """Extra options of the isothermal solves inside the ODE right-hand side."""
        return {}

    def filter_rate(self, grid, rate: Array) -> Array:
        """Filter applied to the metric rates (the disk removes truncation noise)."""
        return rate

    def tracks_equilibrium(self, model) -> bool:
        """Whether the ODE state carries the force-balanced ``w`` (see the dynamics module)."""
        return False

    # The tracked force balance (only for domains whose `tracks_equilibrium` can be True).
    def tracked_initial(self, grid, g0, density, model, t=None):
        raise NotImplementedError(f"{self.name}: the force balance is not tracked along the run")

    def tracked_preconditioner(self, grid, density, model, dtype):
        raise NotImplementedError(f"{self.name}: the force balance is not tracked along the run")

    def tracked_fields(self, grid, g, density, model, wy):
        raise NotImplementedError(f"{self.name}: the force balance is not tracked along the run")

    def tracked_rate(self, grid, g, density, wy, dg, dn, model, relax, pre, t=None):
        raise NotImplementedError(f"{self.name}: the force balance is not tracked along the run")


_DOMAINS: dict[type, AbstractDomain] = {}


def register_domain(domain: AbstractDomain) -> AbstractDomain:
    """Register `domain` for its ``grid_type`` (called once by each domain subpackage)."""
    _DOMAINS[domain.grid_type] = domain
    return domain


def domain_of(grid, argument: str = "grid") -> AbstractDomain:
    """The registered domain of `grid`; a ``TypeError`` naming `argument` for anything else."""
    for cls in type(grid).__mro__:
        dom = _DOMAINS.get(cls)
        if dom is not None:
            return dom
    names = ", ".join(sorted(d.grid_type.__name__ for d in _DOMAINS.values()))
    raise TypeError(f"`{argument}` must be a grid ({names}), got {type(grid).__name__}")


def grid_from_metadata(meta: dict) -> AbstractGrid:
    """Rebuild a grid from :meth:`AbstractGrid.metadata` (the one grid format of every file)."""
    kinds = {d.name: d for d in _DOMAINS.values()}
    kind = meta.get("grid_kind")
    if kind not in kinds:
        raise ValueError(f"unknown `grid_kind` {kind!r} in the file's grid metadata (expected one of {sorted(kinds)})")
    return kinds[kind].grid_from_metadata(meta)


def reject_options(who: str, grid, options: dict) -> None:
    """``TypeError`` for keyword options that `grid`'s domain does not take (they belong to
    another domain, or to none), naming each."""
    if not options:
        return
    key = sorted(options)[0]
    here = type(grid).__name__
    raise TypeError(f"{who}: `{key}` does not apply to a {here} (it is an option of another domain); "
                    "see the function's docs for the options of each grid")


def as_map(grid, w, name: str = "w") -> AbstractMap:
    """`w` itself if it is a map object, else the map of `grid` with node positions `w`
    (``grid.map(w)``), so that arrays from trajectories and fields plug into the statics."""
    if isinstance(w, AbstractMap):
        return w
    try:
        return grid.map(w)
    except ValueError as err:
        raise ValueError(f"`{name}`: {err}") from None
