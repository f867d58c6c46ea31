"""The package's exceptions and warnings, in one module.

- :class:`ConvergenceError`: a solver did not reach its tolerance (``throw=True``).
- :class:`SimulationError`: a run stopped early; carries the states saved so far.
- :class:`ResolutionWarning` / :class:`ResolutionError`: a solve converged on a grid too
  coarse for its data (see the docs, "Converged is not resolved").
- :class:`ConfigError`: a configuration file is invalid; the message names the key.
- :class:`DataError`: observed data are invalid; the message names the file, row and column.
- :class:`FitError`: a fit cannot start (the model is not finite at its starting point).
- :class:`CommandError`: a one-line error of a command-line command, with its exit code.

Bad arguments raise ``ValueError`` (or ``TypeError`` for an option of the other domain)
naming the argument; under ``jit`` they surface as Equinox runtime errors with the same text.
"""

from __future__ import annotations


class ConvergenceError(RuntimeError):
    """A solver did not reach its tolerance."""


class SimulationError(RuntimeError):
    """A run stopped early (a static solve failed or the integrator gave up).

    ``.trajectory`` holds the states saved up to the failure; ``.time`` the time at
    which the failing segment started.
    """

    def __init__(self, message, trajectory=None, time=None):
        super().__init__(message)
        self.trajectory = trajectory
        self.time = time


class ResolutionWarning(UserWarning):
    """A solve converged but its spectral-tail estimate exceeds ``resolution_tol``."""


class ResolutionError(ValueError):
    """Raised with ``require_resolved=True`` when a converged solve is not resolved."""


class ConfigError(ValueError):
    """A configuration file is invalid; the message names the key."""


def check_converged(x, ok, message: str, detail=None):
    """The one throw policy of the solvers: return `x` when `ok`; otherwise raise
    :class:`ConvergenceError` with `message` (plus ``detail()``, the measured residuals) when
    `ok` is concrete (an eager call), or attach a runtime error with `message` to `x`
    (``equinox.error_if``) when it is traced (under ``jit``/``vmap``)."""
    import equinox as eqx
    import jax

    if not isinstance(ok, jax.core.Tracer):
        if not bool(ok):
            raise ConvergenceError(message + ("" if detail is None else f" [{detail()}]"))
        return x
    return eqx.error_if(x, ~ok, message)


class DataError(ValueError):
    """Observed data are invalid; the message names the file, and the row and column where they apply."""



class FitError(RuntimeError):
    """A fit cannot proceed: the model is not finite at the starting point. `details` says
    where (e.g. ``{"frames": [...], "tracks": [...]}``)."""

    def __init__(self, message: str, details: dict | None = None):
        super().__init__(message)
        self.details = dict(details or {})


class CommandError(Exception):
    """A one-line error of a command-line command (exit code `code`)."""

    def __init__(self, message: str, code: int = 2):
        super().__init__(message)
        self.code = code
