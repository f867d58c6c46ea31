"""Objectives for inverse design and inference (all differentiable, lengths in ξ units).

- :func:`boundary_loss`: distance between the simulated tissue boundary and a target
  curve, invariant to how either curve is parametrized (and optionally to rigid motion).
- :func:`boundary_error`: the symmetric Hausdorff distance, for reporting ("the final
  boundary is within 1% of the tissue diameter").
- :func:`landmark_loss`: target positions of labelled material points.
- :func:`field_loss`: a target displacement or velocity field at observation times
  (flow-field inference from imaging data).
- regularisation of the drive: ``basis.amplitude(params)``, ``basis.smoothness(params)``.
- target curves: :func:`ellipse_curve`, :func:`bean_curve`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Complex, Float


def upsample_closed_curve(curve: Complex[Array, " n"], n_points: int) -> Complex[Array, " m"]:
    """Trigonometric (spectral) resampling of a closed curve given at equispaced parameters."""
    c = jnp.asarray(curve)
    n = c.shape[-1]
    if n_points == n:
        return c
    ch = jnp.fft.fft(c) / n
    k = np.fft.fftfreq(n, 1.0 / n)
    if n % 2 == 0:  # split the Nyquist coefficient symmetrically
        k = k.copy()
        nyq = n // 2
        ch = jnp.concatenate([ch[:nyq], ch[nyq:nyq + 1] / 2, ch[nyq + 1:], ch[nyq:nyq + 1] / 2])
        k = np.concatenate([k[:nyq], [nyq], k[nyq + 1:], [-nyq]])
    s = np.linspace(0, 2 * np.pi, n_points, endpoint=False)
    E = jnp.asarray(np.exp(1j * np.outer(s, k)))
    return E @ ch


def _segment_distance2(points, curve):
    """Squared distance from each point to the closed polyline `curve` (min over segments)."""
    a = curve
    b = jnp.roll(curve, -1)
    ab = b - a
    ap = points[:, None] - a[None, :]
    t = jnp.clip(jnp.real(ap * jnp.conj(ab)[None, :]) / (jnp.abs(ab) ** 2)[None, :], 0.0, 1.0)
    d = ap - t * ab[None, :]
    return jnp.min(jnp.real(d) ** 2 + jnp.imag(d) ** 2, axis=1)


def _arclength_weights(curve):
    seg = jnp.abs(jnp.roll(curve, -1) - curve)
    w = 0.5 * (seg + jnp.roll(seg, 1))
    return w / jnp.sum(w)


def area_centroid(curve: Complex[Array, " n"]) -> Complex[Array, ""]:
    """Centroid of the region enclosed by a closed polygon (complex)."""
    x, y = jnp.real(curve), jnp.imag(curve)
    xn, yn = jnp.roll(x, -1), jnp.roll(y, -1)
    cr = x * yn - xn * y
    A = jnp.sum(cr) / 2
    return (jnp.sum((x + xn) * cr) + 1j * jnp.sum((y + yn) * cr)) / (6 * A)


def curve_aspect_ratio(curve: Complex[Array, " n"]) -> Float[Array, ""]:
    """Aspect ratio of a closed polygon from the principal second moments of its area
    (jittable; 1 for a circle, a/b for an ellipse)."""
    x, y = jnp.real(curve), jnp.imag(curve)
    xn, yn = jnp.roll(x, -1), jnp.roll(y, -1)
    cr = x * yn - xn * y
    A = jnp.sum(cr) / 2
    cx, cy = jnp.sum((x + xn) * cr) / (6 * A), jnp.sum((y + yn) * cr) / (6 * A)
    Ixx = jnp.sum((y**2 + y * yn + yn**2) * cr) / 12 - A * cy**2
    Iyy = jnp.sum((x**2 + x * xn + xn**2) * cr) / 12 - A * cx**2
    Ixy = jnp.sum((x * yn + 2 * x * y + 2 * xn * yn + xn * y) * cr) / 24 - A * cx * cy
    tr, det = Ixx + Iyy, Ixx * Iyy - Ixy**2
    disc = jnp.sqrt(jnp.maximum(tr**2 / 4 - det, 0.0))
    return jnp.sqrt((tr / 2 + disc) / (tr / 2 - disc))


def _symmetric_distance(c, target):
    d1 = jnp.sum(_arclength_weights(c) * _segment_distance2(c, target))
    d2 = jnp.sum(_arclength_weights(target) * _segment_distance2(target, c))
    return 0.5 * (d1 + d2)


def _best_rotation(c, target, n_angles=48, n_golden=40):
    """Rotation angle minimising the symmetric distance: a coarse scan, then golden-section
    search in the best bracket (not differentiated: the loss is stationary in the angle)."""
    c = jax.lax.stop_gradient(c)
    angles = jnp.linspace(0, 2 * np.pi, n_angles, endpoint=False)

    def f(a):
        return _symmetric_distance(c * jnp.exp(1j * a), target)

    vals = jax.vmap(f)(angles)
    a0 = angles[jnp.argmin(vals)]
    step = 2 * np.pi / n_angles
    r = (np.sqrt(5.0) - 1) / 2

    def body(_, state):
        lo, hi = state
        x1, x2 = hi - r * (hi - lo), lo + r * (hi - lo)
        left = f(x1) < f(x2)
        return jnp.where(left, lo, x1), jnp.where(left, x2, hi)

    lo, hi = jax.lax.fori_loop(0, n_golden, body, (a0 - step, a0 + step))
    return jax.lax.stop_gradient(0.5 * (lo + hi))


def rigid_align(boundary, target, *, n_points: int = 256):
    """``(aligned boundary, centred target)``: both centred at their area centroids and the
    boundary rotated by the angle that minimises :func:`boundary_loss` (for plotting and
    reporting with ``rigid=True``)."""
    target = jnp.asarray(target)
    c = upsample_closed_curve(jnp.asarray(boundary), n_points)
    c = c - area_centroid(c)
    t = target - area_centroid(target)
    return c * jnp.exp(1j * _best_rotation(c, t)), t


def boundary_loss(boundary: Complex[Array, " n"], target: Complex[Array, " m"], *, rigid: bool = False,
                  n_points: int = 256) -> Float[Array, ""]:
    """Symmetric mean squared distance between the tissue boundary and a target curve.

    ``L = ½[⟨d(x, Γ*)²⟩_Γ + ⟨d(y, Γ)²⟩_{Γ*}]`` with arc-length averages ``⟨·⟩`` and ``d`` the
    distance to the other (polygonal, finely sampled) curve. It depends only on the two
    point sets, not on how they are parametrized, and vanishes iff the curves coincide.

    **Arguments:**

    - `boundary`: the simulated boundary at equispaced Lagrangian angles (e.g.
      ``fields.boundary`` on a :class:`DiskGrid`); resampled spectrally to `n_points`.
    - `target`: the target curve, a closed polygon of complex points (any spacing).
    - `rigid`: also minimise over rigid motions: both curves are centred at their area
      centroids and the boundary is rotated by the best angle. The angle is found without
      differentiation; as the loss is stationary there, its gradient is unaffected.

    Units: length².
    """
    target = jnp.asarray(target)
    c = upsample_closed_curve(boundary, n_points)
    if rigid:
        c = c - area_centroid(c)
        target = target - area_centroid(target)
        c = c * jnp.exp(1j * _best_rotation(c, target))
    return _symmetric_distance(c, target)


def boundary_error(boundary, target, *, rigid: bool = False, n_points: int = 1024) -> float:
    """Symmetric Hausdorff distance between the boundary and the target, divided by the
    target's diameter (a float; ``0.01`` means "within 1% of the tissue diameter")."""
    target = jnp.asarray(target)
    c = upsample_closed_curve(jnp.asarray(boundary), n_points)
    t = upsample_closed_curve(target, n_points) if target.shape[-1] < n_points else target
    if rigid:
        c = c - area_centroid(c)
        t = t - area_centroid(t)
        coarse_c = upsample_closed_curve(jnp.asarray(boundary), 256)
        coarse_c = coarse_c - area_centroid(coarse_c)
        coarse_t = t[:: max(1, t.shape[-1] // 256)]
        c = c * jnp.exp(1j * _best_rotation(coarse_c, coarse_t))
    h = jnp.sqrt(jnp.maximum(jnp.max(_segment_distance2(c, t)), jnp.max(_segment_distance2(t, c))))
    diameter = jnp.max(jnp.abs(t[:, None] - t[None, :]))
    return float(h / diameter)


def landmark_loss(positions: Complex[Array, " k"], targets: Complex[Array, " k"]) -> Float[Array, ""]:
    """Mean squared distance between landmark positions and their targets (length²).

    Landmark positions are the map evaluated at Lagrangian labels, e.g.
    ``DiskMap(grid, fields.w).interpolate(labels)`` or ``grid.interpolate(fields.w, labels)``.
    """
    positions, targets = jnp.asarray(positions), jnp.asarray(targets)
    if positions.shape != targets.shape:
        raise ValueError(f"`positions` {positions.shape} and `targets` {targets.shape} must have the same shape")
    return jnp.mean(jnp.abs(positions - targets) ** 2)


def field_loss(predicted: Array, observed: Array, *, weights: Array | None = None,
               normalize: bool = True) -> Float[Array, ""]:
    """Mean squared misfit of a displacement or velocity field at the observation times.

    `predicted`, `observed`: arrays of equal shape, e.g. ``(n_obs, *grid.shape)`` complex
    displacements ``w - ξ``. `weights` (broadcastable) masks or weights observations.
    With `normalize` the misfit is divided by the mean square of `observed` (dimensionless).
    """
    predicted, observed = jnp.asarray(predicted), jnp.asarray(observed)
    if predicted.shape != observed.shape:
        raise ValueError(f"`predicted` {predicted.shape} and `observed` {observed.shape} must have the same shape")
    w = jnp.ones(observed.shape, jnp.real(observed).dtype) if weights is None else jnp.broadcast_to(weights, observed.shape)
    mis = jnp.sum(w * jnp.abs(predicted - observed) ** 2) / jnp.sum(w)
    if normalize:
        mis = mis / (jnp.sum(w * jnp.abs(observed) ** 2) / jnp.sum(w))
    return mis


def ellipse_curve(aspect_ratio: float, area: float = np.pi, n_points: int = 512, angle: float = 0.0):
    """An ellipse with the given aspect ratio and area, major axis at `angle` (complex points)."""
    if not aspect_ratio > 0:
        raise ValueError(f"`aspect_ratio` must be positive, got {aspect_ratio}")
    a = np.sqrt(area / np.pi * aspect_ratio)
    b = area / (np.pi * a)
    s = np.linspace(0, 2 * np.pi, n_points, endpoint=False)
    return jnp.asarray((a * np.cos(s) + 1j * b * np.sin(s)) * np.exp(1j * angle))


def bean_curve(dent: float = 0.5, elongation: float = 0.3, area: float = np.pi, n_points: int = 512):
    """A non-convex bean (kidney) shape: the image of the unit circle under
    ``ζ ↦ ζ + e ζ̄ + i d ζ²/2`` (elongated by `elongation`, dented by `dent`), scaled to
    `area`. With the defaults the curvature changes sign (the dent) and the curve is simple."""
    s = np.linspace(0, 2 * np.pi, n_points, endpoint=False)
    zeta = np.exp(1j * s)
    c = zeta + elongation * np.conj(zeta) + 1j * dent * zeta**2 / 2
    x, y = c.real, c.imag
    A = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    return jnp.asarray(c * np.sqrt(area / A))
