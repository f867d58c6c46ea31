"""The public statics: each validates its common arguments once and dispatches once, to the
domain of its grid (the torus and the disk implement them in
their subpackages). Paper eqs. beltrami_g, beltrami_flow_Eulerian, g-isothermal,
stress-metric-relation, div_sigma_tot and Airy_linear; docs/theory.md §§1–3."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
from jaxtyping import Array, Complex, Float

from .domain import AbstractGrid, AbstractMap, AbstractOptions, as_map, domain_of
from .geometry import det2
from .resolution import default_resolution_tol, report_resolution
from .solutions import BeltramiSolution, EquilibriumSolution, LinearSolution
from .stress import Material, gather_material
from .tolerances import SolveControls
from .validate import check_metric, is_concrete, sanitize_metric, trusted
from .validate import front_door


@front_door("isothermal_coordinates")
def isothermal_coordinates(
    grid: AbstractGrid,
    g: Float[Array, "*grid 2 2"],
    *,
    options: AbstractOptions | None = None,
    throw: bool = True,
    resolution_tol: float | None = None,
    require_resolved: bool = False,
    **unknown,
) -> BeltramiSolution:
    """The g-isothermal reference map ``z(ξ)`` (paper eq. beltrami_g), on the torus, the disk or the tube.

    Solves ``∂̄z = μ_g ∂z`` for ``z = ξ + b ξ̄ + h(ξ)``. **Normalisation:** the answer
    is unique up to ``z → α z + β``; we fix the coefficient of ξ to 1 and the mean
    of the periodic part to 0. In these coordinates ``g = λ_g² I`` (see
    :func:`conformal_factor`).

    **Arguments:**

    - `grid`: a grid of any domain (:class:`PeriodicGrid`, :class:`DiskGrid`, :class:`TubeGrid`).
    - `g`: tension metric, shape ``(*grid.shape, 2, 2)``, SPD at every node.
    - `options`: the options object of the grid's domain (None: its defaults): the Beltrami
      `solver` of :class:`TorusOptions`; the `solver`, `normalization` and `residual_tol` of
      :class:`DiskOptions`.
    - `throw`: raise :class:`ConvergenceError` when the solve fails.
    - `resolution_tol`, `require_resolved`: a converged map whose spectral-tail estimate
      ``.resolution`` exceeds `resolution_tol` (default ``1e-6`` in float64) emits a
      :class:`ResolutionWarning`, or raises :class:`ResolutionError` with `require_resolved`
      (eager calls only; the verdict is also ``.resolved``).

    **Returns:** a :class:`BeltramiSolution`; ``.values`` are the node positions
    ``z(ξ)``; on the torus ``.map.affine`` is the pair ``(1, b)``.

    **On a** :class:`DiskGrid` the map is a :class:`DiskMap` and ``DiskOptions.normalization``
    picks the boundary condition: ``"natural"`` (default, paper eq. natural_bcs:
    ``λ_g = 1`` on the boundary; gauge ``z(0) = 0``, ``arg ∂_ξ z(0) = 0``; the
    physical domain ``Ω = z(D)`` is an output, ``map.boundary()``) or ``"disk"``
    (onto the unit disk, ``z(0) = 0``, rotation fixed by the Riemann map ``h: Ω → D``
    having ``h'(0) > 0``; see :func:`disk_normalization`). An options object of another
    domain is a ``TypeError``. **One policy on every grid:** ``converged`` says the discrete equations were solved (and, on the disk,
    the map does not fold and that residual is below `residual_tol`); ``resolved`` says the
    grid resolves the map. A converged map that is not resolved warns
    (:class:`ResolutionWarning`) and does not raise unless ``require_resolved=True``;
    ``throw=True`` raises :class:`ConvergenceError` only when the solve failed.

    With ``throw=False`` under a transformation (jit, grad, an ODE step), an invalid
    metric (NaN, not SPD) gives ``converged == False`` and NaN values, not an error.
    """
    dom = domain_of(grid)
    dom.reject_keywords("isothermal_coordinates", unknown)
    options = dom.check_options(options)
    good = None
    if not throw and not is_concrete(g) and not trusted(g):
        # traced, non-throwing use (inside an ODE step or a line search): an invalid trial
        # metric gives converged=False and NaN values instead of a run-time error
        grid.check_field(g, "g", (2, 2))
        g, good = sanitize_metric(jnp.asarray(g))
    sol = dom.isothermal(grid, g, options, throw=throw)
    if good is None:
        tol = default_resolution_tol(sol.residual.dtype) if resolution_tol is None else resolution_tol
        report_resolution("isothermal_coordinates", grid, sol.converged, sol.resolution, tol, require_resolved)
        return sol
    nan = jnp.asarray(jnp.nan, sol.residual.dtype)
    flagged = jax.tree_util.tree_map(
        lambda x: jnp.where(good, x, nan.astype(x.dtype)) if eqx.is_inexact_array(x) else x, sol.map)
    result = lx.RESULTS.where(good, sol.result, lx.RESULTS.singular)
    return BeltramiSolution(flagged, result, sol.num_steps, jnp.where(good, sol.residual, nan))


@front_door("beltrami_flow")
def beltrami_flow(
    grid: AbstractGrid,
    z: AbstractMap | Complex[Array, "..."],
    f: Complex[Array, "*grid"],
    *,
    options: AbstractOptions | None = None,
    throw: bool = True,
    **unknown,
) -> BeltramiSolution:
    """Solve the flow form ``∂̄_z ż = f`` (paper eq. beltrami_flow_Eulerian).

    `z` is the current isothermal map and `f` is sampled at the Lagrangian nodes
    (``f[i, j] = f(z(ξ_ij))``). In ξ-coordinates the equation is the inhomogeneous
    Beltrami equation ``∂̄_ξ ż - μ ∂_ξ ż = f · conj(∂_ξ z) (1 - |μ|²)``, ``μ = μ_z``,
    solved by the same machinery as :func:`isothermal_coordinates`. The velocity
    ``ż`` is unique up to adding ``α z + β``; we return the solution whose
    coefficient of ξ is zero and whose periodic part has zero mean.

    `options`: the options object of the grid's domain, as in :func:`isothermal_coordinates`
    (whose map `z` is). **On a** :class:`DiskGrid` the solution's map holds the velocity ``ż``
    at the nodes; with ``DiskOptions(normalization="natural")`` it satisfies
    ``Re ∂_z ż = trace_rate`` on ``∂Ω`` (``DiskOptions.trace_rate = m_zz̄/4`` at the rim
    nodes; the corrected form of the paper's boundary condition, the rate of ``λ_g|∂Ω = 1``);
    ``normalization="disk"`` keeps the unit disk invariant (``z`` disk-normalised); the method
    is the jvp of the natural map (docs/theory.md §3.1).
    """
    dom = domain_of(grid)
    dom.reject_keywords("beltrami_flow", unknown)
    return dom.beltrami_flow(grid, z, f, dom.check_options(options), throw=throw)


@front_door("conformal_factor")
def conformal_factor(grid: AbstractGrid, g: Float[Array, "*grid 2 2"], z=None) -> Float[Array, "*grid"]:
    """Conformal factor ``λ_g`` with ``g = λ_g² I`` in the isothermal coordinates ``z``
    (paper eq. g-isothermal): ``λ_g = (det g)^{1/4} / sqrt(det Dz)``.

    If `z` is None it is computed with :func:`isothermal_coordinates`; it may be a map or its
    node positions (e.g. ``traj.z[k]``).
    """
    g = check_metric(grid, jnp.asarray(g), "g")
    if z is None:
        z = isothermal_coordinates(grid, g).map
    zz, zzb = as_map(grid, z, "z").wirtinger()
    jz = jnp.abs(zz) ** 2 - jnp.abs(zzb) ** 2
    return det2(g) ** 0.25 / jnp.sqrt(jz)


@front_door("equilibrium")
def equilibrium(
    grid: AbstractGrid,
    g: Float[Array, "*grid 2 2"],
    material: Material | None = None,
    *,
    options: AbstractOptions | None = None,
    rtol: float | None = None,
    max_steps: int = 50,
    throw: bool = True,
    resolution_tol: float | None = None,
    require_resolved: bool = False,
    fallback: bool | None = None,
    **keywords,
) -> EquilibriumSolution:
    """Force-balanced physical configuration ``w(ξ)`` of the tension metric `g`, on the torus, the disk or the tube.

    Solves ``∂α(σ_αβ - p δ_αβ) = 0`` (paper eqs. stress-metric-relation, pressure_constitutive,
    div_sigma_tot) by Newton–Krylov on the energy of docs/theory.md §3.2, from the isothermal
    reference ``z`` scaled to mean pressure balance.

    **Arguments:**

    - `grid`: a grid of any domain (:class:`PeriodicGrid`, :class:`DiskGrid`, :class:`TubeGrid`).
    - `g`: tension metric ``(*grid.shape, 2, 2)`` (units of ``p0²``, see module docs).
    - `material`: the tissue's :class:`Material`: its equation of state (`bulk_modulus` ``B``
      of ``P(n) = p0 (1 + B (n - 1))``, or an `eos` callable ``n ↦ P(n)``), the reference
      pressure `p0` and the cell `density` per unit ξ-area in units of ``n0`` (scalar or
      field). The keywords ``density=``, ``bulk_modulus=``, ``p0=`` and ``eos=`` are a
      shorthand for the same object (``equilibrium(grid, g, bulk_modulus=2.0)`` is
      ``equilibrium(grid, g, Material(bulk_modulus=2.0))``); give one form, not both.
    - `options`: the options object of the grid's domain (None: its defaults; another
      domain's is a ``TypeError``): :class:`TorusOptions` (`macro_deformation` imposes the
      macroscopic deformation gradient ``F̄``, the periods then fixed and ``mean_stress`` the
      homogenised stress; default free periods, zero macroscopic stress), :class:`DiskOptions`
      (the rim condition `boundary`, the backend `solver`, `refine`, `max_grid`),
      :class:`TubeOptions` (the two rims' conditions `rims`, `refine`, `max_grid`).
    - `rtol`, `max_steps`: Newton's tolerance (default ``1e-11`` in float64, ``1e-5`` in
      float32) and step budget; `throw`: raise :class:`ConvergenceError` if it fails.
    - `resolution_tol`: threshold of the ``resolved`` verdict (default ``1e-6`` in float64,
      ``1e-4`` in float32). A solve that converged but is not resolved emits a
      :class:`ResolutionWarning` naming the estimate and a finer grid; with
      `require_resolved` it raises :class:`ResolutionError` instead.

    **Robustness.** Newton from the isothermal reference fails on strongly anisotropic
    metrics (the energy's Hessian there is indefinite). When it does, the solver descends the
    energy by L-BFGS in flat-Navier-preconditioned variables and runs Newton again from
    there (`descent_steps` counts the L-BFGS steps); the gradient is the same implicit
    adjoint at the root either way. On the disk it applies to the rims whose load has a
    potential: free, clamped, dead-load traction, isotropic follower loads. With a bending
    cable a failed Newton first follows the equilibrium in K. `fallback`: ``None``
    (default) uses them in eager calls only; ``True`` also under ``jit``/``grad``/``vmap`` (a larger
    program; on the disk the K continuation is a traced loop); ``False`` never.

    **Returns** the domain's :class:`TorusEquilibriumSolution` (with `mean_stress`),
    :class:`DiskEquilibriumSolution` (the rim's `boundary_residual`, `multipliers`,
    `truncation`, `diagnosis`) or :class:`TubeEquilibriumSolution` (both rims';
    ``w.period`` the physical circumference).

    **The domains.** On a :class:`TubeGrid` (periodic around, ``ξ1 ∈ [0, C)``, two rims along,
    ``ξ2 ∈ [0, H]``): Fourier × Chebyshev collocation with one condition per rim and the
    physical circumference as an unknown (docs/theory.md "The tube"). On a :class:`DiskGrid`:
    spectral collocation with the rim condition ``DiskOptions.boundary`` (``"free"``, default,
    :class:`Free`, :class:`Traction`, :class:`StressTraction`, :class:`Clamped` or
    :class:`Mixed`; ``B > 1/2`` unless part of the rim is clamped) and the backend
    ``DiskOptions.solver`` (:class:`KrylovCollocation`, default, or :class:`DenseCollocation`).
    **Refinement** (``refine=True`` in the disk's or the tube's options) re-solves on doubled
    grids from the interpolated coarse solution until the result is resolved, `max_grid` is
    reached, the estimate stops falling, or the diagnosis (``solution.diagnosis``, e.g. a
    creased free rim) says no grid can resolve it; ``solution.refinement`` lists the grids.
    `g` and the density may then be callables of ξ. A converged, unresolved solution carries
    a :class:`RimDiagnosis` naming what limits it.

    **Stability.** ``B ≤ 0`` is rejected always (the isogonal mode is soft, paper case iv),
    ``B ≤ 1/2`` with free periods (the total bulk modulus ``(B - 1/2) p0`` is not positive,
    paper case iii); a callable EOS is checked with ``B_eff = P'(n̄)/p0``.
    """
    dom, material = domain_of(grid), gather_material(material, keywords, "equilibrium")
    dom.reject_keywords("equilibrium", keywords)
    controls = SolveControls(rtol, max_steps, throw, resolution_tol, require_resolved, fallback)
    return dom.equilibrium(grid, g, dom.check_options(options), material, controls)


@front_door("linear_equilibrium")
def linear_equilibrium(grid: AbstractGrid, log_lambda, delta_n, material, *,
                       options: AbstractOptions | None = None, resolution_tol: float | None = None,
                       require_resolved: bool = False, **keywords) -> LinearSolution:
    """Linearised equilibrium (paper Sect. "Linearized theory"; corrections in docs/theory.md §2).

    On the torus (free periods) it solves the Airy biharmonic: ``u = e z + ∇θ`` with
    ``Δ²θ = Δδn - Δ log λ_g / B`` (corrected eq. Airy_linear) and returns a
    :class:`TorusLinearSolution`. On a :class:`DiskGrid` it solves the Navier form
    ``Δu + (2B-1)∇(∇·u) = 2∇(Bδn - log λ_g)`` with the rim condition ``DiskOptions.boundary``
    (default ``"free"``; ``DiskOptions.solver`` picks the backend) and returns a
    :class:`DiskLinearSolution`. `options`: the options object of the grid's domain.

    `material`: the :class:`Material` (its `bulk_modulus` ``B`` and `p0`; the linear theory
    is the expansion about ``n = 1`` of the linear equation of state), or ``B`` itself as a
    number (with ``p0=`` as a keyword, default 1). `log_lambda`, `delta_n`: the
    perturbations ``log λ_g`` and ``δn`` (fields on the grid or scalars).

    `resolution_tol`, `require_resolved`: as in :func:`equilibrium` (a displacement the
    grid does not resolve warns, or raises with `require_resolved`)."""
    dom = domain_of(grid)
    if not isinstance(material, Material):  # the number B, with p0 as a keyword
        material = gather_material(None, {"bulk_modulus": material, **{k: keywords.pop(k) for k in ("p0",)
                                                                        if k in keywords}}, "linear_equilibrium")
    dom.reject_keywords("linear_equilibrium", keywords)
    if material.eos is not None or material.bulk_modulus is None:
        raise ValueError("linear_equilibrium: the linear theory needs `material.bulk_modulus` (B of the linear "
                         "equation of state), not an `eos` callable")
    if not (isinstance(material.density, (int, float)) and float(material.density) == 1.0):
        raise ValueError("linear_equilibrium: give the density perturbation as `delta_n`, not `material.density`")
    return dom.linear_equilibrium(grid, log_lambda, delta_n, material.bulk_modulus, material.p0,
                                  dom.check_options(options), resolution_tol=resolution_tol,
                                  require_resolved=require_resolved)
