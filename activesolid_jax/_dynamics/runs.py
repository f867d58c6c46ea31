"""Runs of the adiabatic dynamics: `simulate` (segment by segment between the saved times, with
checkpoints, resume and progress), the `Trajectory` it returns, saving and loading trajectories,
and the Eulerian check of the quasiconformal flow (docs/theory.md §3.3).
"""

from __future__ import annotations

import os
import time as _time
from typing import NamedTuple

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._core.domain import AbstractGrid
from .._errors import ConvergenceError, SimulationError  # noqa: F401  (re-exported)
from .._core.validate import check_metric
from .._core.validate import front_door
from .progress import AbstractProgressMeter, progress_meter
from .dynamics import (ActiveSolid, Fields, State, _derive, _initial_state, _ode_args, _tracker, _vector_field,
                       check_model, step_controller)


class Trajectory(eqx.Module):
    """A simulated trajectory: every field of :class:`Fields` stacked over the saved times `ts`,
    plus solver statistics (`num_steps` and `num_rejected` per segment).

    Every saved state converged (otherwise :func:`simulate` raises); whether the grid
    resolved them is `worst_resolution` (the largest spectral-tail estimate over the saved
    times, attained at `worst_resolution_time`) against `resolution_tol` (`resolved`).
    """

    grid: object
    ts: Array
    fields: Fields
    num_steps: Array
    num_rejected: Array
    resolution_tol: float | None = eqx.field(default=None, static=True)

    @property
    def worst_resolution(self) -> Array:
        """Largest spectral-tail estimate of the truncation error over the saved times."""
        return jnp.max(self.fields.resolution)

    @property
    def worst_resolution_time(self) -> float:
        """The saved time at which `worst_resolution` is attained."""
        return float(np.asarray(self.ts)[int(jnp.argmax(self.fields.resolution))])

    @property
    def resolved(self) -> Array:
        """``worst_resolution <= resolution_tol`` (default ``1e-6`` in float64, ``1e-4`` in float32)."""
        from .._core.resolution import default_resolution_tol

        tol = default_resolution_tol(self.fields.g.dtype) if self.resolution_tol is None else self.resolution_tol
        return self.worst_resolution <= tol

    def __getattr__(self, name):
        if name in Fields.__dataclass_fields__:
            return getattr(self.fields, name)
        raise AttributeError(name)


@eqx.filter_jit
def _segment(grid, model, solver, controller, t0, t1, y0, max_steps):
    term = diffrax.ODETerm(_vector_field(grid, model))
    sol = diffrax.diffeqsolve(term, solver, t0, t1, None, y0, args=_ode_args(grid, model, y0),
                              stepsize_controller=controller, saveat=diffrax.SaveAt(t1=True), max_steps=max_steps,
                              throw=False)
    y1 = jax.tree_util.tree_map(lambda x: x[-1], sol.ys)
    return y1, sol.result == diffrax.RESULTS.successful, sol.stats["num_accepted_steps"], sol.stats["num_rejected_steps"]


@eqx.filter_jit
def _derive_core(grid, model, t, g, a, warm):
    return _derive(grid, model, t, g, a, warm=warm)[0]


def _derive_jit(grid, model, t, y):
    """Fields at a saved state `y` (a tracked ``w`` warm-starts the force balance)."""
    warm = None if y.tracked is None else _tracker(grid, model).warm_start(y.tracked)
    return _derive_core(grid, model, jnp.asarray(t, dtype=y.g.dtype), y.g, y.a, warm)


@eqx.filter_jit
def _initial_state_jit(grid, model, g0, a0, t0=None):
    return _initial_state(grid, model, g0, a0, t0)


def _stack(items):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *items)


class _Run(NamedTuple):
    """What every segment of one :func:`simulate` call shares."""

    grid: object
    model: ActiveSolid
    solver: object
    controller: object
    ts: np.ndarray
    max_steps: int
    checkpoint: object
    meter: AbstractProgressMeter


class _Record(NamedTuple):
    """The run so far, appended to segment by segment: the states, their derived fields,
    the accepted and rejected step counts."""

    states: list
    saved: list
    steps: list
    rejected: list


def _segments(run: _Run, rec: _Record, start, stop, y, meter_state, t_wall):
    """The saved segments ``[ts[i], ts[i+1]]`` of :func:`simulate` from `start` to `stop`, one
    compiled ``diffeqsolve`` each (appending to `rec`, and to the checkpoint after each); a
    failed segment raises :class:`SimulationError` with the states saved before it. Returns
    the meter's state."""
    grid, model, ts = run.grid, run.model, run.ts
    for i in range(start, stop):
        try:
            # times travel as arrays: filter_jit would treat Python floats as static and recompile
            y1, ok, ns, nr = _segment(grid, model, run.solver, run.controller, jnp.asarray(ts[i]),
                                      jnp.asarray(ts[i + 1]), y, run.max_steps)
            ok = bool(ok) and bool(jnp.all(jnp.isfinite(y1.g)))
        except (ConvergenceError, eqx.EquinoxRuntimeError) as err:  # pragma: no cover - defensive
            ok, ns, nr, y1 = False, 0, 0, y
            del err
        if not ok:
            traj = Trajectory(grid, jnp.asarray(ts[: len(rec.saved)]), _stack(rec.saved), jnp.asarray(rec.steps),
                              jnp.asarray(rec.rejected))
            raise SimulationError(
                f"simulate: integration failed in [{ts[i]:g}, {ts[i + 1]:g}] (a static solve did not converge, "
                "e.g. tension triangles degenerate with |μ| → 1, or the step size collapsed); the states saved "
                f"up to t={ts[i]:g} are in `.trajectory`", traj, float(ts[i]))
        y = y1
        rec.steps.append(int(ns))
        rec.rejected.append(int(nr))
        rec.states.append(y)
        rec.saved.append(_derive_jit(grid, model, ts[i + 1], y))
        if run.checkpoint is not None:
            _write_checkpoint(run.checkpoint, ts, i + 1, rec.states, rec.steps, rec.rejected, _tracker(grid, model))
        meter_state = run.meter.step(meter_state, float(ts[i + 1]), int(ns), _time.perf_counter() - t_wall)
    return meter_state


@front_door("simulate")
def simulate(
    grid: AbstractGrid,
    g0: Float[Array, "... 2 2"],
    a0: Float[Array, "... 2 2"] | None = None,
    *,
    model: ActiveSolid,
    ts: Float[Array, " T"] | None = None,
    saveat: diffrax.SaveAt | None = None,
    solver: diffrax.AbstractSolver | None = None,
    stepsize_controller: diffrax.AbstractStepSizeController | None = None,
    max_steps: int = 4096,
    progress: bool = False,
    checkpoint: str | os.PathLike | None = None,
    resume: bool = False,
    max_segments: int | None = None,
    resolution_tol: float | None = None,
    require_resolved: bool = False,
    **keywords,
) -> Trajectory:
    """Integrate the adiabatic dynamics of ``(g, a)`` and return the :class:`Trajectory`.

    **Arguments:**

    - `grid`: :class:`PeriodicGrid` or :class:`DiskGrid`.
    - `g0`, `a0`: initial tension and adjacency metrics (default ``a0 = g0``, a foam).
    - `model`: an :class:`ActiveSolid`.
    - `ts`: increasing saved times (the first is the initial time). The run is integrated
      segment by segment between them. Alternatively pass ``saveat=diffrax.SaveAt(ts=...)``
      (only its `ts` is used; the fields saved are always those of :class:`Fields`).
    - `solver`, `stepsize_controller`: any diffrax solver and step-size controller, the
      integration's options as objects (default ``Tsit5()`` with
      ``PIDController(rtol=1e-8, atol=1e-10)`` in float64, ``(1e-5, 1e-6)`` in float32). ``rtol=`` and ``atol=`` are a shorthand for
      that controller's tolerances (not with a `stepsize_controller`).
    - `progress`: an :class:`AbstractProgressMeter` (diffrax-style, ``init``/``step``/``close``
      between the saved segments), or ``False`` (default in library calls: quiet,
      :class:`NoProgressMeter`), ``True`` (one line per segment on stderr,
      :class:`TextProgressMeter`) or ``"bar"`` (a tqdm bar over the simulated time on stderr,
      :class:`TqdmProgressMeter`; the command line uses it).
    - `checkpoint`: a ``.npz`` path written atomically after every segment; with
      ``resume=True`` the run continues from it and reproduces an uninterrupted run.
    - `max_segments`: stop (returning the partial trajectory) after this many segments,
      e.g. to fit a wall-clock budget; resume later from the checkpoint.
    - `resolution_tol`, `require_resolved`: the run reports the worst spectral-tail
      estimate of the truncation error over its saved states
      (``Trajectory.worst_resolution``, per state ``Trajectory.resolution``). If it exceeds
      `resolution_tol` (default ``1e-6`` in float64, ``1e-4`` in float32) the run emits one
      :class:`ResolutionWarning` naming the estimate, the time and a finer grid, or raises
      :class:`ResolutionError` with `require_resolved` (after the checkpoint is written).

    **Errors.** If a static solve fails (e.g. tension triangles degenerate, ``|μ| → 1``)
    the integrator rejects the step; when it gives up, :class:`SimulationError` names the
    time and carries the states saved so far (``.trajectory``); the checkpoint survives.
    """
    g0 = check_metric(grid, jnp.asarray(g0), "g0")
    a0 = g0 if a0 is None else check_metric(grid, jnp.asarray(a0, g0.dtype), "a0")
    if not isinstance(model, ActiveSolid):
        raise TypeError(f"`model` must be an ActiveSolid, got {type(model).__name__}")
    check_model(grid, model)
    ts = _saved_times(ts, saveat)
    meter = progress_meter(progress)
    solver = diffrax.Tsit5() if solver is None else solver
    controller = step_controller(stepsize_controller, keywords, "simulate", g0.dtype)
    start, rec = _first_states(grid, model, (g0, a0), ts, (checkpoint, resume))
    y = rec.states[-1]
    t_wall = _time.perf_counter()
    stop = ts.size - 1 if max_segments is None else min(ts.size - 1, start + int(max_segments))
    meter_state = meter.init(float(ts[start]), float(ts[-1]))
    try:
        meter_state = _segments(_Run(grid, model, solver, controller, ts, max_steps, checkpoint, meter), rec,
                                start, stop, y, meter_state, t_wall)
    finally:
        meter.close(meter_state)
    from .._core.resolution import default_resolution_tol, report_resolution

    tol = default_resolution_tol(g0.dtype) if resolution_tol is None else float(resolution_tol)
    traj = Trajectory(grid, jnp.asarray(ts[: len(rec.saved)]), _stack(rec.saved), jnp.asarray(rec.steps),
                      jnp.asarray(rec.rejected), tol)
    report_resolution(f"simulate (worst saved state, t={traj.worst_resolution_time:g})", grid, True,
                      traj.worst_resolution, tol, require_resolved)
    return traj


def _saved_times(ts, saveat) -> np.ndarray:
    """The saved times of :func:`simulate`: `ts`, or those of ``saveat=SaveAt(ts=...)``
    (checked: at least two, finite, strictly increasing)."""
    if saveat is not None:
        if ts is not None:
            raise ValueError("give either `ts` or `saveat`, not both")
        ts = getattr(saveat.subs, "ts", None)
        if ts is None:
            raise ValueError("`saveat` must be diffrax.SaveAt(ts=...) with explicit times")
    if ts is None:
        raise ValueError("`ts` (or `saveat=diffrax.SaveAt(ts=...)`) is required")
    ts = np.asarray(ts, dtype=float)
    if ts.ndim != 1 or ts.size < 2 or np.any(np.diff(ts) <= 0) or not np.all(np.isfinite(ts)):
        raise ValueError("`ts` must be a 1-D array of at least two strictly increasing finite times")
    return ts


def _first_states(grid, model, initial, ts, resume_from):
    """``(index, _Record)`` that :func:`simulate` starts from: with `resume_from` ``(checkpoint,
    True)`` the run saved there, else the state at ``ts[0]`` of the metrics `initial` ``(g0, a0)``."""
    checkpoint, resume = resume_from
    if resume:
        start, states, steps, rejected = _resumed(checkpoint, ts, grid, model)
        return start, _Record(states, [_derive_jit(grid, model, ts[i], y) for i, y in enumerate(states)], steps,
                              rejected)
    g0, a0 = initial
    y = _initial_state_jit(grid, model, g0, a0, jnp.asarray(ts[0], g0.dtype))
    saved = [_derive_jit(grid, model, ts[0], y)]
    if not bool(saved[0].ok):
        raise SimulationError(f"simulate: the static solves fail for the initial state at t={ts[0]:g}")
    return 0, _Record([y], saved, [], [])


def _resumed(checkpoint, ts, grid, model):
    """``(index, states, steps, rejected)`` of the run saved in `checkpoint` (written by
    :func:`simulate` with the same `ts` and a model of the same kind)."""
    if checkpoint is None or not os.path.exists(checkpoint):
        raise FileNotFoundError(f"`resume=True` needs an existing `checkpoint`, got {checkpoint!r}")
    states = []
    with np.load(checkpoint) as ck:
        if not np.array_equal(ck["ts"], ts):
            raise ValueError("`resume`: the checkpoint was written for different `ts`")
        start = int(ck["index"])
        tracker = _tracker(grid, model)
        keys = () if tracker is None else tracker.checkpoint_keys
        if keys and not all(f"saved_{k}" in ck.files for k in keys):
            raise ValueError("`resume`: the checkpoint has no force-balanced state "
                             f"({', '.join('saved_' + k for k in keys)}) but `model` tracks one (it was "
                             "written by a run with a different model)")
        for i in range(start + 1):
            tracked = tuple(jnp.asarray(ck[f"saved_{k}"][i]) for k in keys) if keys else None
            states.append(State(jnp.asarray(ck["saved_g"][i]), jnp.asarray(ck["saved_a"][i]), tracked))
        return start, states, list(ck["steps"]), list(ck["rejected"])


def _atomic_savez(path, **arrays):
    from .._results.atomic import atomic_path

    with atomic_path(path, ".npz") as tmp:
        np.savez(tmp, **arrays)


def _write_checkpoint(path, ts, index, states, steps, rejected, tracker=None):
    """The ODE states at every saved time (a resumed run re-derives its fields from them)."""
    arrays = {"saved_g": np.stack([np.asarray(y.g) for y in states]),
              "saved_a": np.stack([np.asarray(y.a) for y in states])}
    if states[0].tracked is not None:  # the tracked force balance, leaf by leaf
        for j, key in enumerate(tracker.checkpoint_keys):
            arrays[f"saved_{key}"] = np.stack([np.asarray(jax.tree_util.tree_leaves(y.tracked)[j]) for y in states])
    _atomic_savez(path, ts=ts, index=index, steps=np.asarray(steps, int), rejected=np.asarray(rejected, int),
                  **arrays)


def save_trajectory(path, traj: Trajectory) -> None:
    """Write a trajectory losslessly to ``.npz`` (atomic: write, then rename)."""
    grid = traj.grid
    import json

    meta = json.dumps(grid.metadata())
    arrays = {f"field_{k}": np.asarray(getattr(traj.fields, k)) for k in Fields.__dataclass_fields__}
    tol = np.nan if traj.resolution_tol is None else float(traj.resolution_tol)
    _atomic_savez(path, grid_metadata=np.asarray(meta), ts=np.asarray(traj.ts),
                  num_steps=np.asarray(traj.num_steps), num_rejected=np.asarray(traj.num_rejected),
                  resolution_tol=np.asarray(tol), **arrays)


def load_trajectory(path) -> Trajectory:
    """Read a trajectory written by :func:`save_trajectory` (exact round trip)."""
    with np.load(path) as f:
        grid = _grid_of_file(f)
        fields = Fields(**{k: jnp.asarray(f[f"field_{k}"]) if f"field_{k}" in f.files else _missing(k, f["ts"])
                           for k in Fields.__dataclass_fields__})
        tol = float(f["resolution_tol"]) if "resolution_tol" in f.files else np.nan
        return Trajectory(grid, jnp.asarray(f["ts"]), fields, jnp.asarray(f["num_steps"]), jnp.asarray(f["num_rejected"]),
                          None if np.isnan(tol) else tol)


def _grid_of_file(f):
    """The grid of a trajectory file: JSON ``grid_metadata`` (the one format, as in netCDF), or
    the ``grid`` string triple of files written before it."""
    import json

    from .._core.domain import domain_by_name, grid_from_metadata

    if "grid_metadata" in f.files:
        return grid_from_metadata(json.loads(str(f["grid_metadata"])))
    kind, p1, p2 = (str(x) for x in f["grid"])
    # the old triple holds the domain's two grid parameters in the order of its config keys
    keys = list(domain_by_name(kind).config_grid_keys)
    return grid_from_metadata({"grid_kind": kind, keys[0]: p1, keys[1]: p2})


def _missing(name, ts):
    """A field absent from a file written before it existed: only ``resolution`` (NaN: unknown)."""
    if name != "resolution":
        raise ValueError(f"the trajectory file has no field {name!r}: it was not written by save_trajectory")
    return jnp.full(np.shape(ts), jnp.nan)


def eulerian_qc_rate(traj: Trajectory):
    """``∂̄_z ż`` along a trajectory, to compare with ``m_zz/4`` (eq. beltrami_flow_Eulerian).

    ``ż`` is the central finite difference of ``z`` in time; its ξ-derivatives are the
    finite differences of the saved Wirtinger derivatives of ``z`` (differentiation
    commutes with the difference quotient), converted to current z-coordinates by
    ``∂̄_z = (∂z ∂̄_ξ - ∂̄z ∂_ξ)/J``. Returns ``(rate, times)`` at the interior saved times.
    """
    ts = np.asarray(traj.ts)
    dt = (ts[2:] - ts[:-2]).reshape((-1,) + (1,) * (traj.dz.ndim - 1))
    a_, b_ = traj.dz[1:-1], traj.dzbar[1:-1]
    ddz = (traj.dz[2:] - traj.dz[:-2]) / dt
    ddzb = (traj.dzbar[2:] - traj.dzbar[:-2]) / dt
    J = jnp.abs(a_) ** 2 - jnp.abs(b_) ** 2
    return (a_ * ddzb - b_ * ddz) / J, ts[1:-1]
