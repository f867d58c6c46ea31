"""Ready-made inverse problem on the torus: flow-field inference."""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from .._core.stress import Material
from .._dynamics.dynamics import ActiveSolid, derive_fields, integrate
from .._design.losses import field_loss
from ._grid import PeriodicGrid


class FlowInference(eqx.Module):
    """Flow-field inference: the drive ``m(ξ)`` that explains observed displacements
    ``u(ξ, t_k) = w(ξ, t_k) - ξ`` on the torus (issue demo (b)).

    The forward model is the full adiabatic dynamics with force balance and T1s
    (``mechanics=True``, γ = `gamma_t1`, the :class:`Material` `material`, default
    ``Material(bulk_modulus=2.0)``), integrated with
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
    material: Material
    n_steps: int
    amplitude: float

    def __init__(self, grid: PeriodicGrid, basis, ts, observed=None, *, gamma_t1: float = 1.0,
                 material: Material | None = None, n_steps: int = 10, amplitude: float = 1e-6):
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
        self.gamma_t1 = float(gamma_t1)
        self.material = Material(2.0) if material is None else ActiveSolid(material=material).constitutive
        self.n_steps, self.amplitude = int(n_steps), float(amplitude)

    def model(self, params):
        return ActiveSolid(m=self.basis.rate(params), gamma_t1=self.gamma_t1, mechanics=True,
                           material=self.material)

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
