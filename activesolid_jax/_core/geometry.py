"""Geometry of symmetric 2×2 tensor fields: complex components, Beltrami
coefficients, matrix square roots and the Gaussian curvature of a metric.

A tensor field has shape ``(..., 2, 2)`` in Cartesian components. Complex
components follow the paper's eq. (complexified_symmetric):
``q_zz̄ = Tr q`` and ``q_zz = q11 - q22 + 2i q12``; the Beltrami coefficient is
``μ_q = q_zz / (Tr q + 2 sqrt(det q))`` (paper, definition below eq. 5).
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Complex, Float

from .domain import AbstractGrid
from .validate import front_door


EPSILON = jnp.array([[0.0, 1.0], [-1.0, 0.0]])


def complex_components(q: Float[Array, "... 2 2"]) -> tuple[Float[Array, "..."], Complex[Array, "..."]]:
    """Return ``(q_zz̄, q_zz) = (Tr q, q11 - q22 + 2i q12)`` (paper eq. complexified_symmetric)."""
    q11, q12, q22 = q[..., 0, 0], q[..., 0, 1], q[..., 1, 1]
    return q11 + q22, (q11 - q22) + 2j * q12


def tensor_from_complex(q_zzbar: Float[Array, "..."], q_zz: Complex[Array, "..."]) -> Float[Array, "... 2 2"]:
    """Inverse of :func:`complex_components`."""
    a, b = jnp.real(q_zz) / 2, jnp.imag(q_zz) / 2
    q11 = q_zzbar / 2 + a
    q22 = q_zzbar / 2 - a
    return jnp.stack([jnp.stack([q11, b], -1), jnp.stack([b, q22], -1)], -2)


def det2(q: Float[Array, "... 2 2"]) -> Float[Array, "..."]:
    return q[..., 0, 0] * q[..., 1, 1] - q[..., 0, 1] * q[..., 1, 0]


def inv2(q: Float[Array, "... 2 2"]) -> Float[Array, "... 2 2"]:
    d = det2(q)
    adj = jnp.stack(
        [jnp.stack([q[..., 1, 1], -q[..., 0, 1]], -1), jnp.stack([-q[..., 1, 0], q[..., 0, 0]], -1)], -2
    )
    return adj / d[..., None, None]


def sqrtm_spd(q: Float[Array, "... 2 2"]) -> Float[Array, "... 2 2"]:
    """Principal square root of an SPD 2×2 matrix: ``(q + √det q · I)/√(Tr q + 2√det q)``."""
    s = jnp.sqrt(det2(q))
    t = jnp.sqrt(q[..., 0, 0] + q[..., 1, 1] + 2 * s)
    eye = jnp.eye(2, dtype=q.dtype)
    return (q + s[..., None, None] * eye) / t[..., None, None]


def beltrami_coefficient(q: Float[Array, "... 2 2"]) -> Complex[Array, "..."]:
    """Beltrami coefficient ``μ_q = q_zz / (Tr q + 2 sqrt(det q))`` of an SPD tensor.

    For a map ``f``, ``μ`` of the pulled-back metric ``Df^T Df`` equals
    ``∂̄f/∂f`` (docs/theory.md §1). ``|μ_q| < 1`` exactly when ``q`` is positive definite.
    """
    tr, qzz = complex_components(q)
    return qzz / (tr + 2 * jnp.sqrt(det2(q)))


def metric_from_beltrami(
    mu: Complex[Array, "..."], scale: Float[Array, "..."] | float = 1.0
) -> Float[Array, "... 2 2"]:
    """The metric ``scale² |dξ + μ dξ̄|²``, i.e. ``scale² (Df)^T Df`` for ``Df = I + μ``-shear.

    Its Beltrami coefficient is ``μ`` and its determinant ``scale⁴ (1 - |μ|²)²``.
    """
    a, b = jnp.real(mu), jnp.imag(mu)
    # Cartesian Jacobian of ξ ↦ ξ + μ ξ̄
    f = jnp.stack([jnp.stack([1 + a, b], -1), jnp.stack([b, 1 - a], -1)], -2)
    return jnp.asarray(scale)[..., None, None] ** 2 * (jnp.swapaxes(f, -1, -2) @ f)


def jacobian_from_wirtinger(fz: Complex[Array, "..."], fzbar: Complex[Array, "..."]) -> Float[Array, "... 2 2"]:
    """Cartesian Jacobian ``∂f_a/∂ξ_b`` from the Wirtinger derivatives ``∂f, ∂̄f``."""
    d1 = fz + fzbar  # ∂1 f
    d2 = 1j * (fz - fzbar)  # ∂2 f
    return jnp.stack(
        [jnp.stack([jnp.real(d1), jnp.real(d2)], -1), jnp.stack([jnp.imag(d1), jnp.imag(d2)], -1)], -2
    )


def wirtinger_from_jacobian(jac: Float[Array, "... 2 2"]) -> tuple[Complex[Array, "..."], Complex[Array, "..."]]:
    """Inverse of :func:`jacobian_from_wirtinger`: return ``(∂f, ∂̄f)``."""
    d1 = jac[..., 0, 0] + 1j * jac[..., 1, 0]
    d2 = jac[..., 0, 1] + 1j * jac[..., 1, 1]
    return (d1 - 1j * d2) / 2, (d1 + 1j * d2) / 2


def pullback(jac: Float[Array, "... 2 2"], g: Float[Array, "... 2 2"] | None = None) -> Float[Array, "... 2 2"]:
    """``Df^T g Df``: the metric ``g`` (Euclidean if None) pulled back by a map with Jacobian `jac`."""
    jt = jnp.swapaxes(jac, -1, -2)
    return jt @ jac if g is None else jt @ g @ jac


@front_door("gaussian_curvature")
def gaussian_curvature(grid: AbstractGrid, g: Float[Array, "n n 2 2"]) -> Float[Array, "n n"]:
    """Gaussian curvature ``K_g`` of a metric field in Lagrangian coordinates (Brioschi formula).

    With ``E = g11, F = g12, G = g22`` and subscripts for spectral ξ-derivatives,
    ``K = (det M1 - det M2) / (EG - F²)²`` (Brioschi). Paper eq. (Gaussian_curvature)
    is the same quantity in isothermal coordinates (the Liouville form); the tests
    check one against the other.
    """
    from .validate import check_metric

    check_metric(grid, g, "g")
    E, F, G = g[..., 0, 0], g[..., 0, 1], g[..., 1, 1]
    p = grid.partial
    Eu, Ev = p(E, 0), p(E, 1)
    Fu, Fv = p(F, 0), p(F, 1)
    Gu, Gv = p(G, 0), p(G, 1)
    Evv = p(Ev, 1)
    Guu = p(Gu, 0)
    Fuv = p(Fu, 1)
    a11 = -0.5 * Evv + Fuv - 0.5 * Guu
    a12, a13 = 0.5 * Eu, Fu - 0.5 * Ev
    a21, a22, a23 = Fv - 0.5 * Gu, E, F
    a31, a32, a33 = 0.5 * Gv, F, G
    det1 = (
        a11 * (a22 * a33 - a23 * a32)
        - a12 * (a21 * a33 - a23 * a31)
        + a13 * (a21 * a32 - a22 * a31)
    )
    b12, b13 = 0.5 * Ev, 0.5 * Gu
    det2_ = -(b12 * (b12 * G - F * b13) - b13 * (b12 * F - E * b13))
    return (det1 - det2_) / (E * G - F**2) ** 2
