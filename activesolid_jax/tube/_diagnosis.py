"""What limits the resolution of a free rim of the tube: the diagnosis of the disk
(:func:`activesolid_jax.diagnose_disk`, docs/theory.md §3.4 "The free rim") on each of the
tube's two rims.

A rim under strong hoop compression can crease: its surface-stability (Lopatinskii) condition
is lost where the hoop compression is strongest, the solution is singular there, and no grid
resolves it. Followed in the strength of the anisotropy (``μ → sμ``, ``λ → λ^s``), the
strongly anisotropic random tubes of ``benchmarks/bench_robust.py`` lose most of it at one rim
(margin 0.000–0.03) just before their branch of equilibria ends: Newton then fails at every
larger ``s`` (docs/theory.md §3.5, "Creased rims").

The diagnosed rim is a free rim that crosses itself, else the free rim with the smaller
surface-stability margin (else, both clamped, the rim nearer the error). Its fields are those
of :class:`~activesolid_jax._rims.diagnosis.RimDiagnosis` with the tube's geometry:

- `error_radius` is ``|2 ξ2*/H - 1|`` (1 at either rim, 0 half-way), `error_theta` is
  ``2π ξ1*/C`` (the angle around the tube);
- the Lagrangian normal of rim 0 is ``-e2``, of rim 1 ``+e2``, the tangent ``e1``;
- `curvature` is the physical rim curve's curvature times ``|P|/2π``, the radius of a
  circle of the rim's period (0 for a straight rim);
- `self_overlap`: the rim curve, spectrally upsampled 8× and continued over three periods,
  crosses itself. On the tube a free rim that crosses itself counts as creased whatever its
  hoop stress and wherever the error peaks: the tissue overlaps itself, and the model has no
  self-contact (:attr:`RimDiagnosis.creased`).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .._rims.diagnosis import RimDiagnosis, _acoustic_min, _fold_min, _moduli, _segments_cross, _stroh_margins
from .._core.resolution import tail_fractions
from ._grid import TubeGrid


def _periodic_self_overlap(curve: np.ndarray, period: complex) -> bool:
    """Whether the periodic curve ``curve`` (one period of nodes; the next period is
    ``curve + period``) crosses itself or its translates."""
    pts = np.concatenate([curve - period, curve, curve + period, curve[:1] + 2 * period])
    return _segments_cross(pts[:-1], pts[1:], 2)


def _rim_curve(grid: TubeGrid, w, row: int, fine: int = 8) -> np.ndarray:
    """The physical rim ``w(ξ1, ξ2 = 0 or H)`` at ``fine × n_θ`` points of one period
    (trigonometric interpolation of its periodic part)."""
    h = np.fft.fft(np.asarray(w.periodic[row]))
    n = grid.n_theta
    m = fine * n
    hp = np.zeros(m, complex)
    half = n // 2
    hp[:half] = h[:half]
    hp[-half + 1:] = h[-half + 1:]
    hp[half] = 0.5 * h[half]
    hp[-half] = 0.5 * h[half]
    x = np.arange(m) * grid.circumference / m
    return np.fft.ifft(hp) * (m / n) + complex(w.period) * x / grid.circumference


def rim_stats(grid: TubeGrid, solution, A: np.ndarray, rim: int):
    """Rim `rim` (0 or 1) of a tube equilibrium: per node the hoop stress ``σ^tot_tt/p``, the
    curvature × ``|P|/2π`` and the Lopatinskii margin (moduli `A` of :func:`_moduli`), and
    whether the rim curve crosses itself: ``(hoop, curvature, overlap, margin)``."""
    w = solution.w
    row = 0 if rim == 0 else -1
    Fr = np.asarray(w.jacobian()[row])
    tvec = Fr[:, :, 0] / np.linalg.norm(Fr[:, :, 0], axis=-1, keepdims=True)  # ∂1 w: the rim's tangent
    hoop = np.einsum("ka,kab,kb->k", tvec, np.asarray(solution.total_stress[row]), tvec) / np.asarray(
        solution.pressure[row])
    k = 2 * np.pi * np.fft.fftfreq(grid.n_theta, grid.circumference / grid.n_theta)
    d1 = Fr[:, 0, 0] + 1j * Fr[:, 1, 0]
    d11 = np.fft.ifft(1j * k * np.fft.fft(d1))
    curvature = np.imag(np.conj(d1) * d11) / np.abs(d1) ** 3 * (abs(complex(w.period)) / (2 * np.pi))
    overlap = _periodic_self_overlap(_rim_curve(grid, w, row), complex(w.period))
    N = np.array([0.0, -1.0 if row == 0 else 1.0])
    lop = _stroh_margins(A[row], N, np.array([1.0, 0.0]))
    return hoop, curvature, overlap, lop


def diagnose_tube(grid: TubeGrid, mat, rims, solution, converged: bool = True) -> RimDiagnosis:
    """The :class:`RimDiagnosis` of a tube equilibrium (eager; module docstring): `mat` the
    solve's :class:`~activesolid_jax._core.stress.Material`, `rims` its pair of rim conditions,
    `converged` False to diagnose the last iterate of a solve that failed."""

    w = solution.w
    vals = w.values
    _, hi = tail_fractions(grid)
    tail = np.abs(np.asarray(vals - grid.dealias(vals, hi)))
    ks, kt = np.unravel_index(int(np.argmax(tail)), tail.shape)
    s = np.asarray(grid.s)
    pos = abs(2 * float(s[ks]) / grid.length - 1)
    theta = 2 * np.pi * np.arange(grid.n_theta) / grid.n_theta
    F = w.jacobian()
    dens = jnp.broadcast_to(jnp.asarray(mat.density, F.dtype), grid.shape)
    A = np.asarray(_moduli(F, mat.g, dens, mat.eos, jnp.asarray(mat.p0, F.dtype)))
    # the diagnosed rim: a free one that crosses itself, else the one with the smaller
    # surface-stability margin, else the one nearer the error
    stats = {r: rim_stats(grid, solution, A, r) for r in (0, 1)}
    frees = [r for r in (0, 1) if not rims[r].clamps]
    over = [r for r in frees if stats[r][2]]
    if over:
        rim_i = min(over, key=lambda r: float(np.min(stats[r][0])))
    elif frees:
        rim_i = min(frees, key=lambda r: float(np.min(stats[r][3])))
    else:
        rim_i = 0 if float(s[ks]) < 0.5 * grid.length else 1
    hoop, curvature, overlap, lop = stats[rim_i]
    free = rim_i in frees
    loaded = rims[rim_i].loaded

    fold = _fold_min(F)
    ev_node = _acoustic_min(A)
    a_s, a_t = np.unravel_index(int(np.argmin(ev_node)), ev_node.shape)
    f = jnp.asarray
    def cable(name):  # the diagnosed rim's cable (max over the rim; 0 without one)
        v = getattr(rims[rim_i], name, 0.0)
        v = v(np.asarray(grid.xi[0].real)) if callable(v) else v
        return float(np.max(np.asarray(v, float)))

    return RimDiagnosis(f(pos), f(theta[kt]), f(hoop), f(curvature), f(lop), f(overlap), f(ev_node.min()),
                        f(abs(2 * float(s[a_s]) / grid.length - 1)), f(theta[a_t]), f(cable("line_tension")),
                        bool(free), bool(loaded), f(fold), bool(converged), rim=rim_i, bending=f(cable("bending")))
