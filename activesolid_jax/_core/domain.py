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

- :class:`AbstractOptions`: the options of one domain's solvers (the torus's imposed
  periods, the disk's rim condition and backend, …), one ``eqx.Module`` per domain, passed
  to every front door as the single argument ``options``.

The public statics (``isothermal_coordinates``, ``equilibrium``, …) validate once and
dispatch once, through :func:`domain_of`; nothing outside the domain subpackages tests a
grid's type or names a domain's option. An options object of another domain is a
``TypeError`` that names both (:meth:`AbstractDomain.check_options`). A third domain (an
annulus, a tube) is added by writing one subpackage that implements these classes and
registers its domain.
"""


import abc
from typing import ClassVar

import equinox as eqx
import numpy as np
from jaxtyping import Array, Complex, Float


class AbstractOptions(eqx.Module):
    """The options of one domain's solvers, shared by its front doors (the isothermal map, the
    flow form, the nonlinear and linear force balance, the dynamics' ``ActiveSolid``).

    Each domain defines one final subclass (``TorusOptions``, ``DiskOptions``); a front door
    given ``options=None`` uses the domain's defaults. Fields are documented on each subclass.
    """


class AbstractGrid(eqx.Module):
    """A Lagrangian grid: nodes ``xi`` of shape ``shape`` and spectral operators on them.

    Fields on a grid are plain arrays of shape ``(*grid.shape, *trailing)``; tensor fields
    are in Cartesian components (docs/theory.md §1).
    """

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

    n_rims: ClassVar[int]
    """How many boundary curves the domain has (0 on the torus, 1 on the disk)."""

    @abc.abstractmethod
    def contains(self, labels) -> "np.ndarray":
        """Whether each Lagrangian label (complex, any shape) lies in the domain."""

    def project_labels(self, labels):
        """The nearest labels in the closed domain (JAX, differentiable; the identity on a
        closed domain): where inference holds the label of an observation that lies outside
        the modelled tissue (on its rim), so that the fit can still move the tissue to it."""
        return labels

    def on_rim(self, labels, tol: float = 1e-9) -> "np.ndarray":
        """Whether each label lies on a rim of the domain, within `tol` (NumPy; none on a closed
        domain): with :meth:`project_labels`, the labels that inference holds there."""
        import numpy as np

        return np.zeros(np.shape(labels), bool)

    @abc.abstractmethod
    def mesh_lines(self, values, stride: int = 1) -> list:
        """The images under a map with node positions `values` of the grid's lines (every
        `stride`-th), as complex polylines (NumPy): what a figure draws as the mesh."""

    @abc.abstractmethod
    def rim_lines(self, values) -> list:
        """The images of the domain's boundary curves (closed complex polylines; none on a
        closed domain): what a figure draws as the tissue's edge."""

    # ---- the spectral operators generic code uses (fields of shape ``(*shape, ...)``) ----
    @abc.abstractmethod
    def partial(self, f: Array, axis: int) -> Array:
        """``∂f/∂ξ_axis`` (``axis`` 0 or 1: Cartesian label components)."""

    @abc.abstractmethod
    def d(self, f: Array) -> Array:
        """``∂f = (∂1 - i∂2) f / 2``."""

    @abc.abstractmethod
    def dbar(self, f: Array) -> Array:
        """``∂̄f = (∂1 + i∂2) f / 2``."""

    @abc.abstractmethod
    def gradient(self, f: Array) -> Array:
        """``∇f``, shape ``(*shape, 2)``."""

    @abc.abstractmethod
    def jacobian(self, u: Array) -> Array:
        """``∂u_a/∂ξ_b`` of a vector field ``(*shape, 2)``: shape ``(*shape, 2, 2)``."""

    @abc.abstractmethod
    def divergence(self, v: Array) -> Array:
        """``∂_a v_a`` of a vector field."""

    @abc.abstractmethod
    def tensor_divergence(self, t: Array) -> Array:
        """``∂_b t_ab`` of a tensor field: shape ``(*shape, 2)``."""

    @abc.abstractmethod
    def laplacian(self, f: Array) -> Array:
        """``Δf``."""

    @abc.abstractmethod
    def integrate(self, f: Array) -> Array:
        """``∫ f dξ`` over the domain (spectral quadrature)."""

    @abc.abstractmethod
    def mean(self, f: Array) -> Array:
        """``∫ f dξ / ∫ dξ``."""

    @abc.abstractmethod
    def dealias(self, f: Array, fraction: float = 2.0 / 3.0) -> Array:
        """`f` with the modes above `fraction` of the grid's wavenumbers removed."""

    @abc.abstractmethod
    def interpolate(self, f: Array, points) -> Array:
        """Spectral interpolation of the field `f` at arbitrary labels `points` (differentiable)."""


class AbstractMap(eqx.Module):
    """A map ``f(ξ)`` of a domain into the plane, sampled at the grid's nodes."""

    grid: eqx.AbstractVar[AbstractGrid]
    values: eqx.AbstractVar[Complex[Array, "..."]]
    """Node positions ``f(ξ)`` (complex)."""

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

    def fold(self, d: Complex[Array, "..."]) -> Complex[Array, "..."]:
        """A difference of positions, ``predicted - observed``, folded by the map's periods
        where an observation is only known modulo one (a cylindrical pull-back's coordinate
        around); the identity otherwise."""
        return d


class AbstractDomain(abc.ABC):
    """The solvers of one domain and the hooks the dynamics need.

    Each method receives the grid first and the domain's options object (checked by
    :meth:`check_options`); the public functions call them after validating the common
    arguments once.
    """

    name: ClassVar[str]
    """The ``grid_kind`` of the domain's metadata (``"torus"``, ``"disk"``)."""
    grid_type: ClassVar[type]
    options_type: ClassVar[type]
    """The domain's :class:`AbstractOptions` subclass."""

    def check_options(self, options, who: str = "options") -> AbstractOptions:
        """`options` itself if it is this domain's options class, its defaults for None, else a
        ``TypeError`` naming `who`, the class given and the one expected."""
        if options is None:
            return self.options_type()
        if not isinstance(options, self.options_type):
            got = type(options).__name__
            raise TypeError(f"`{who}`: a {got} does not apply to a {self.grid_type.__name__}; pass "
                            f"{self.options_type.__name__}(...) (or None for its defaults)")
        return options

    def reject_keywords(self, who: str, keywords: dict) -> None:
        """``TypeError`` for keyword arguments a front door does not take; one that is a field of
        some domain's options class is pointed there."""
        if not keywords:
            return
        key = sorted(keywords)[0]
        owners = [d.options_type.__name__ for d in _DOMAINS.values()
                  if key in getattr(d.options_type, "__dataclass_fields__", {})]
        if owners:
            raise TypeError(f"{who}: `{key}` is an option of {' and '.join(sorted(owners))}: pass "
                            f"`options={owners[0]}({key}=...)` (the options object of the grid's domain)")
        raise TypeError(f"{who}() got an unexpected keyword argument {key!r}")

    @abc.abstractmethod
    def grid_from_metadata(self, meta: dict) -> AbstractGrid:
        """Rebuild a grid from :meth:`AbstractGrid.metadata`."""

    @abc.abstractmethod
    def isothermal(self, grid, g, options, *, throw: bool):
        """The g-isothermal map (paper eq. beltrami_g): a ``BeltramiSolution``."""

    @abc.abstractmethod
    def beltrami_flow(self, grid, z, f, options, *, throw: bool):
        """The flow form ``∂̄_z ż = f`` (paper eq. beltrami_flow_Eulerian)."""

    @abc.abstractmethod
    def equilibrium(self, grid, g, options, material, controls):
        """The nonlinear force balance (paper eqs. stress-metric-relation, div_sigma_tot): the
        domain's final ``EquilibriumSolution``, for the :class:`Material` `material` and the
        front door's solver keywords `controls` (:class:`SolveControls`)."""

    @abc.abstractmethod
    def linear_equilibrium(self, grid, log_lambda, delta_n, bulk_modulus, p0, options, *, resolution_tol,
                           require_resolved):
        """The linearised force balance through the Airy function (corrected eq. Airy_linear)."""

    @abc.abstractmethod
    def rate_basis(self, grid, order: int, **kwargs):
        """The domain's low-dimensional basis for the drive ``m`` up to `order` (Fourier modes
        ``|k| ≤ order`` on the torus, Zernike polynomials ``n ≤ order`` on the disk)."""

    # ---- hooks of the dynamics (docs/theory.md §3.3) ----
    config_grid_keys: ClassVar[dict] = {}
    """The ``[grid]`` keys of a config file that this domain reads (docs/cli.md): name →
    ``(type, default, minimum, doc)``; the grid is built by :meth:`grid_from_config`."""

    config_model_keys: ClassVar[dict] = {}
    """The ``[model]`` keys of a config file that this domain reads (its options), as
    :attr:`config_grid_keys`; :meth:`options_from_config` turns them into the run's options."""

    design_problems: ClassVar[tuple[str, ...]] = ()
    """The ``design.problem`` values of a config that this domain implements."""

    config_data_keys: ClassVar[frozenset] = frozenset()
    """The ``[data]`` keys of an ``infer`` config that only this domain reads (e.g. the tube's
    ``circumference``); the others refuse them by name."""

    def tracks_for_screening(self, tracks, grid, data: dict):
        """The tracks (data units) as the screening of ``activesolid infer`` checks them, from
        the validated ``[data]`` table; a :class:`DataError` for tracks this domain cannot
        place. Default: unchanged (the fit then reads the tracks as they are)."""
        return tracks

    def grid_from_config(self, section: dict) -> AbstractGrid:
        """The grid of a validated ``[grid]`` table (its keys of :attr:`config_grid_keys`)."""
        return self.grid_from_metadata({"grid_kind": self.name, **{k: section[k] for k in self.config_grid_keys}})

    def check_config(self, config: dict) -> None:
        """``ValueError`` naming the keys of a validated config (all tables) whose values do not
        go together on this domain (default: none)."""

    def options_from_config(self, model: dict, grid) -> AbstractOptions:
        """The options of a run from the validated ``[model]`` table of a config file (the
        command-line interface; docs/cli.md). Default: the domain's defaults."""
        return self.options_type()

    @abc.abstractmethod
    def area_is_free(self, options) -> bool:
        """Whether the tissue's area is free under `options` (the stability bound ``B > 1/2``
        then applies)."""

    @abc.abstractmethod
    def mechanics(self, grid, g, density, model, warm=None, t=None):
        """The force balance of the dynamics at time `t` (``throw=False``): an equilibrium
        solution (`t` matters for time-dependent boundary data)."""

    def dynamics_options(self, options):
        """The options of the isothermal solves inside the ODE right-hand side, from the model's."""
        return options

    def filter_rate(self, grid, rate: Array) -> Array:
        """Filter applied to the metric rates (the disk removes truncation noise)."""
        return rate

    def tracker(self, model) -> "AbstractTracker | None":
        """The tracked force balance of a run, or None (the default): a domain that provides an
        :class:`AbstractTracker` integrates its equilibrium along the run as part of the ODE
        state instead of re-solving it at every evaluation."""
        return None


class AbstractTracker(eqx.Module):
    """A force balance carried in the ODE state (docs/theory.md §3.3): its state is a pytree
    (e.g. the node positions of ``w`` and the gauge multipliers), advanced by the tangent of
    the equilibrium along ``(ġ, ṅ)``. A domain returns one from :meth:`AbstractDomain.tracker`."""

    checkpoint_keys: eqx.AbstractClassVar[tuple[str, ...]]
    """Names of the state's leaves in a checkpoint file (``saved_<key>``), in pytree order."""

    @abc.abstractmethod
    def initial(self, grid, g0, density, model, t=None):
        """The tracked state at the initial time (a failed solve gives NaNs, which stop the run)."""

    @abc.abstractmethod
    def preconditioner(self, grid, density, model, dtype):
        """The tangent solves' preconditioner, built once per run (the ODE ``args``)."""

    @abc.abstractmethod
    def fields(self, grid, g, density, model, state):
        """``(w map, Dw, stress, pressure, total stress, physical density)`` of a tracked state."""

    @abc.abstractmethod
    def rate(self, grid, model, at, along, relax, pre, t=None):
        """``(d state/dt, ok)`` at `at` ``(g, density, state)`` along the metric rates `along`
        ``(ġ, ṅ)``, with the stabilisation rate `relax` and the preconditioner `pre`."""

    @abc.abstractmethod
    def warm_start(self, state):
        """Node positions of ``w`` from a tracked state (a starting guess for a fresh solve)."""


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


def domain_names() -> list[str]:
    """The names of the registered domains (``grid_kind`` of their metadata, ``grid.kind`` of a config)."""
    return sorted(d.name for d in _DOMAINS.values())


def domain_by_name(name: str) -> AbstractDomain:
    """The registered domain called `name` (``"torus"``, ``"disk"``); ``ValueError`` otherwise."""
    for d in _DOMAINS.values():
        if d.name == name:
            return d
    raise ValueError(f"unknown domain {name!r} (expected one of {domain_names()})")


def grid_from_metadata(meta: dict) -> AbstractGrid:
    """Rebuild a grid from :meth:`AbstractGrid.metadata` (the one grid format of every file)."""
    kinds = {d.name: d for d in _DOMAINS.values()}
    kind = meta.get("grid_kind")
    if kind not in kinds:
        raise ValueError(f"unknown `grid_kind` {kind!r} in the file's grid metadata (expected one of {sorted(kinds)})")
    return kinds[kind].grid_from_metadata(meta)


def as_map(grid, w, name: str = "w") -> AbstractMap:
    """`w` itself if it is a map object, else the map of `grid` with node positions `w`
    (``grid.map(w)``), so that arrays from trajectories and fields plug into the statics."""
    if isinstance(w, AbstractMap):
        return w
    try:
        return grid.map(w)
    except ValueError as err:
        raise ValueError(f"`{name}`: {err}") from None
