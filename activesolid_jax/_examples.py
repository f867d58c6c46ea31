"""Ready-made set-ups used by the demos, notebooks and tests."""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from ._beltrami import isothermal_coordinates
from ._disk import DiskGrid
from ._dynamics import DYNAMICS_RESIDUAL_TOL, ActiveSolid, derive_fields, integrate, rate_from_complex
from ._grid import PeriodicGrid
from ._losses import boundary_error, boundary_loss, field_loss


def convergent_extension(grid: DiskGrid, *, rate: float = 0.5, band_width: float = 0.6,
                         gamma_t1: float = 1.0, mechanics: bool = False):
    """Germband-like convergent extension of a disk tissue (paper Sect. "Topological rearrangement").

    A band ``|ξ2| ≲ band_width`` of cells steadily increases the tension of interfaces
    transverse to the body axis: ``m = r b(ξ) diag(1, -1)`` in the tissue's isothermal
    frame, ``b = exp(-(ξ2/band_width)²)``, i.e. ``m_zz = 2 r b``, with no change of the
    mean tension (trace-free, as for a myosin polarity that redistributes rather than adds
    tension). By the QC flow ``∂̄_z ż = m_zz/4`` the band extends along ξ1 and converges
    along ξ2 at strain rate ``r/2`` (aspect ratio ``∝ e^{rt}`` for a uniform band).

    With ``gamma_t1 > 0`` T1s relax the tension anisotropy, which then saturates near
    ``m_zz/(4 γ)``; without T1s it grows until tension triangles degenerate. By default
    ``mechanics=False``: the free tissue follows its reference (``w = z``, no external
    forces) and T1s are active ones, ``R = γ μ_{ζ|z}``; ``mechanics=True`` adds the force
    balance and passive T1s (tracked along the run, at 1.5–2 times the cost on the disk).

    Returns ``(g0, a0, model)``: isotropic, uniform initial metrics and the model.
    """
    xi = grid.xi
    band = jnp.exp(-((xi.imag / band_width) ** 2))
    m = rate_from_complex(2 * rate * band + 0j * xi.real, 0.0)
    g0 = jnp.broadcast_to(jnp.eye(2), grid.shape + (2, 2))
    return g0, g0, ActiveSolid(m=m, gamma_t1=gamma_t1, mechanics=mechanics)


def shape_aspect_ratio(curve) -> float:
    """Aspect ratio of a closed curve (complex points, counter-clockwise): ratio of the
    principal axes of the second moment of the enclosed area (1 for a circle, a/b for an ellipse)."""
    from ._losses import curve_aspect_ratio

    return float(curve_aspect_ratio(jnp.asarray(curve)))


class ShapeDesign(eqx.Module):
    """Inverse design of a tissue shape: the drive ``m(ξ)`` that turns the unit disk into a
    target shape by time `T` (paper Sect. "Active tension dynamics"; issue demo (a)).

    The tissue is free and follows its stress-free reference (``mechanics=False``, so the
    boundary is ``z(∂D)`` of the final tension metric, natural boundary conditions);
    ``m`` is a :class:`ZernikeRate` (shear and trace, squashed to ``|m_zz| < bound``)
    integrated with `n_steps` fixed Tsit5 steps. ``loss(params)`` is
    :func:`boundary_loss` (optionally modulo rigid motion) plus `smoothness` times
    ``basis.smoothness(params)``; :meth:`error` is the Hausdorff distance over the
    target's diameter.
    """

    grid: DiskGrid
    basis: object
    target: Array
    T: float
    n_steps: int
    rigid: bool
    smoothness: float

    def __init__(self, grid: DiskGrid, target, *, basis=None, T: float = 1.0, n_steps: int = 10,
                 rigid: bool = False, smoothness: float = 1e-6, max_order: int = 4, bound: float = 4.0):
        from ._bases import ZernikeRate

        if not isinstance(grid, DiskGrid):
            raise TypeError(f"ShapeDesign needs a DiskGrid, got {type(grid).__name__}")
        if not T > 0 or int(n_steps) < 1:
            raise ValueError(f"`T` must be positive and `n_steps` >= 1, got T={T}, n_steps={n_steps}")
        self.grid = grid
        self.basis = ZernikeRate(grid, max_order, components=("shear", "trace"), bound=bound,
                                 t_span=(0.0, T)) if basis is None else basis
        self.target = jnp.asarray(target)
        self.T, self.n_steps, self.rigid, self.smoothness = float(T), int(n_steps), bool(rigid), float(smoothness)

    def final_metric(self, params):
        g0 = jnp.broadcast_to(jnp.eye(2, dtype=jnp.asarray(params).dtype), self.grid.shape + (2, 2))
        model = ActiveSolid(m=self.basis.rate(params))
        g, _ = integrate(self.grid, g0, g0, model=model, ts=jnp.array([0.0, self.T]), solver=diffrax.Tsit5(),
                         stepsize_controller=diffrax.ConstantStepSize(), dt0=self.T / self.n_steps,
                         max_steps=self.n_steps)
        return g[-1]

    def boundary(self, params):
        """The tissue boundary at time `T` (complex, at the rim nodes)."""
        sol = isothermal_coordinates(self.grid, self.final_metric(params), throw=False,
                                     residual_tol=DYNAMICS_RESIDUAL_TOL)
        return sol.map.boundary()

    def loss(self, params):
        return boundary_loss(self.boundary(params), self.target, rigid=self.rigid) + \
            self.smoothness * self.basis.smoothness(params)

    def error(self, params) -> float:
        return boundary_error(eqx.filter_jit(self.boundary)(params), self.target, rigid=self.rigid)


class FlowInference(eqx.Module):
    """Flow-field inference: the drive ``m(ξ)`` that explains observed displacements
    ``u(ξ, t_k) = w(ξ, t_k) - ξ`` on the torus (issue demo (b)).

    The forward model is the full adiabatic dynamics with force balance and T1s
    (``mechanics=True``, γ = `gamma_t1`, bulk modulus `bulk_modulus`), integrated with
    `n_steps` fixed Heun steps; ``m`` is a :class:`FourierRate` shear field (the trace of
    ``m`` rescales ``g`` conformally and barely moves cells, so it is not identifiable from
    flows and is left out). ``loss(params)`` is the normalised :func:`field_loss` of the
    predicted against `observed` displacements plus `amplitude` times
    ``basis.amplitude(params)``.
    """

    grid: PeriodicGrid
    basis: object
    ts: tuple[float, ...]
    observed: Array
    gamma_t1: float
    bulk_modulus: float
    n_steps: int
    amplitude: float

    def __init__(self, grid: PeriodicGrid, basis, ts, observed=None, *, gamma_t1: float = 1.0,
                 bulk_modulus: float = 2.0, n_steps: int = 10, amplitude: float = 1e-6):
        if not isinstance(grid, PeriodicGrid):
            raise TypeError(f"FlowInference needs a PeriodicGrid, got {type(grid).__name__}")
        ts = jnp.asarray(ts, dtype=float)
        if ts.ndim != 1 or ts.size < 2 or not bool(jnp.all(jnp.diff(ts) > 0)):
            raise ValueError("`ts` must be increasing and start at the initial time (at least one observation)")
        self.grid, self.basis, self.ts = grid, basis, tuple(float(t) for t in np.asarray(ts))
        want = (ts.size - 1,) + grid.shape
        if observed is not None and tuple(jnp.shape(observed)) != want:
            raise ValueError(f"`observed` must have shape {want} (observation times after ts[0], *grid.shape), "
                             f"got {tuple(jnp.shape(observed))}")
        self.observed = jnp.zeros(want, complex) if observed is None else jnp.asarray(observed)
        self.gamma_t1, self.bulk_modulus = float(gamma_t1), float(bulk_modulus)
        self.n_steps, self.amplitude = int(n_steps), float(amplitude)

    def model(self, params):
        return ActiveSolid(m=self.basis.rate(params), gamma_t1=self.gamma_t1, mechanics=True,
                           bulk_modulus=self.bulk_modulus)

    def displacements(self, params):
        """Predicted ``w - ξ`` at ``ts[1:]``, shape ``(n_obs, *grid.shape)``."""
        g0 = jnp.broadcast_to(jnp.eye(2, dtype=jnp.asarray(params).dtype), self.grid.shape + (2, 2))
        model = self.model(params)
        dt = (self.ts[-1] - self.ts[0]) / self.n_steps
        gs, as_ = integrate(self.grid, g0, g0, model=model, ts=jnp.asarray(self.ts), solver=diffrax.Heun(),
                            stepsize_controller=diffrax.ConstantStepSize(), dt0=dt, max_steps=self.n_steps)
        w = jax.vmap(lambda g, a: derive_fields(self.grid, model, 0.0, g, a).w)(gs[1:], as_[1:])
        return w - self.grid.xi

    def loss(self, params):
        return field_loss(self.displacements(params), self.observed) + self.amplitude * self.basis.amplitude(params)

    def with_twin_data(self, params_true, noise: float = 0.01, seed: int = 0) -> "FlowInference":
        """A copy whose observations are generated from `params_true` plus complex Gaussian
        noise of relative RMS `noise` (a twin experiment)."""
        u = eqx.filter_jit(self.displacements)(params_true)
        rms = jnp.sqrt(jnp.mean(jnp.abs(u) ** 2))
        k1, k2 = jax.random.split(jax.random.PRNGKey(seed))
        eps = (jax.random.normal(k1, u.shape) + 1j * jax.random.normal(k2, u.shape)) / np.sqrt(2)
        return eqx.tree_at(lambda s: s.observed, self, u + noise * rms * eps)

    def errors(self, params, params_true):
        """``(relative error of m, relative error of the predicted flow)`` (space-time RMS)."""
        m_err = jnp.sqrt(self.basis.amplitude(params - params_true) / self.basis.amplitude(params_true))
        disp = eqx.filter_jit(self.displacements)
        u, u_true = disp(params), disp(params_true)
        u_err = jnp.sqrt(jnp.mean(jnp.abs(u - u_true) ** 2) / jnp.mean(jnp.abs(u_true) ** 2))
        return float(m_err), float(u_err)
