"""Gradient-based inverse design: a small driver around optax.

``design(loss, params0)`` minimises a scalar ``loss(params)`` (typically a simulation
through :func:`integrate` followed by a loss of :mod:`._losses`) with Adam or L-BFGS
(``optax.lbfgs`` with its zoom line search). One optimizer step, including the line
search, is a single jitted function compiled once; the Python loop around it logs the
loss and gradient norm, stops early, and can checkpoint and resume the optimizer state
exactly.

Gradients of a simulation loss go through diffrax's ``RecursiveCheckpointAdjoint``
and the implicit (adjoint linear solve) gradients of the static solvers; nothing is
unrolled. See :func:`integrate` for the memory each adjoint choice costs.
"""

from __future__ import annotations

import os
import sys
import time as _time
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

Array = jax.Array


class DesignState(eqx.Module):
    """Everything needed to continue an optimisation exactly: parameters, optimizer state,
    iteration count and the loss / gradient-norm history so far."""

    params: object
    opt_state: object
    iteration: Array
    losses: Array
    grad_norms: Array


class DesignResult(eqx.Module):
    """Outcome of :func:`design`.

    `params` (for L-BFGS, whose line search only accepts decreases, the last iterate; for
    Adam or a custom optimizer the iterate with the lowest loss seen), `loss`, `losses` and
    `grad_norms` (per iteration, evaluated at the iterate *before* the step), `reason`
    (why it stopped), `converged` (a tolerance was met), `state` (pass back as
    ``design(..., state=...)`` to continue), `seconds` (wall time).
    """

    params: object
    loss: float
    losses: np.ndarray
    grad_norms: np.ndarray
    reason: str
    converged: bool
    state: DesignState
    seconds: float


def _make_optimizer(optimizer, learning_rate, memory_size, max_linesearch_steps):
    if isinstance(optimizer, optax.GradientTransformation):
        return optimizer, False
    if optimizer == "adam":
        return optax.adam(1e-2 if learning_rate is None else learning_rate), False
    if optimizer == "lbfgs":
        ls = optax.scale_by_zoom_linesearch(max_linesearch_steps=max_linesearch_steps)
        return optax.lbfgs(learning_rate=learning_rate, memory_size=memory_size, linesearch=ls), True
    raise ValueError(f"`optimizer` must be 'adam', 'lbfgs' or an optax.GradientTransformation, got {optimizer!r}")


def _strong(tree):
    """Drop weak types from the array leaves, so that the optimizer state returned by a jitted
    step has the same avals as the initial one (otherwise the step compiles twice)."""
    def f(x):
        if isinstance(x, jax.Array) or isinstance(x, np.ndarray):
            x = jnp.asarray(x)
            return x + jnp.zeros((), x.dtype) if x.dtype != bool else x
        return x

    return jax.tree_util.tree_map(f, tree)


def _tree_norm(t):
    return jnp.sqrt(sum(jnp.sum(jnp.abs(x) ** 2) for x in jax.tree_util.tree_leaves(t)))


def design(
    loss: Callable,
    params0,
    *,
    optimizer: str | optax.GradientTransformation = "lbfgs",
    learning_rate: float | None = None,
    max_iter: int = 100,
    gtol: float = 1e-8,
    ftol: float | None = None,
    rtol: float = 1e-9,
    patience: int = 5,
    memory_size: int = 10,
    max_linesearch_steps: int = 20,
    state: DesignState | None = None,
    checkpoint: str | os.PathLike | None = None,
    resume: bool = False,
    log: bool | Callable = False,
    log_every: int = 1,
) -> DesignResult:
    """Minimise ``loss(params)`` with optax; see the module docstring.

    **Arguments:**

    - `loss`: a jittable scalar function of the parameter pytree (real arrays).
    - `params0`: the initial parameters.
    - `optimizer`: ``"lbfgs"`` (default; ``optax.lbfgs`` + zoom line search),
      ``"adam"`` (``learning_rate`` default 1e-2) or any ``optax.GradientTransformation``.
    - `max_iter`: iterations in this call (a resumed run continues the count).
    - Stopping: ``|∇L| < gtol``; ``L < ftol`` (a target value); or a relative decrease
      below `rtol` for `patience` consecutive iterations.
    - `state`: a :class:`DesignState` from a previous result, to continue exactly.
    - `checkpoint`: a file the state is written to after every iteration (atomically);
      with ``resume=True`` an existing checkpoint is loaded first.
    - `log`: ``True`` prints ``iter, loss, |grad|`` to stderr every `log_every`
      iterations; a callable receives ``(iteration, loss, grad_norm)`` instead (off by
      default; the command line turns it on).

    Ctrl-C (``KeyboardInterrupt``) stops the loop and returns the last completed iterate,
    with ``reason`` saying so; its `state` (and the checkpoint) continue exactly.
    """
    opt, is_lbfgs = _make_optimizer(optimizer, learning_rate, memory_size, max_linesearch_steps)
    if int(max_iter) < 0:
        raise ValueError(f"`max_iter` must be >= 0, got {max_iter}")
    state = _start_state(opt, params0, state, checkpoint, resume)
    step = _step_function(loss, opt, is_lbfgs)
    stopping = _Stopping(gtol, ftol, rtol, patience)
    run = _Progress(state, is_lbfgs)
    reason, converged = "max_iter reached", False
    it0 = it = int(state.iteration)
    try:
        for it in range(it0, it0 + int(max_iter)):
            new_params, new_opt_state, value, gnorm = step(run.params, run.opt_state)
            value, gnorm = float(value), float(gnorm)
            if not np.isfinite(value) or not np.isfinite(gnorm):
                reason = (f"non-finite loss or gradient at iteration {it} (loss={value}, |grad|={gnorm}): the "
                          "simulation probably failed for these parameters; try a bounded basis or a smaller step")
                break
            run.record(value, gnorm)
            _report(log, log_every, it, (value, gnorm), run.t0)
            stop = stopping.check(run.losses, gnorm)
            if stop is not None:
                reason, converged = stop, True
                break
            run.accept(new_params, new_opt_state)
            if checkpoint is not None:
                save_design_state(checkpoint, run.state(it + 1))
        else:
            if int(max_iter) > 0:
                run.ended_on_a_step()
    except KeyboardInterrupt:
        reason = f"interrupted at iteration {it} (the result holds the last completed iterate)"
        run.interrupted()
    return run.result(reason, converged)


class _Progress:
    """The optimisation of one :func:`design` call so far: the iterate, its optimiser state,
    the loss and gradient-norm histories, and the best iterate (what the non-L-BFGS
    optimisers return)."""

    def __init__(self, state: DesignState, is_lbfgs: bool):
        self.start, self.is_lbfgs = state, is_lbfgs
        self.params, self.opt_state = state.params, state.opt_state
        self.losses, self.gnorms = list(np.asarray(state.losses)), list(np.asarray(state.grad_norms))
        self.n_prev, self.n_applied = len(self.losses), 0
        self.best, self.last_value, self.t0 = (np.inf, state.params), None, _time.perf_counter()

    def record(self, value, gnorm):
        """The loss and gradient norm at the current iterate."""
        self.losses.append(value)
        self.gnorms.append(gnorm)
        self.best = (value, self.params) if value < self.best[0] else self.best

    def accept(self, params, opt_state):
        self.params, self.opt_state, self.n_applied = params, opt_state, self.n_applied + 1

    def state(self, iteration) -> DesignState:
        return DesignState(self.params, self.opt_state, jnp.asarray(iteration), jnp.asarray(self.losses),
                           jnp.asarray(self.gnorms))

    def ended_on_a_step(self):
        """The loop ended on an applied step: L-BFGS's line search stored the loss there."""
        if self.is_lbfgs:
            self.last_value = float(optax.tree_utils.tree_get(self.opt_state, "value"))

    def interrupted(self):
        """Ctrl-C: only the applied steps count."""
        del self.losses[self.n_prev + self.n_applied:], self.gnorms[self.n_prev + self.n_applied:]
        if self.n_applied > 0:
            self.ended_on_a_step()

    def result(self, reason, converged) -> DesignResult:
        n_done = len(self.losses) - len(np.asarray(self.start.losses))
        final_state = self.state(int(self.start.iteration) + n_done)
        # L-BFGS returns its last iterate (its line search's loss there); the others their best one
        use_best = not self.is_lbfgs and np.isfinite(self.best[0])
        final_loss = self.best[0] if use_best else (self.last_value if self.last_value is not None else
                                                    (self.losses[-1] if self.losses else float("nan")))
        return DesignResult(self.best[1] if use_best else self.params, float(final_loss), np.asarray(self.losses),
                            np.asarray(self.gnorms), reason, converged, final_state, _time.perf_counter() - self.t0)


def _report(log, log_every, it, value_and_norm, t0):
    """The `log` of :func:`design`: a line on stderr every `log_every` iterations, or the
    user's callable ``log(iteration, loss, grad_norm)``."""
    value, gnorm = value_and_norm
    if log is True and (it % max(1, log_every) == 0):
        print(f"  design iter {it:4d}  loss {value:.6e}  |grad| {gnorm:.3e}  "
              f"({_time.perf_counter() - t0:.1f} s)", file=sys.stderr, flush=True)
    elif callable(log):
        log(it, value, gnorm)


def _start_state(opt, params0, state, checkpoint, resume) -> DesignState:
    """The state :func:`design` starts from: `state`, the checkpoint (``resume``), or fresh
    at the checked `params0` (real, finite)."""
    params0 = jax.tree_util.tree_map(jnp.asarray, params0)
    for leaf in jax.tree_util.tree_leaves(params0):
        if not jnp.issubdtype(leaf.dtype, jnp.floating):
            raise TypeError(f"`params0` leaves must be real floating arrays, got dtype {leaf.dtype}")
        if not bool(jnp.all(jnp.isfinite(leaf))):
            raise ValueError("`params0` contains NaN or inf")
    if state is not None:
        if resume:
            raise ValueError("give either `state` or `resume=True`, not both")
        return state
    state = DesignState(params0, _strong(opt.init(params0)), jnp.asarray(0), jnp.zeros(0), jnp.zeros(0))
    if resume:
        if checkpoint is None or not os.path.exists(checkpoint):
            raise FileNotFoundError(f"`resume=True` needs an existing `checkpoint`, got {checkpoint!r}")
        state = load_design_state(checkpoint, state)
    return state


def _step_function(loss, opt, is_lbfgs):
    """One jitted optimiser step ``(params, opt_state) -> (params, opt_state, loss, |grad|)``
    (L-BFGS reuses the line search's value and gradient)."""
    value_and_grad = optax.value_and_grad_from_state(loss) if is_lbfgs else jax.value_and_grad(loss)

    @jax.jit
    def step(params, opt_state):
        if is_lbfgs:
            value, grad = value_and_grad(params, state=opt_state)
            updates, opt_state = opt.update(grad, opt_state, params, value=value, grad=grad, value_fn=loss)
        else:
            value, grad = value_and_grad(params)
            updates, opt_state = opt.update(grad, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, value, _tree_norm(grad)

    return step


class _Stopping:
    """The convergence tests of :func:`design`: ``|∇L| < gtol``, ``L < ftol``, or a relative
    decrease below `rtol` for `patience` consecutive iterations."""

    def __init__(self, gtol, ftol, rtol, patience):
        self.gtol, self.ftol, self.rtol, self.patience, self.stall = gtol, ftol, rtol, patience, 0

    def check(self, losses, gnorm) -> str | None:
        """The reason to stop after the iteration whose loss is ``losses[-1]``, or None."""
        value = losses[-1]
        if gnorm < self.gtol:
            return f"gradient norm {gnorm:.3e} < gtol"
        if self.ftol is not None and value < self.ftol:
            return f"loss {value:.3e} < ftol"
        if len(losses) > 1 and abs(losses[-2] - value) <= self.rtol * max(abs(losses[-2]), 1e-300):
            self.stall += 1
            if self.stall >= self.patience:
                return f"relative decrease below rtol for {self.patience} iterations"
        else:
            self.stall = 0
        return None


def save_design_state(path, state: DesignState) -> None:
    """Write a :class:`DesignState` (atomic: write, then rename)."""
    from .._results.atomic import atomic_path

    with atomic_path(path, ".eqx") as tmp, open(tmp, "wb") as f:
        f.write(np.asarray(state.losses.shape[0], np.int64).tobytes())
        eqx.tree_serialise_leaves(f, state)


def load_design_state(path, like: DesignState) -> DesignState:
    """Read a state written by :func:`save_design_state`; `like` gives the structure (the
    initial state for the same parameters and optimizer)."""
    with open(path, "rb") as f:
        n = int(np.frombuffer(f.read(8), np.int64)[0])
        like = eqx.tree_at(lambda s: (s.losses, s.grad_norms), like, (jnp.zeros(n), jnp.zeros(n)))
        return eqx.tree_deserialise_leaves(f, like)
