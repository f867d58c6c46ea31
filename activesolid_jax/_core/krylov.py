"""Krylov solves that stop on the true relative residual (shared by both grids)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import lineax as lx


class FloorGMRES(lx.AbstractLinearSolver):
    """Restarted GMRES (lineax's Arnoldi cycles) that stops on the true relative residual
    and accepts the roundoff floor.

    Spectral collocation operators amplify roundoff by ``~n_r⁴``, so the residual of a
    Krylov solve stagnates near ``1e-10`` (32×64) instead of reaching an elementwise
    ``rtol``, and lineax's own criterion (elementwise residual *and* the last correction
    below tolerance) costs one more restart cycle after the residual is met. This solver
    runs lineax GMRES one cycle of `restart` Krylov vectors at a time, warm-started from
    the previous cycle, and stops when ``max|b - A x| ≤ rtol · max|b|``, after
    `stagnation_iters` cycles without progress, or after `max_steps` cycles. It reports
    success when that relative residual is at most ``max(rtol, accept)``; otherwise
    lineax's failure code (so an implicit adjoint that truly fails still raises). Used for
    the Newton steps, the implicit adjoints and the tracked equilibrium of the disk force
    balance, and the Δ_g solve of the disk map. `atol` is accepted for compatibility and
    ignored (the criterion is relative to ``max|b|``).
    """

    rtol: float
    atol: float = 0.0
    restart: int = 40
    max_steps: int = 25
    stagnation_iters: int = 3
    accept: float = 1e-7

    def _inner(self):
        # rtol = atol = 0: lineax runs exactly `max_steps` passes (a set-up pass and one cycle)
        return lx.GMRES(rtol=0.0, atol=0.0, restart=self.restart, max_steps=2)

    def init(self, operator, options):
        return self._inner().init(operator, options)

    def compute(self, state, vector, options):
        def mx(tree):
            return jnp.max(jnp.stack([jnp.max(jnp.abs(x)) for x in jax.tree_util.tree_leaves(tree)]))

        s0 = mx(vector)
        s = jnp.where(s0 > 0, s0, 1.0)
        v = jax.tree_util.tree_map(lambda x: x / s.astype(x.dtype), vector)
        inner = self._inner()
        opts = dict(options)
        opts.pop("y0", None)

        def resid(x):
            return mx(jax.tree_util.tree_map(lambda a, b: a - b, state.mv(x), v))

        def cond(c):
            _, rn, rmin, stall, k = c
            return (rn > self.rtol) & (stall < self.stagnation_iters) & (k < self.max_steps) & jnp.isfinite(rn)

        def body(c):
            x, _, rmin, stall, k = c
            x, _, _ = inner.compute(state, v, {**opts, "y0": x})
            rn = resid(x)
            better = rn < rmin
            return x, rn, jnp.minimum(rn, rmin), jnp.where(better, 0, stall + 1), k + 1

        x0 = jax.tree_util.tree_map(jnp.zeros_like, v)
        one = jnp.asarray(1.0, s.dtype)
        # a zero right-hand side (e.g. the tangent of a solve along a direction it does not
        # depend on, under jax.linearize) has the solution zero: no GMRES cycle, whose Arnoldi
        # normalisation would divide by zero
        rn0 = jnp.where(s0 > 0, one, jnp.zeros_like(one))
        x, rn, _, _, k = jax.lax.while_loop(cond, body, (x0, rn0, one, jnp.asarray(0), jnp.asarray(0)))
        ok = jnp.isfinite(rn) & (rn <= max(self.rtol, self.accept))
        result = lx.RESULTS.where(ok, lx.RESULTS.successful,
                                  lx.RESULTS.where(k >= self.max_steps, lx.RESULTS.max_steps_reached,
                                                   lx.RESULTS.stagnation))
        x = jax.tree_util.tree_map(lambda y: y * s.astype(y.dtype), x)
        return x, result, {"num_steps": k, "max_steps": self.max_steps}

    def transpose(self, state, options):
        return self._inner().transpose(state, options)

    def conj(self, state, options):
        return self._inner().conj(state, options)

    def assume_full_rank(self):
        return True
