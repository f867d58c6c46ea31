"""Adiabatic dynamics of the tension and adjacency metrics (paper Sects. "Active tension
dynamics: Quasiconformal flow" and "Topological rearrangement"; docs/theory.md §3.3).

**State.** The tension metric ``g`` and the adjacency metric ``a`` on the fixed
Lagrangian grid. At every evaluation the static solvers give ``z`` (g-isothermal),
``ζ`` (a-isothermal) and, when the model needs mechanics, ``w`` (force balance).
The paper's Eulerian flow equations are then *checks* on the trajectory.

**Tracked force balance (disk).** The ODE state is a :class:`State` ``(g, a, tracked)``.
A domain may carry its force balance in `tracked` (``AbstractDomain.tracker``): with
mechanics on a :class:`DiskGrid` it is ``(w, multipliers)``: ``w`` starts from a Newton solve and then follows the tangent
of the force balance ``R(w; g, n) = 0``, ``∂_w R ẇ = -∂_g R ġ - ∂_n R ṅ - κ R`` (one
matrix-free GMRES solve per evaluation, preconditioned by the per-mode Navier blocks,
instead of a Newton solve from scratch). ``κ = max|g⁻¹ġ| + max|a⁻¹ȧ|`` is a Baumgarte
rate that pulls ``w`` back onto ``R = 0`` without making the ODE stiffer than the dynamics.
The tracked ``w`` is accurate to the integration tolerance; the fields saved by
:func:`simulate` come from a Newton solve warm-started from it (one or two steps).
:func:`integrate` still returns ``(g, a)``. Measured cost, convergent extension on 20×40:
force balance 1.5–2× the run without it (8.8× when every evaluation re-solved; see
benchmarks/RESULTS.md).

**Equations.** With ``m`` the mixed rate ``g⁻¹∂_t g`` given as a symmetric tensor in
the current isothermal frame ``z`` (Cartesian components, units 1/time):

    ∂_t g = Dzᵀ λ_g² [m + T(R_pass)] Dz - β K_g g          (eqs. m_definition, T1_g_change; Ricci flow)
    ∂_t a = Dζᵀ λ_a² T(R) Dζ                                 (eqs. T1_rate_definition, Beltrami_flow_a)
    R = γ μ_{ζ|w},  R_pass = γ μ_{z|w}                       (eqs. T1_rate, T1_rate_pass)

``T(R) = 2[[Re R, Im R], [Im R, -Re R]]`` is the trace-free tensor whose Beltrami
coefficient rate is ``R``. The Beltrami coefficients are computed exactly from composed
Jacobians (``D_ζ w = D_ξ w (D_ξ ζ)⁻¹``, eq. Beltrami_composition without linearisation).
``λ_a`` is unchanged by T1s, so the cell density ``n = n0 √det a`` (per unit ξ-area) is
conserved by them. A smooth yield threshold multiplies γ by
``1/(1 + exp(-(|μ| - μ_y)/δ))``.

**Frames.** `m` is given in the g-isothermal frame ``z`` (equivalently, to the order the
paper works, the physical frame ``w``: ``Dz`` and ``Dw`` differ by the elastic strain).
A constant `m` therefore means "constant in the tissue's current tension frame", and
``m_zz/4`` is the Beltrami rate that drives the QC flow ``∂̄_z ż = m_zz/4``.

**Time integration.** ``diffrax.diffeqsolve`` with an adaptive solver (default
``Tsit5`` with a PID controller), run segment by segment between the saved times so
that a run can be checkpointed and resumed bit-for-bit (each segment restarts the
controller from the segment's state).
"""

from __future__ import annotations

import dataclasses

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Complex, Float

from .._core.domain import AbstractOptions, domain_of
from .._errors import ConvergenceError, SimulationError  # noqa: F401  (re-exported)
from .._core.geometry import (
    det2,
    gaussian_curvature,
    inv2,
    tensor_from_complex,
    wirtinger_from_jacobian,
)
from .._core.statics import isothermal_coordinates
from .._core.stress import Material
from .._core.tolerances import tolerance
from .._core.validate import sanitize_metric as _sanitize, trusted_inputs
from .._core.validate import front_door


def shear_rate_tensor(R: Complex[Array, "..."]) -> Float[Array, "... 2 2"]:
    """``T(R) = 2[[Re R, Im R], [Im R, -Re R]]``: trace-free, Beltrami-coefficient rate ``R``."""
    return tensor_from_complex(jnp.zeros(jnp.shape(R), jnp.real(R).dtype), 4 * R)


def rate_from_complex(m_zz, m_zzbar=0.0) -> Float[Array, "... 2 2"]:
    """Symmetric rate tensor from its complex components (``m_zz̄ = Tr m``, ``m_zz = m11 - m22 + 2i m12``)."""
    m_zz = jnp.asarray(m_zz)
    return tensor_from_complex(jnp.broadcast_to(jnp.asarray(m_zzbar, jnp.real(m_zz).dtype), m_zz.shape), m_zz)


def _relative_beltrami(J_from, J_to):
    """μ of the map from frame A to frame B given both Jacobians w.r.t. ξ: ``D_A B = J_to J_from⁻¹``."""
    fz, fzb = wirtinger_from_jacobian(J_to @ inv2(J_from))
    return fzb / fz


class Fields(eqx.Module):
    """Everything derived from the state ``(g, a)`` at one time (passed to feedback rules).

    `z`, `zeta`, `w` are complex node positions; `stress`, `total_stress` are Cauchy
    stresses at the nodes (zero-filled when mechanics is off); `pressure`, `density`
    (physical, units n0); `mu_zeta_z` (tension anisotropy), `mu_z_w` (elastic shear),
    `mu_zeta_w` (total); `curvature` ``K_g``; `boundary` the tissue boundary (disk) or the
    two periods (torus); `dz`, `dzbar` the Wirtinger derivatives of ``z`` w.r.t. ξ; `ok`
    whether all static solves converged; `resolution` the worst spectral-tail estimate of
    the truncation error over the maps ``z``, ``ζ`` and ``w`` (relative; see the docs,
    "Converged is not resolved").
    """

    t: Array
    g: Array
    a: Array
    z: Array
    zeta: Array
    w: Array
    stress: Array
    total_stress: Array
    pressure: Array
    density: Array
    mu_zeta_z: Array
    mu_z_w: Array
    mu_zeta_w: Array
    curvature: Array
    boundary: Array
    dz: Array
    dzbar: Array
    ok: Array
    resolution: Array


class ActiveSolid(eqx.Module):
    """Model parameters of the adiabatic dynamics.

    **Fields:**

    - `m`: the active tension rate in the isothermal frame: a constant Cartesian tensor
      field ``(*grid.shape, 2, 2)`` or ``(2, 2)``, or a callable ``m(t, fields) ->`` tensor
      field, where `fields` is a :class:`Fields` (mechanical feedback: stress, anisotropy,
      pressure, position are available). Units 1/time.
    - `gamma_t1`: T1 rate coefficient γ (1/time); 0 switches T1s off.
    - `t1_yield`, `t1_width`: optional smooth yield threshold on ``|μ|``.
    - `passive_t1`: include ``R_pass`` in the tension dynamics (eq. T1_g_change).
    - `beta`: Ricci-flow pressure feedback ``∂_t g = -β K_g g`` (Discussion).
    - `material`: the :class:`Material` of the tissue, whose linear equation of state
      ``P(n) = p0(1 + B(n/n0 - 1))`` the dynamics use (its `bulk_modulus` and `p0`; the
      dynamics evolve their own density, so it has neither `eos` nor `density`). Default
      ``Material(bulk_modulus=2.0)``. The keywords `bulk_modulus` and `p0` are the same
      thing, a shorthand (give one form, not both); the model stores them as those fields.
    - `n0`: the reference density of that equation of state.
    - `mechanics`: compute the force balance ``w`` at every evaluation. Needed for T1s and
      for stress feedback; when False (and γ = 0) ``w`` is taken equal to ``z``.
    - `options`: the options object of the grid's domain (None: its defaults), for every
      static solve of the run: e.g. ``TorusOptions(macro_deformation=F̄)`` (fixed periods pin
      the cells on average) or ``DiskOptions(boundary=...)``, whose rim condition may be a
      callable ``t ↦ boundary`` for rim data that change in time, e.g. a rim cable
      ``lambda t: Free(line_tension=lambda theta: 0.1 * (1 + t))`` (``Γ(θ, t)``;
      docs/theory.md "The free rim"): the tracked force balance then adds the explicit rate
      ``∂_t`` of the rim condition. The clamped part of the rim must not change.
    """

    m: object = None
    gamma_t1: float = 0.0
    t1_yield: float | None = None
    t1_width: float = 0.02
    passive_t1: bool = True
    beta: float = 0.0
    bulk_modulus: float | None = None
    p0: float | None = None
    n0: float = 1.0
    mechanics: bool | None = None
    options: AbstractOptions | None = None
    material: dataclasses.InitVar[Material | None] = None

    def __post_init__(self, material):
        if material is None:
            self.bulk_modulus = 2.0 if self.bulk_modulus is None else self.bulk_modulus
            self.p0 = 1.0 if self.p0 is None else self.p0
            return
        if not isinstance(material, Material):
            raise TypeError(f"ActiveSolid: `material` must be an activesolid_jax.Material, got "
                            f"{type(material).__name__}")
        if self.bulk_modulus is not None or self.p0 is not None:
            raise ValueError("ActiveSolid: give `material` or the keywords `bulk_modulus`/`p0`, not both")
        if material.eos is not None or material.bulk_modulus is None:
            raise ValueError("ActiveSolid: the dynamics use the linear equation of state; give "
                             "`material=Material(bulk_modulus=B, p0=...)`, not an `eos`")
        if not (isinstance(material.density, (int, float)) and float(material.density) == 1.0):
            raise ValueError("ActiveSolid: `material.density` does not apply to the dynamics (they evolve the "
                             "density from n = 1 at the start; see `n0`)")
        self.bulk_modulus, self.p0 = material.bulk_modulus, material.p0

    @property
    def constitutive(self) -> Material:
        """The model's :class:`Material` (its linear equation of state)."""
        return Material(bulk_modulus=self.bulk_modulus, p0=self.p0)

    def needs_mechanics(self) -> bool:
        if self.mechanics is not None:
            return bool(self.mechanics)
        return not _is_zero(self.gamma_t1)


def check_model(grid, model: ActiveSolid) -> None:
    """Clear errors for bad model parameters (concrete values only; traced ones, e.g. under
    ``jax.grad`` in a design loop, are left to the solvers): finite scalars in their ranges,
    a constant rate `m` of shape ``(2, 2)`` or ``(*grid.shape, 2, 2)``, finite and symmetric,
    and a stable equation of state when the model needs mechanics."""

    def scalar(name, ok, what):
        v = getattr(model, name)
        if v is None or isinstance(v, jax.core.Tracer):
            return
        a = np.asarray(v)
        if a.shape != () or not np.isfinite(a) or not ok(float(a)):
            raise ValueError(f"`model.{name}` must be {what}, got {v!r}")

    dom = domain_of(grid, "grid")
    free = dom.area_is_free(dom.check_options(model.options, "model.options"))
    scalar("gamma_t1", lambda x: x >= 0, "a finite T1 rate >= 0")
    scalar("beta", lambda x: x >= 0, "a finite Ricci-flow rate >= 0")
    scalar("t1_width", lambda x: x > 0, "a positive width")
    scalar("t1_yield", lambda x: 0 <= x < 1, "None or a threshold on |μ| in [0, 1)")
    scalar("p0", lambda x: x > 0, "a positive pressure scale")
    scalar("n0", lambda x: x > 0, "a positive reference density")
    scalar("bulk_modulus", lambda x: True, "a finite bulk modulus")
    m = model.m
    if m is not None and not callable(m) and not isinstance(m, jax.core.Tracer):
        a = np.asarray(m)
        if a.shape not in ((2, 2), tuple(grid.shape) + (2, 2)):
            raise ValueError(f"`model.m` must have shape (2, 2) or {tuple(grid.shape) + (2, 2)} (a rate tensor, "
                             f"constant or per node), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError("`model.m` contains NaN or infinite values")
        if np.max(np.abs(a[..., 0, 1] - a[..., 1, 0])) > 1e-12 * (1 + np.max(np.abs(a))):
            raise ValueError("`model.m` must be symmetric (a rate of the symmetric tension metric)")
    B = model.bulk_modulus
    if model.needs_mechanics() and B is not None and not isinstance(B, jax.core.Tracer):
        if float(B) <= 0 or (free and float(B) <= 0.5):
            raise ValueError(f"`model.bulk_modulus` = {float(B):g} is unstable: B must be > 0, and > 1/2 when "
                             "the tissue's area is free (the total bulk modulus (B - 1/2) p0 must be positive, "
                             "paper special cases iii-iv)")


def _is_zero(x) -> bool:
    """True only for a concrete zero (a traced parameter, e.g. under ``jax.grad``, counts as on)."""
    if isinstance(x, jax.core.Tracer):
        return False
    return bool(np.all(np.asarray(x) == 0))


def _yield(model: ActiveSolid, mu):
    if model.t1_yield is None:
        return 1.0
    return jax.nn.sigmoid((jnp.abs(mu) - model.t1_yield) / model.t1_width)


@front_door("derive_fields")
def derive_fields(grid, model: ActiveSolid, t, g, a) -> Fields:
    """Static solves for the state ``(g, a)``: ``z``, ``ζ``, ``w`` and the derived fields."""
    return _derive(grid, model, t, g, a)[0]


def _iso(grid, model, g):
    dom = domain_of(grid)
    options = dom.dynamics_options(dom.check_options(model.options, "model.options"))
    return isothermal_coordinates(grid, g, throw=False, options=options)


class State(eqx.Module):
    """The ODE state of the adiabatic dynamics (docs/theory.md §3.3).

    **Fields:** `g`, `a`: the tension and adjacency metrics ``(*grid.shape, 2, 2)``;
    `tracked`: the state of the domain's tracked force balance (an :class:`AbstractTracker`'s
    pytree, e.g. ``(w, multipliers)`` on the disk with mechanics), or None where the run
    re-solves the force balance at every evaluation.
    """

    g: Array
    a: Array
    tracked: object = None


def _tracker(grid, model):
    """The domain's tracked force balance of this run, or None: where there is one the
    equilibrium is integrated along the run (its tangent, one GMRES solve per evaluation)
    instead of re-solved from scratch by Newton at every evaluation."""
    return domain_of(grid).tracker(model)


def _tracks(grid, model) -> bool:
    return _tracker(grid, model) is not None


def _n(a):
    return jnp.sqrt(det2(a))  # cell density per unit ξ-area, units n0 (conserved by T1s)


def _derive(grid, model, t, g, a, wy=None, warm=None):
    """:func:`derive_fields` plus the Jacobians ``Dz``, ``Dζ`` the rates need (one solve each).

    `wy`: a tracked force-balanced state ``(w, multipliers)`` (inside the ODE right-hand
    side on the disk): ``w`` is taken from it and not re-solved. `warm`: a starting guess
    for the disk force balance (the tracked state at a saved time: Newton then takes one
    or two steps). The metrics are checked once, here (an invalid trial state gives
    ``ok = False``).
    """
    g, good_g = _sanitize(g)
    a, good_a = _sanitize(a)
    with trusted_inputs():  # validated once here: the solves below do not re-check g and a
        return _derive_sanitized(grid, model, t, g, a, good_g & good_a, wy, warm)


def _derive_sanitized(grid, model, t, g, a, good, wy, warm):
    zs = _iso(grid, model, g)
    zetas = _iso(grid, model, a)
    ok = zs.converged & zetas.converged & good
    resolution = jnp.maximum(zs.resolution, zetas.resolution)
    Jz = zs.map.jacobian()
    Jzeta = zetas.map.jacobian()
    density = _n(a)
    dtype = g.dtype
    dom = domain_of(grid)
    if wy is not None:
        wmap, Jw, stress, p, tot, n_phys = _tracker(grid, model).fields(grid, g, density, model, wy)
        ok = ok & jnp.all(det2(Jw) > 0) & jnp.all(jnp.isfinite(wmap.values))
        resolution = jnp.maximum(resolution, wmap.resolution())
    elif model.needs_mechanics():
        eq = dom.mechanics(grid, g, density, model, warm, t=t)
        ok = ok & eq.converged
        resolution = jnp.maximum(resolution, eq.resolution)
        wmap = eq.w
        Jw = wmap.jacobian()
        stress, tot, p, n_phys = eq.stress, eq.total_stress, eq.pressure, eq.density
    else:
        wmap = zs.map
        Jw = Jz
        zero = jnp.zeros(grid.shape + (2, 2), dtype)
        stress, tot = zero, zero
        n_phys = density / det2(Jz)
        p = model.p0 * (1 + model.bulk_modulus * (n_phys - 1))
    boundary = wmap.outline()
    return Fields(
        t=jnp.asarray(t, dtype), g=g, a=a, z=zs.values, zeta=zetas.values, w=wmap.values,
        stress=stress, total_stress=tot, pressure=p, density=n_phys,
        mu_zeta_z=_relative_beltrami(Jzeta, Jz), mu_z_w=_relative_beltrami(Jz, Jw),
        mu_zeta_w=_relative_beltrami(Jzeta, Jw), curvature=gaussian_curvature(grid, g),
        boundary=boundary, dz=zs.map.wirtinger()[0], dzbar=zs.map.wirtinger()[1], ok=ok,
        resolution=resolution.astype(dtype),
    ), Jz, Jzeta


def _initial_state(grid, model, g0, a0, t0=None):
    """ODE state at the initial time: ``(g, a)``, plus the force-balanced ``(w, multipliers)``
    when the run tracks the equilibrium (a failed solve gives NaNs, which stop the run)."""
    tracker = _tracker(grid, model)
    if tracker is None:
        return State(g0, a0)
    return State(g0, a0, tracker.initial(grid, g0, _n(a0), model, t=t0))


def _ode_args(grid, model, y0):
    """The right-hand side's ``args``: the tracked force balance's preconditioner, or None."""
    if y0.tracked is None:
        return None
    return _tracker(grid, model).preconditioner(grid, _n(y0.a), model, y0.g.dtype)


def _rate_field(grid, model, t, fields):
    m = model.m
    if m is None:
        return jnp.zeros(grid.shape + (2, 2), fields.g.dtype)
    m = m(t, fields) if callable(m) else jnp.asarray(m, fields.g.dtype)
    return jnp.broadcast_to(m, grid.shape + (2, 2)).astype(fields.g.dtype)


def _uses_fields(m) -> bool:
    """Whether a callable drive reads the derived fields (a rate basis declares it does not)."""
    return callable(m) and getattr(m, "uses_fields", True)


def _lean_rhs(grid, model, t, g, a):
    """Right-hand side without T1s or field feedback: one isothermal solve (``z``) per evaluation."""
    g, good = _sanitize(g)
    with trusted_inputs():  # g is checked once, by the sanitiser above
        zs = _iso(grid, model, g)
        curvature = None if _is_zero(model.beta) else gaussian_curvature(grid, g)
    Jz = zs.map.jacobian()
    lam2_g = jnp.sqrt(det2(g)) / det2(Jz)
    m = model.m
    if m is None:
        m = jnp.zeros(grid.shape + (2, 2), g.dtype)
    m = m(t, None) if callable(m) else jnp.asarray(m, g.dtype)
    m = jnp.broadcast_to(m, grid.shape + (2, 2)).astype(g.dtype)
    dg = lam2_g[..., None, None] * (jnp.swapaxes(Jz, -1, -2) @ m @ Jz)
    if curvature is not None:
        dg = dg - model.beta * curvature[..., None, None] * g
    da = jnp.zeros_like(a)
    dg = domain_of(grid).filter_rate(grid, dg)
    nan = jnp.asarray(jnp.nan, g.dtype)
    return jnp.where(zs.converged & good, dg, nan), da


def _vector_field(grid, model, tracked: bool | None = None):
    """The ODE right-hand side ``(t, y, args) -> dy/dt`` (`tracked`: whether the state carries
    the force-balanced map; default, as the integration does)."""
    lean = _is_zero(model.gamma_t1) and not _uses_fields(model.m) and not model.needs_mechanics()
    tracked = _tracks(grid, model) if tracked is None else tracked
    dom = domain_of(grid)

    def rhs(t, y, args):
        g, a = y.g, y.a
        if lean:
            return State(*_lean_rhs(grid, model, t, g, a))
        wy = y.tracked if tracked else None
        f, Jz, Jzeta = _derive(grid, model, t, g, a, wy=wy)
        lam2_g = jnp.sqrt(det2(g)) / det2(Jz)
        lam2_a = jnp.sqrt(det2(a)) / det2(Jzeta)
        m = _rate_field(grid, model, t, f)
        if not _is_zero(model.gamma_t1):
            R = model.gamma_t1 * _yield(model, f.mu_zeta_w) * f.mu_zeta_w
            if model.passive_t1:
                m = m + shear_rate_tensor(model.gamma_t1 * _yield(model, f.mu_z_w) * f.mu_z_w)
            da = lam2_a[..., None, None] * (jnp.swapaxes(Jzeta, -1, -2) @ shear_rate_tensor(R) @ Jzeta)
        else:
            da = jnp.zeros_like(a)
        dg = lam2_g[..., None, None] * (jnp.swapaxes(Jz, -1, -2) @ m @ Jz)
        if not _is_zero(model.beta):
            dg = dg - model.beta * f.curvature[..., None, None] * g
        dg, da = dom.filter_rate(grid, dg), dom.filter_rate(grid, da)
        bad = ~f.ok
        nan = jnp.asarray(jnp.nan, g.dtype)
        if not tracked:
            return State(jnp.where(bad, nan, dg), jnp.where(bad, nan, da))
        dn = jax.jvp(_n, (a,), (da,))[1]
        # stabilisation rate: the current rate of change of the metrics, so the correction
        # never makes the ODE stiffer than the dynamics it follows
        relax = jax.lax.stop_gradient(_rate_scale(g, dg) + _rate_scale(a, da))
        dwy, ok_w = _tracker(grid, model).rate(grid, model, (g, _n(a), wy), (dg, dn), relax, args, t=t)
        bad = bad | ~ok_w
        dwy = jax.tree_util.tree_map(lambda x: jnp.where(bad, nan, x), dwy)
        return State(jnp.where(bad, nan, dg), jnp.where(bad, nan, da), dwy)

    return rhs


def map_velocity(grid, model: ActiveSolid, t, g, a):
    """``(w, ∂_t w)`` at the nodes: the physical map and its rate of change along the
    adiabatic dynamics (docs/theory.md §3.3), the tangent of ``(t, g, a) ↦ w`` along
    ``(1, ġ, ȧ)`` with ``(ġ, ȧ)`` the tension and T1 dynamics (one JVP, no finite
    difference). Eulerian velocities at an observed point ``x`` are ``∂_t w`` at the label
    that maps to ``x``."""
    t = jnp.asarray(t, g.dtype)
    rate = _vector_field(grid, model, tracked=False)(t, State(g, a), None)
    dg, da = rate.g, rate.a

    def w_of(t, g, a):
        return derive_fields(grid, model, t, g, a).w

    return jax.jvp(w_of, (t, g, a), (jnp.ones_like(t), dg, da))


def _rate_scale(g, dg):
    """``max_ξ |g⁻¹ ∂_t g|`` (Frobenius), the inverse time scale of the metric's change."""
    r = inv2(g) @ dg
    return jnp.max(jnp.sqrt(jnp.sum(r**2, axis=(-1, -2))))


@front_door("integrate")
def step_controller(stepsize_controller, keywords: dict, who: str, dtype=None) -> diffrax.AbstractStepSizeController:
    """The step-size controller of a dynamics front door: `stepsize_controller` (any diffrax
    controller), or ``diffrax.PIDController(rtol, atol)`` from the shorthand keywords
    ``rtol=`` and ``atol=`` removed from `keywords` (defaults for the state's `dtype`: 1e-8 and
    1e-10 in float64, 1e-5 and 1e-6 in float32, where 1e-8 lies below the roundoff and the
    step size collapses); any other keyword, both forms at once, or a tolerance that is not a
    positive number is an error naming `who`."""
    tols = {k: keywords.pop(k) for k in ("rtol", "atol") if k in keywords}
    if keywords:
        raise TypeError(f"{who}() got an unexpected keyword argument {sorted(keywords)[0]!r}")
    if stepsize_controller is not None:
        if tols:
            raise ValueError(f"{who}: give `stepsize_controller` or the shorthand "
                             f"{'/'.join(f'`{k}`' for k in tols)}, not both (set the tolerances on the controller)")
        if not isinstance(stepsize_controller, diffrax.AbstractStepSizeController):
            raise TypeError(f"{who}: `stepsize_controller` must be a diffrax step-size controller, got "
                            f"{type(stepsize_controller).__name__}")
        return stepsize_controller
    for k, v in tols.items():
        if not isinstance(v, jax.core.Tracer) and not (np.ndim(v) == 0 and np.isfinite(v) and float(v) > 0):
            raise ValueError(f"{who}: `{k}` must be a positive number, got {v!r}")
    dtype = jnp.float64 if dtype is None else dtype
    return diffrax.PIDController(rtol=tols.get("rtol", tolerance("dynamics_rtol", dtype)),
                                 atol=tols.get("atol", tolerance("dynamics_atol", dtype)))


def integrate(grid, g0, a0, *, model: ActiveSolid, ts, solver=None, stepsize_controller=None,
              max_steps: int = 4096, adjoint=None, dt0=None, **keywords):
    """Pure, jittable and differentiable core of :func:`simulate`: the states ``(g, a)`` at `ts`.

    One ``diffeqsolve`` with ``SaveAt(ts=ts)``; use it inside losses, ``jax.grad``,
    ``vmap`` and :func:`sweep`. Parameters of `model` (the drive, e.g. a
    :class:`FourierRate` bound to traced coefficients, γ_T1, β, B) and the initial metrics
    may be traced arrays. Failures surface as non-finite outputs (``throw=False``).

    **Gradients.** Reverse mode goes through diffrax's `adjoint` and, inside every
    evaluation, through the implicit gradients of the static solvers (one adjoint linear
    solve each; no solver iteration is unrolled). Memory of ``jax.grad`` (measured by
    ``benchmarks/bench_design.py``, torus 16², see ``benchmarks/RESULTS.md``):

    - ``RecursiveCheckpointAdjoint(checkpoints=n_steps)`` stores every step: memory
      linear in the steps (1.0 MiB at 100 steps, 3.4 MiB at 400), no recomputation;
    - ``RecursiveCheckpointAdjoint(checkpoints=c)`` stores `c` states and recomputes:
      with ``c = √n`` memory grows like √n (0.46 → 0.62 MiB from 100 to 400 steps);
    - the default ``RecursiveCheckpointAdjoint()`` (binomial checkpointing, about
      log n states when `max_steps` bounds the steps): 0.51 → 0.73 MiB.

    With a fixed step (``stepsize_controller=ConstantStepSize()``, `dt0`) set
    ``max_steps`` to the number of steps so the checkpoint schedule fits it.

    `solver`, `stepsize_controller`: diffrax objects (default ``Tsit5()`` and
    ``PIDController(rtol=1e-8, atol=1e-10)`` in float64, ``(1e-5, 1e-6)`` in float32); ``rtol=``/``atol=`` are a shorthand for that
    controller's tolerances.
    """
    solver = diffrax.Tsit5() if solver is None else solver
    controller = step_controller(stepsize_controller, keywords, "integrate", jnp.asarray(g0).dtype)
    adjoint = diffrax.RecursiveCheckpointAdjoint() if adjoint is None else adjoint
    ts = jnp.asarray(ts)
    term = diffrax.ODETerm(_vector_field(grid, model))
    y0 = _initial_state(grid, model, g0, a0, ts[0])
    sol = diffrax.diffeqsolve(term, solver, ts[0], ts[-1], dt0, y0, args=_ode_args(grid, model, y0),
                              stepsize_controller=controller, saveat=diffrax.SaveAt(ts=ts), max_steps=max_steps,
                              adjoint=adjoint, throw=False)
    return sol.ys.g, sol.ys.a
