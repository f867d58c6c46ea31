"""Low-dimensional parametrizations of the active tension rate ``m(ξ, t)`` for inverse design.

The rate is the symmetric tensor ``m = g⁻¹∂_t g`` of :class:`ActiveSolid`, given in the
tissue's isothermal frame (paper eq. m_definition). In complex form it has a *shear*
part ``m_zz = m11 - m22 + 2i m12`` (which drives the QC flow ``∂̄_z ż = m_zz/4``, eq.
beltrami_flow_Eulerian) and a *trace* part ``m_zz̄ = m11 + m22`` (isotropic tension
growth). A basis writes

    m_zz(ξ, t)  = Σ_{j,k} (c_{jk0} + i c_{jk1}) P_j(t) φ_k(ξ)
    m_zz̄(ξ, t) = Σ_{j,k} c_{jk2} P_j(t) φ_k(ξ)

with real coefficients ``c`` of shape ``(n_time, n_modes, n_components)`` (the
``params`` pytree the optimizers see), ``P_j`` Legendre polynomials on the time span and
``φ_k`` real spatial modes: Fourier modes on the torus (:class:`FourierRate`), Zernike
polynomials on the disk (:class:`ZernikeRate`).

**Bounded anisotropy (constrained variant).** With ``bound = s`` the shear part is
squashed pointwise, ``m_zz → s tanh(|m_zz|/s) m_zz/|m_zz|``, so ``|m_zz| < s``. Since
``g⁻¹∂_t g = Dz⁻¹ m Dz`` (``g = λ² DzᵀDz`` in isothermal coordinates), the generalised
eigenvalues of ``g`` grow at rates within the eigenvalues of ``m``, whose gap is
``|m_zz|``. Hence the condition number ``K`` of ``g`` obeys ``d log K/dt ≤ |m_zz| < s`` and

    |μ_g(ξ, t)| = tanh(log K / 4) ≤ tanh((log K(0) + s (t - t0)) / 4) < 1

along every trajectory without passive T1s (Ricci flow is isotropic and does not
count); passive T1s add at most ``4γ`` to ``s`` because ``|μ_{z|w}| < 1``. The adjacency
metric obeys the same bound with rate ``4γ``. The bound is returned by
:meth:`AbstractRateBasis.mu_bound` and tested along simulated trajectories: it is
nearly sharp for a saturated drive, and on a grid it holds up to the truncation error
of ``g = λ² DzᵀDz`` (measured 3e-4 relative at 16², 2e-5 at 32² for a saturated random
drive).
"""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .dynamics import rate_from_complex

_COMPONENTS = {"shear": (0, 1), "trace": (2,)}


def _legendre(n: int, s):
    """``P_0..P_{n-1}`` at ``s ∈ [-1, 1]`` (Bonnet recursion), stacked on axis 0."""
    out = [jnp.ones_like(s)]
    if n > 1:
        out.append(s)
    for j in range(1, n - 1):
        out.append(((2 * j + 1) * s * out[j] - j * out[j - 1]) / (j + 1))
    return jnp.stack(out[:n])


def squash_shear(m_zz, bound):
    """``s tanh(|m_zz|/s) m_zz/|m_zz|``: smooth (also at 0), odd, and ``|·| < s``."""
    x2 = (jnp.real(m_zz) ** 2 + jnp.imag(m_zz) ** 2) / bound**2
    small = x2 < 1e-12
    x = jnp.sqrt(jnp.where(small, 1.0, x2))
    factor = jnp.where(small, 1.0 - x2 / 3.0, jnp.tanh(x) / x)
    return m_zz * factor


class AbstractRateBasis(eqx.Module):
    """A linear (optionally squashed) basis for ``m(ξ, t)``; see the module docstring.

    Subclasses provide the spatial modes ``modes`` (shape ``(n_modes, *grid.shape)``).
    """

    grid: eqx.AbstractVar[object]
    modes: eqx.AbstractVar[Array]
    n_time: eqx.AbstractVar[int]
    t_span: eqx.AbstractVar[tuple[float, float]]
    components: eqx.AbstractVar[tuple[str, ...]]
    bound: eqx.AbstractVar[float | None]

    @property
    def n_modes(self) -> int:
        return int(self.modes.shape[0])

    @property
    def shape(self) -> tuple[int, int, int]:
        """Shape of the coefficient array ``(n_time, n_modes, n_components)``."""
        return (self.n_time, self.n_modes, 3 if "trace" in self.components else 2)

    def zeros(self, dtype=None) -> Float[Array, "n_time n_modes n_comp"]:
        return jnp.zeros(self.shape, dtype=jnp.result_type(float) if dtype is None else dtype)

    def _check(self, params):
        params = jnp.asarray(params)
        if params.shape != self.shape:
            raise ValueError(f"`params` must have shape {self.shape} (n_time, n_modes, n_components), "
                             f"got {params.shape}")
        return params

    def complex_rate(self, params, t):
        """``(m_zz, m_zz̄)`` at the nodes at time `t`."""
        params = self._check(params)
        t0, t1 = self.t_span
        s = 2.0 * (jnp.asarray(t, params.dtype) - t0) / (t1 - t0) - 1.0
        P = _legendre(self.n_time, s)  # (n_time,)
        c = jnp.tensordot(P, params, axes=(0, 0))  # (n_modes, n_comp)
        fields = jnp.tensordot(c.T, self.modes.astype(params.dtype), axes=(1, 0))  # (n_comp, *shape)
        m_zz = fields[0] + 1j * fields[1]
        if self.bound is not None:
            m_zz = squash_shear(m_zz, self.bound)
        trace = fields[2] if fields.shape[0] == 3 else jnp.zeros_like(fields[0])
        return m_zz, trace

    def __call__(self, params, t) -> Float[Array, "*shape 2 2"]:
        """The Cartesian rate tensor field ``m(ξ, t)`` (units 1/time)."""
        return rate_from_complex(*self.complex_rate(params, t))

    def rate(self, params) -> "BoundRate":
        """A drive for ``ActiveSolid(m=...)`` with these coefficients (no field feedback)."""
        return BoundRate(self, params)

    def _time_nodes(self, n: int = 6):
        x, w = np.polynomial.legendre.leggauss(n)
        t0, t1 = self.t_span
        return 0.5 * (t1 - t0) * (x + 1) + t0, 0.5 * w

    def amplitude(self, params) -> Array:
        """Space-time mean of ``|m|²`` (Frobenius; units 1/time²): an amplitude regulariser."""
        ts, ws = self._time_nodes(max(2, self.n_time + 1))
        out = 0.0
        for t, w in zip(ts, ws):
            m = self(params, t)
            out = out + w * self.grid.mean(jnp.sum(m**2, axis=(-1, -2)))
        return out

    def smoothness(self, params) -> Array:
        """Space-time mean of ``|∇_ξ m|²`` (units 1/(time² length²)): a smoothness regulariser."""
        ts, ws = self._time_nodes(max(2, self.n_time + 1))
        out = 0.0
        for t, w in zip(ts, ws):
            m = self(params, t)
            for a in range(2):
                for b in range(2):
                    out = out + w * self.grid.mean(jnp.sum(self.grid.gradient(m[..., a, b]) ** 2, axis=-1))
        return out

    def mu_bound(self, t, mu0: float = 0.0, gamma_passive: float = 0.0) -> float:
        """Upper bound on ``|μ_g|`` at time `t` (module docstring); needs ``bound``.

        `mu0` bounds ``|μ_g|`` at ``t0``; `gamma_passive` is γ when passive T1s are on.
        """
        if self.bound is None:
            raise ValueError("`mu_bound` needs a basis built with `bound=`")
        logk0 = 4 * math.atanh(mu0)
        return math.tanh((logk0 + (self.bound + 4 * gamma_passive) * (t - self.t_span[0])) / 4)


class BoundRate(eqx.Module):
    """``m(t, fields) = basis(params, t)``: a parametrized drive that ignores the fields."""

    basis: AbstractRateBasis
    params: Array
    uses_fields = False  # lets the integrator skip the solves only feedback rules need

    def __call__(self, t, fields=None):
        return self.basis(self.params, t)


def _check_common(n_time, t_span, components, bound):
    if int(n_time) < 1:
        raise ValueError(f"`n_time` must be >= 1, got {n_time}")
    t0, t1 = (float(t) for t in t_span)
    if not t1 > t0:
        raise ValueError(f"`t_span` must be increasing (t0 < t1), got {t_span}")
    components = tuple(components)
    if not components or any(c not in _COMPONENTS for c in components) or "shear" not in components:
        raise ValueError(f"`components` must contain 'shear' and optionally 'trace', got {components}")
    if bound is not None and not float(bound) > 0:
        raise ValueError(f"`bound` must be positive (a bound on |m_zz|), got {bound}")
    return int(n_time), (t0, t1), components, None if bound is None else float(bound)
