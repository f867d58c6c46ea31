"""Progress meters of long runs, in the manner of diffrax's (``diffrax.AbstractProgressMeter``):
an object with ``init``/``step``/``close`` that :func:`activesolid_jax.simulate` calls on the
host between its saved segments (``progress=`` takes one; ``False``, ``True`` and ``"bar"``
are short for :class:`NoProgressMeter`, :class:`TextProgressMeter` and
:class:`TqdmProgressMeter`). A meter holds no state of its own: ``init`` returns the state
that ``step`` and ``close`` receive.
"""

from __future__ import annotations

import abc
import sys

import equinox as eqx


class AbstractProgressMeter(eqx.Module):
    """Reports a run's progress over simulated time ``[t0, t1]``."""

    @abc.abstractmethod
    def init(self, t0: float, t1: float):
        """Start a run over ``[t0, t1]``; returns the meter's state."""

    @abc.abstractmethod
    def step(self, state, t: float, steps: int, seconds: float):
        """The run reached time `t` after `steps` solver steps and `seconds` of wall time;
        returns the new state."""

    @abc.abstractmethod
    def close(self, state) -> None:
        """The run ended (normally or not)."""


class NoProgressMeter(AbstractProgressMeter):
    """Says nothing (the default of library calls)."""

    def init(self, t0, t1):
        return None

    def step(self, state, t, steps, seconds):
        return state

    def close(self, state):
        return None


class TextProgressMeter(AbstractProgressMeter):
    """One line per saved segment on stderr: ``t = 0.5 / 1  (12 steps, 3.1 s)``; the first
    line says that the first segment compiles."""

    def init(self, t0, t1):
        print(f"  t = {t0:.4g} / {t1:.4g}  (compiling the first segment on a first run)", file=sys.stderr, flush=True)
        return (t0, t1)

    def step(self, state, t, steps, seconds):
        print(f"  t = {t:.4g} / {state[1]:.4g}  ({steps} steps, {seconds:.1f} s)", file=sys.stderr, flush=True)
        return state

    def close(self, state):
        return None


class TqdmProgressMeter(AbstractProgressMeter):
    """A tqdm bar over the simulated time on stderr: ``simulate t = 0.5 / 1: 50%|███| [00:03<00:03,
    12 steps]`` (before the first segment: "compiling the first segment")."""

    def init(self, t0, t1):
        from tqdm.auto import tqdm

        bar = tqdm(total=t1 - t0, desc=f"simulate t = {t0:.4g} / {t1:.4g} (compiling the first segment)", unit="t",
                   file=sys.stderr, leave=True, bar_format="{desc}: {percentage:3.0f}%|{bar}| [{elapsed}<{remaining}{postfix}]")
        return (bar, t0, t1)

    def step(self, state, t, steps, seconds):
        bar, t0, t1 = state
        bar.set_description_str(f"simulate t = {t:.4g} / {t1:.4g}", refresh=False)
        bar.set_postfix_str(f"{steps} steps", refresh=False)
        bar.update(t - t0 - bar.n)
        return state

    def close(self, state):
        state[0].close()


def progress_meter(progress) -> AbstractProgressMeter:
    """`progress` as a meter: an :class:`AbstractProgressMeter`, or ``False``/``None``,
    ``True``, ``"bar"`` (module docs)."""
    if isinstance(progress, AbstractProgressMeter):
        return progress
    if progress is None or progress is False:
        return NoProgressMeter()
    if progress is True:
        return TextProgressMeter()
    if progress == "bar":
        return TqdmProgressMeter()
    raise ValueError(f"`progress` must be an AbstractProgressMeter, False, True or 'bar', got {progress!r}")
