"""Stress–metric relation, equations of state, and the force-balance energy.

Units: lengths are Lagrangian/physical lengths, the tension metric ``g`` is
non-dimensionalised by ``p0²`` (paper, below eq. metric_transform), so that
``σ = p0 εᵀ sqrt(g_r) ε`` has units of ``p0`` (a 2-D pressure, force/length).
Cell densities are in units of the reference density ``n0`` defined by
``P(n0) = p0``.
"""

from __future__ import annotations

from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .geometry import EPSILON, det2, inv2, sqrtm_spd
from .domain import AbstractGrid, AbstractMap, as_map
from .validate import _fail, check_metric, check_scalar_field
from .validate import front_door


class LinearEOS(eqx.Module):
    """Linearised equation of state ``P(n) = p0 (1 + B (n/n0 - 1))`` (paper Sect. linearized).

    `bulk_modulus` is the non-dimensional cellular bulk modulus ``B``; ``n`` is
    measured in units of ``n0``. ``B = 1`` is the ideal gas ``p = p0 n/n0``.
    """

    bulk_modulus: float | Array
    p0: float | Array = 1.0

    def __call__(self, n):
        return self.p0 * (1 + self.bulk_modulus * (n - 1))


def physical_density(grid: AbstractGrid, w: AbstractMap, density=1.0) -> Float[Array, "n n"]:
    """Cell density in the physical configuration, ``n(r) = n_ξ / det(∂r/∂ξ)`` (docs/theory.md §2)."""
    density = check_scalar_field(grid, density, "density", positive=True)
    return density / det2(as_map(grid, w).jacobian())


def pressure(grid: AbstractGrid, w: AbstractMap, eos: Callable, density=1.0) -> Float[Array, "n n"]:
    """Pressure ``p = P(n)`` of the embedding `w` (paper eq. pressure_constitutive, corrected density)."""
    return eos(physical_density(grid, w, density))


def stress_from_jacobian(F: Float[Array, "... 2 2"], g: Float[Array, "... 2 2"], p0=1.0) -> Float[Array, "... 2 2"]:
    """Tensile Cauchy stress ``σ = p0 εᵀ sqrt(g_r) ε`` with ``g_r = F⁻ᵀ g F⁻¹`` (paper eq. stress-metric-relation)."""
    Finv = inv2(F)
    g_r = jnp.swapaxes(Finv, -1, -2) @ g @ Finv
    s = sqrtm_spd(g_r)
    eps = EPSILON.astype(F.dtype)
    return p0 * (eps.T @ s @ eps)


@front_door("cauchy_stress")
def cauchy_stress(grid: AbstractGrid, g: Float[Array, "n n 2 2"], w: AbstractMap, p0=1.0) -> Float[Array, "n n 2 2"]:
    """Tensile Cauchy stress of the embedding ``w(ξ)`` of the tension metric ``g``.

    Implements the stress–metric relation ``σ² = p0² εᵀ g(r) ε`` (paper eq.
    stress-metric-relation), with ``g(r)`` the metric pushed forward by ``w`` (eq.
    metric_transform). Equivalent to the SVD form eq. stress_w_cartesian. The
    result is in physical Cartesian components, at the Lagrangian nodes.

    **Arguments:** `grid`; `g` of shape ``(*grid.shape, 2, 2)``; `w` a
    :class:`PeriodicMap` or :class:`DiskMap` (orientation preserving), or its node positions
    (an array such as ``traj.w[k]``: see ``grid.map``); `p0` the reference pressure.
    """
    g = check_metric(grid, jnp.asarray(g), "g")
    F = as_map(grid, w).jacobian()
    F = _fail(F, jnp.any(det2(F) <= 0), "`w` folds: det Dw <= 0 at some node")
    return stress_from_jacobian(F, g, p0)


@front_door("total_stress")
def total_stress(
    grid: AbstractGrid, g, w: AbstractMap, *, eos: Callable | None = None, density=1.0, p0=1.0, bulk_modulus=None
) -> Float[Array, "n n 2 2"]:
    """Total stress ``σ^tot = σ - p I`` (paper eq. sigma_tot) with ``p = P(n)``.

    Give either an `eos` callable or a `bulk_modulus` (then ``LinearEOS(B, p0)``).
    """
    eos = resolve_eos(eos, bulk_modulus, p0)
    sig = cauchy_stress(grid, g, w, p0)
    p = pressure(grid, w, eos, density)
    return sig - p[..., None, None] * jnp.eye(2, dtype=sig.dtype)


def resolve_eos(eos, bulk_modulus, p0):
    if eos is not None and bulk_modulus is not None:
        raise ValueError("give either `eos` or `bulk_modulus`, not both")
    if eos is None:
        if bulk_modulus is None:
            raise ValueError("`bulk_modulus` (or an `eos` callable) is required")
        # an array, not a Python float: jitted solvers would otherwise compile once per value of B
        dtype = jnp.result_type(p0) if jnp.issubdtype(jnp.result_type(p0), jnp.floating) else None
        return LinearEOS(jnp.asarray(bulk_modulus, dtype), p0)
    if not callable(eos):
        raise TypeError(f"`eos` must be callable n -> P(n), got {type(eos).__name__}")
    return eos


def tension_energy_density(F: Float[Array, "... 2 2"], g: Float[Array, "... 2 2"], p0=1.0) -> Float[Array, "..."]:
    """``W_t = p0 sqrt(det g) ‖F g^{-1/2}‖_*`` per unit ξ-area (docs/theory.md §3.2).

    Uses ``‖A‖_* = sqrt(‖A‖_F² + 2 det A)`` and ``det g · g⁻¹ = εᵀ g ε``, so no matrix
    square root is needed: ``W_t = p0 sqrt(tr(F εᵀgε Fᵀ) + 2 sqrt(det g) det F)``.
    """
    eps = EPSILON.astype(F.dtype)
    adj = eps.T @ g @ eps
    t = jnp.einsum("...ab,...bc,...ac->...", F, adj, F)
    return p0 * jnp.sqrt(t + 2 * jnp.sqrt(det2(g)) * det2(F))


# Gauss–Legendre nodes and weights on [0, 1] for the pressure energy (exact to degree 47)
_GL_X, _GL_WX = np.polynomial.legendre.leggauss(24)
_GL_T, _GL_W = (_GL_X + 1) / 2, _GL_WX / 2


def pressure_energy_density(J: Float[Array, "..."], density, eos: Callable) -> Float[Array, "..."]:
    """``W_p(J) = -∫₁ᴶ P(n_ξ/j) dj`` per unit ξ-area (docs/theory.md §3.2), for any callable EOS.

    A 24-point Gauss–Legendre rule on ``[1, J]``; ``∂W_p/∂J = -P(n_ξ/J)`` holds to the rule's
    accuracy (relative error below 1e-13 for the linear EOS with ``J`` in [0.2, 5]). Used only by the
    energy-descent start of the force-balance solvers, whose line search needs energy values;
    the Newton residual uses ``P`` itself.
    """
    t = jnp.asarray(_GL_T, J.dtype)
    wq = jnp.asarray(_GL_W, J.dtype)
    j = 1.0 + (J[..., None] - 1.0) * t
    return -(J - 1.0) * jnp.sum(wq * eos(jnp.asarray(density, J.dtype)[..., None] / j), axis=-1)


def tension_piola(F, g, p0=1.0):
    """Tensile first Piola stress ``∂W_t/∂F`` per unit ξ-area."""
    return jax.grad(lambda F_: jnp.sum(tension_energy_density(F_, g, p0)))(F)


def first_piola(F, g, density, eos: Callable, p0=1.0):
    """First Piola stress ``∂W/∂F = ∂W_t/∂F - P(n_ξ/J) J F⁻ᵀ`` per unit ξ-area.

    The pressure part is the derivative of ``W_p(J) = -∫ P(n_ξ/J) dJ``; it is formed
    directly so any callable EOS works.
    """
    dWt = tension_piola(F, g, p0)
    J = det2(F)
    p = eos(density / J)
    cof = jnp.swapaxes(inv2(F), -1, -2) * J[..., None, None]
    return dWt - p[..., None, None] * cof


def pressure_balance_scale(eos: Callable, n_bar, lam_bar, p0, dtype, bending=0.0):
    """Uniform scale ``s`` of the isothermal reference at which mean pressure balances
    mean tension, ``s P(n̄/s²) = p0 λ̄ - K/(2 s²)`` (a few safeguarded Newton steps); the
    starting point of the nonlinear force-balance solvers. `bending`: a rim cable's mean
    bending stiffness ``K`` on the disk (on a circle of radius ``s`` it acts as the line
    tension ``-K/(2s²)``; a line tension ``Γ`` is part of ``p0 λ̄``)."""
    from jax import lax

    def balance(s):
        return s * eos(n_bar / s**2) - p0 * lam_bar + bending / (2 * s**2)

    def newton_s(_, s):
        f, df = jax.value_and_grad(balance)(s)
        return jnp.clip(s - f / jnp.where(df == 0, 1.0, df), 0.2 * s, 5.0 * s)

    return lax.fori_loop(0, 30, newton_s, jnp.asarray(1.0, dtype))


def check_eos_stability(eos: Callable, p0, n_bar, free: bool, remedy: str):
    """Return ``B_eff = P'(n̄)/p0``, failing with a clear message when the EOS is unstable.

    ``B ≤ 0`` is always rejected (the isogonal potential is a soft mode, paper special
    case iv); ``B ≤ 1/2`` is rejected when the total area is free (the total bulk modulus
    ``(B - 1/2) p0`` is not positive, case iii). `remedy` completes the second message.
    """
    from .validate import _fail

    B_eff = jax.grad(lambda n: eos(n) / p0)(n_bar)
    B_eff = _fail(B_eff, ~(B_eff > 0), "unstable equation of state: bulk modulus B must be > 0 "
                  "(B = 0 makes the isogonal potential a soft mode, paper special case iv)")
    if free:
        B_eff = _fail(B_eff, ~(B_eff > 0.5), "unstable: B must be > 1/2 (the total bulk modulus (B - 1/2) p0 "
                      f"must be positive, paper special case iii); {remedy}")
    return B_eff


def _concrete(x) -> np.ndarray | None:
    """`x` as a NumPy array where it is concrete (not traced), else None."""
    try:
        return np.asarray(x)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError, TypeError):
        return None


class Material(eqx.Module):
    """The tissue's constitutive constants: its equation of state, its reference pressure and
    its cell density (paper eqs. stress-metric-relation, pressure_constitutive; docs/theory.md
    §3.2). One object for every front door: :func:`equilibrium`, :func:`linear_equilibrium`,
    :class:`ActiveSolid` (``material=``), :func:`activesolid_jax.cells.equilibrium` and
    :func:`activesolid_jax.cells.simulate`, and the configuration's ``model`` section.

    **Fields:**

    - `bulk_modulus`: ``B`` of the linear EOS ``P(n) = p0 (1 + B (n - 1))`` (units ``p0``;
      ``n`` in units of ``n0``). Give it or `eos`.
    - `p0`: the reference pressure ``P(n0)`` (a 2-D pressure, force per length; the unit of
      the tension metric is ``p0²``).
    - `eos`: instead of `bulk_modulus`, any callable ``n ↦ P(n)``.
    - `density`: the cell density per unit ξ-area in units of ``n0``, a scalar or a field
      ``(*grid.shape)`` (statics; the dynamics evolve their own, the cells have their tiling's).

    Its fields may be traced (``jax.grad`` with respect to `bulk_modulus`, `p0` or
    `density`); concrete numbers are checked at construction, fields on their grid.
    """

    bulk_modulus: float | Array | None = None
    p0: float | Array = 1.0
    eos: Callable | None = None
    density: float | Array = 1.0

    def __check_init__(self):
        if self.eos is not None and self.bulk_modulus is not None:
            raise ValueError("Material: give either `eos` or `bulk_modulus`, not both")
        if self.eos is not None and not callable(self.eos):
            raise TypeError(f"Material: `eos` must be callable n -> P(n), got {type(self.eos).__name__}")
        for name, positive in (("p0", True), ("bulk_modulus", False), ("density", True)):
            v = getattr(self, name)
            # numbers here; a field (or a callable density of ξ) is checked on its grid by `at`,
            # so a device array is not copied to the host at every construction
            x = None if callable(v) or np.ndim(v) > 0 else _concrete(v)
            if x is None or (v is None and name == "bulk_modulus"):
                continue
            if x.dtype.kind not in "biuf":
                raise TypeError(f"Material: `{name}` must be a number or a real array, got {type(v).__name__}")
            if not np.all(np.isfinite(x)):
                raise ValueError(f"Material: `{name}` must be finite, got {x}")
            if positive and not np.all(x > 0):
                raise ValueError(f"Material: `{name}` must be positive, got {x}")

    def resolved_eos(self, dtype=None) -> Callable:
        """The equation of state: `eos`, or ``LinearEOS(B, p0)``; an error names the missing
        `bulk_modulus`."""
        p0 = self.p0 if dtype is None else jnp.asarray(self.p0, dtype)
        return resolve_eos(self.eos, self.bulk_modulus, p0)

    def at(self, grid: AbstractGrid, g) -> "MaterialField":
        """The material at the nodes of `grid` with the tension metric `g` (both checked):
        the :class:`MaterialField` the solvers use."""
        return MaterialField.from_arguments(grid, g, self.density, self.bulk_modulus, self.p0, self.eos)


_MATERIAL_KEYWORDS = ("density", "bulk_modulus", "p0", "eos")


def gather_material(material, keywords: dict, who: str, defaults: dict | None = None) -> Material:
    """The :class:`Material` of a front door: `material`, or one built from the keyword
    convenience form (``density=``, ``bulk_modulus=``, ``p0=``, ``eos=``, removed from
    `keywords`; `defaults` fill the ones not given). Both at once, or a `material` that is
    not a :class:`Material`, is an error naming `who`."""
    given = {k: keywords.pop(k) for k in _MATERIAL_KEYWORDS if k in keywords}
    if material is None:
        try:
            return Material(**{**(defaults or {}), **given})
        except (ValueError, TypeError) as err:
            raise type(err)(f"{who}: {err}") from None
    if not isinstance(material, Material):
        raise TypeError(f"{who}: `material` must be an activesolid_jax.Material, got {type(material).__name__}")
    if given:
        raise ValueError(f"{who}: give `material` or the keywords {', '.join(f'`{k}`' for k in given)}, not both")
    return material


class MaterialField(eqx.Module):
    """The tissue's material at the Lagrangian nodes: what the force balance needs besides the
    map (docs/theory.md §3.2); built by :meth:`Material.at`.

    **Fields:** `g`, the tension metric ``(*grid.shape, 2, 2)`` (units of ``p0²``);
    `density`, the cell density per unit ξ-area ``(*grid.shape)`` (units ``n0``); `eos`, the
    equation of state ``n ↦ P(n)`` (e.g. :class:`LinearEOS`); `p0`, the reference pressure.

    Its methods are the pointwise constitutive laws at a deformation gradient ``F = Dw``:
    the energy density ``W = W_t + W_p`` and its first Piola stress (paper eqs.
    stress-metric-relation, pressure_constitutive), and the Cauchy stresses.
    """

    g: Float[Array, "*grid 2 2"]
    density: Float[Array, "*grid"]
    eos: Callable
    p0: Float[Array, ""]

    @classmethod
    def from_arguments(cls, grid: AbstractGrid, g, density=1.0, bulk_modulus=None, p0=1.0,
                       eos: Callable | None = None) -> "MaterialField":
        """Validated material from the front doors' arguments: `g` SPD on `grid`, `density`
        positive (scalar or field), `p0 > 0`, and either `bulk_modulus` (``LinearEOS(B, p0)``)
        or an `eos` callable."""
        g = check_metric(grid, jnp.asarray(g), "g")
        dtype = g.dtype
        density = check_scalar_field(grid, jnp.asarray(density, dtype), "density", positive=True)
        p0 = jnp.asarray(p0, dtype)
        p0 = _fail(p0, ~(p0 > 0), "`p0` must be positive")
        return cls(g, density, resolve_eos(eos, bulk_modulus, p0), p0)

    def stop_gradient(self) -> "MaterialField":
        """The same material with no gradient flowing through its arrays."""
        dynamic, static = eqx.partition(self, eqx.is_array)
        return eqx.combine(jax.lax.stop_gradient(dynamic), static)

    def energy_density(self, F):
        """``W = W_t(F; g) + W_p(det F)`` per unit ξ-area (docs/theory.md §3.2)."""
        return tension_energy_density(F, self.g, self.p0) + pressure_energy_density(det2(F), self.density, self.eos)

    def piola(self, F):
        """First Piola stress ``∂W/∂F`` per unit ξ-area (:func:`first_piola`)."""
        return first_piola(F, self.g, self.density, self.eos, self.p0)

    def tension_piola(self, F):
        """Tensile first Piola stress ``∂W_t/∂F`` (its scale measures the force residual)."""
        return tension_piola(F, self.g, self.p0)

    def stresses(self, F):
        """``(σ, p, σ - p I, n)``: the tensile Cauchy stress, the pressure ``P(n)``, the total
        stress and the physical density ``n = n_ξ / det F`` at `F`."""
        sigma = stress_from_jacobian(F, self.g, self.p0)
        n_phys = self.density / det2(F)
        p = self.eos(n_phys)
        return sigma, p, sigma - p[..., None, None] * jnp.eye(2, dtype=sigma.dtype), n_phys

    def stability(self, n_bar, free: bool, remedy: str):
        """``B_eff = P'(n̄)/p0``, failing on an unstable EOS (:func:`check_eos_stability`)."""
        return check_eos_stability(self.eos, self.p0, n_bar, free, remedy)


def linear_stress_from_gradient(H, log_lambda, delta_n, B, p0):
    """The linearised total stress ``p0 [½(∇u + ∇uᵀ - ∇·u I) + ((B - ½)∇·u - Bδn + log λ) I]``
    from the displacement gradient ``H = ∇u`` (paper eq. effective_hooke with the corrected sign
    of ``δn``, docs/theory.md §2); pointwise, so every domain's linear theory uses it."""
    div = H[..., 0, 0] + H[..., 1, 1]
    eye = jnp.eye(2, dtype=H.dtype)
    sym = 0.5 * (H + jnp.swapaxes(H, -1, -2)) - 0.5 * div[..., None, None] * eye
    iso = (B - 0.5) * div - B * delta_n + log_lambda
    return p0 * (sym + iso[..., None, None] * eye)


def airy_stress(grid, theta, p0=1.0) -> Float[Array, "*grid 2 2"]:
    """``σ^tot_αβ = p0 (∂α∂β θ - Δθ δαβ)`` (eq. Airy_stress_continuum, with Δθ for the printed
    Δ²θ), on a :class:`PeriodicGrid` or a :class:`DiskGrid` (spectral derivatives of either)."""
    H = grid.jacobian(grid.gradient(theta))
    lap = H[..., 0, 0] + H[..., 1, 1]
    return p0 * (H - lap[..., None, None] * jnp.eye(2, dtype=H.dtype))
