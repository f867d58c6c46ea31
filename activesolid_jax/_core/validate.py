"""Input validation shared by the solvers.

Shape errors are always raised eagerly as ``ValueError``. Value errors (NaN,
non-SPD metric, ``|μ| ≥ 1``, ...) are raised as ``ValueError`` when the input is a
concrete array, and through ``equinox.error_if`` (an ``EquinoxRuntimeError`` at
run time) when the function is traced under ``jit``/``vmap``/``grad``.
"""

from __future__ import annotations

import contextlib
import contextvars

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array


_TRUSTED = contextvars.ContextVar("activesolid_jax_trusted_inputs", default=False)


@contextlib.contextmanager
def trusted_inputs():
    """Inside the ODE right-hand side, whose metrics were sanitised once on entry (invalid
    trial states replaced and flagged, ``sanitize_metric``), the solvers skip re-checking the
    values of traced metrics and Beltrami coefficients (shape checks stay): the checks would
    repeat the same reductions in every solve of every evaluation."""
    token = _TRUSTED.set(True)
    try:
        yield
    finally:
        _TRUSTED.reset(token)


def trusted(x) -> bool:
    """`x` is traced inside :func:`trusted_inputs` (its values were validated upstream)."""
    return _TRUSTED.get() and isinstance(x, jax.core.Tracer)


def is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def all_concrete(*trees) -> bool:
    """No array leaf of `trees` is a tracer (the caller runs eagerly)."""
    return all(is_concrete(x) for x in jax.tree_util.tree_leaves(trees))


_FRONT_DOOR = contextvars.ContextVar("activesolid_front_door", default=None)


def front_door(name: str):
    """Decorate a public function `name` (e.g. ``"equilibrium"``): a bad argument found anywhere
    below it names the function, ``"equilibrium: `g` is not positive definite ..."`` (the
    outermost front door of a call names it; under ``jit`` the name is in the traced check's
    message)."""
    import functools

    def deco(fn):
        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            if _FRONT_DOOR.get() is not None:
                return fn(*args, **kwargs)
            token = _FRONT_DOOR.set(name)
            try:
                return fn(*args, **kwargs)
            finally:
                _FRONT_DOOR.reset(token)
        return wrapper
    return deco


def named(message: str) -> str:
    """`message` prefixed with the current front door's name (:func:`front_door`), when it is
    an argument's message (it starts with the argument's name in backticks)."""
    where = _FRONT_DOOR.get()
    return f"{where}: {message}" if where is not None and message.startswith("`") else message


def _fail(x: Array, bad, message: str) -> Array:
    """Raise `message` if `bad` holds: eagerly when concrete, via ``eqx.error_if`` when traced."""
    message = named(message)
    if is_concrete(bad):
        if bool(np.asarray(bad)):
            raise ValueError(message)
        return x
    return eqx.error_if(x, bad, message)


def check_finite(x: Array, name: str) -> Array:
    return _fail(x, ~jnp.all(jnp.isfinite(x)), f"`{name}` contains NaN or infinite values")


def check_metric(grid, g: Array, name: str = "g") -> Array:
    """Check that `g` is a finite, symmetric, positive definite tensor field on `grid`."""
    grid.check_field(g, name, (2, 2))
    if not jnp.issubdtype(jnp.result_type(g), jnp.floating):
        raise TypeError(named(f"`{name}` must be a real floating-point array, got dtype {jnp.result_type(g)}"))
    if trusted(g):
        return g
    g = check_finite(g, name)
    scale = jnp.max(jnp.abs(g))
    eps = 1e3 * jnp.finfo(jnp.result_type(g)).eps
    asym = jnp.max(jnp.abs(g[..., 0, 1] - g[..., 1, 0]))
    g = _fail(g, asym > eps * scale, f"`{name}` is not symmetric (max |{name}12 - {name}21| is too large)")
    det = g[..., 0, 0] * g[..., 1, 1] - g[..., 0, 1] * g[..., 1, 0]
    not_pd = jnp.any(g[..., 0, 0] <= 0) | jnp.any(det <= eps * scale**2)
    return _fail(g, not_pd, f"`{name}` is not positive definite at some node (a metric must be SPD)")


def sanitize_metric(g: Array) -> tuple[Array, Array]:
    """``(g_safe, good)``: `g` where it is a finite SPD field, else the identity, and the flag.

    Used on the ``throw=False`` paths (inside ODE steps and line searches), where a failed
    trial state must give a "not converged" result rather than a run-time error.
    """
    good = jnp.all(jnp.isfinite(g)) & jnp.all(g[..., 0, 0] > 0)
    good = good & jnp.all(g[..., 0, 0] * g[..., 1, 1] - g[..., 0, 1] * g[..., 1, 0] > 0)
    # symmetric to 1e-8, or to 1000 eps where that is larger: an ODE stage's roundoff leaves
    # an asymmetry of a few eps, which in float32 is above 1e-8 (every trial state was
    # rejected and the step size collapsed)
    sym_tol = max(1e-8, 1e3 * float(jnp.finfo(g.dtype).eps))
    good = good & jnp.all(jnp.abs(g[..., 0, 1] - g[..., 1, 0]) <= sym_tol * jnp.max(jnp.abs(g)))
    eye = jnp.broadcast_to(jnp.eye(2, dtype=g.dtype), g.shape)
    return jnp.where(good, g, eye), good


def check_beltrami(grid, mu: Array, name: str = "mu", bound: float = 1.0) -> Array:
    """Check that `mu` is a finite complex field on `grid` with ``max |mu| < bound``."""
    grid.check_field(mu, name)
    if trusted(mu):
        return mu
    mu = check_finite(mu, name)
    return _fail(
        mu,
        jnp.max(jnp.abs(mu)) >= bound,
        f"`{name}` must satisfy max|{name}| < {bound} (a Beltrami coefficient with |μ| >= 1 "
        "describes a degenerate or orientation-reversing map)",
    )


def check_scalar_field(grid, x, name: str, positive: bool = False) -> Array:
    """Broadcast a scalar or a ``grid.shape`` array; check finiteness (and positivity)."""
    x = jnp.asarray(x)
    if x.ndim == 0:
        x = jnp.broadcast_to(x, grid.shape)
    grid.check_field(x, name)
    if trusted(x):
        return x
    x = check_finite(x, name)
    if positive:
        x = _fail(x, jnp.any(x <= 0), f"`{name}` must be positive everywhere")
    return x


def check_field_shape(grid_shape, f, name: str, trailing, label: str) -> None:
    """Raise a ``ValueError`` naming `name` if ``shape(f) != grid_shape + trailing``."""
    want = tuple(grid_shape) + tuple(trailing)
    if tuple(jnp.shape(f)) != want:
        hint = " (for batched use, vmap over the leading axis)" if jnp.ndim(f) > len(want) else ""
        raise ValueError(named(f"`{name}` must have shape {want} on this {label}, got {tuple(jnp.shape(f))}{hint}"))
