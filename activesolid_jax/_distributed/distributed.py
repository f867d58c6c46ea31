"""Sweeps past one machine: chunks of rows on a Dask cluster, results in one zarr store.

``sweep(fn, params, client=client, store="sweep.zarr")`` splits the parameter table into
chunks of `chunk_size` rows; each chunk is one Dask task, evaluated on a worker by the same
jitted core as the single-process :func:`activesolid_jax.sweep` (``vmap``, or ``shard_map`` over
the worker's own devices), and written by that worker into its own region of the store
(``xarray.Dataset.to_zarr(region=...)``). After the region, the worker marks the chunk done in
the store's ``chunk_done`` variable (one zarr chunk per sweep chunk, so workers never write the
same zarr chunk). So:

- **Resume.** Rerunning the same sweep on the same store runs only the chunks not marked done
  (``attrs["chunks_run"]`` says how many ran). A chunk whose worker died before its mark is run
  again and rewrites the same region: no row is lost or duplicated.
- **Identity.** The store carries a hash of the sweep (parameter names and values, `product`,
  `chunk_size`, the output shapes, and the caller's `key`, e.g. the hash of a CLI config) and
  refuses to resume a different sweep, or a store it did not write.
- **Failures.** A chunk that raises is re-evaluated one row at a time; a row that still raises
  is recorded as failed (``failed = 1``, its outputs NaN, the error in ``error``) with its
  parameters, reported in a warning, and the rest of the sweep goes on.
- **Compilation.** The function is sent to each worker once per sweep (``client.scatter`` of
  its pickle) and unpickled once per worker process, keyed by the pickle's hash: every task,
  and every later sweep of the same function, sees the same object, so the single-process
  sweep's cache traces and compiles it once per shape on each worker. Workers also share JAX's
  persistent compilation cache (`compilation_cache`, default the user's cache folder: ``activesolid_jax._xla.compile_cache_dir``), which
  serves a new worker or a new run the compiled programs.

Needs the optional extra ``pip install activesolid_jax[distributed]`` (dask.distributed, zarr).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import sys
import time as _time
import uuid
import warnings
from collections.abc import Callable, Mapping
from typing import NamedTuple

import numpy as np

from .._xla import compile_cache_dir

_STORE_ATTR = "activesolid_sweep"
_ERROR_WIDTH = 200


def _need_extra():
    try:
        import dask  # noqa: F401
        import distributed  # noqa: F401
        import zarr  # noqa: F401
    except ImportError as err:  # pragma: no cover - exercised where the extra is missing
        raise ImportError("sweeps on a Dask cluster need the optional extra: pip install "
                          f"'activesolid_jax[distributed]' (missing: {err.name})") from None


_PROTOCOLS = ("tcp", "tls", "inproc", "ucx", "ws", "wss")


def parse_scheduler(scheduler) -> tuple[str, object]:
    """A scheduler spec, parsed strictly: ``("local", N)`` for ``"local"`` (2 workers) or
    ``"local:N"``; ``("address", "proto://host:port")`` for an address with a protocol
    (``tcp``, ``tls``, ``inproc``, ``ucx``, ``ws``, ``wss``) or ``host:port`` (taken as
    ``tcp://host:port``: ``localhost:8786`` is an address, not a local cluster). Anything else
    is a ``ValueError`` naming `scheduler`. Nothing starts or connects."""
    import re

    if not isinstance(scheduler, str) or not scheduler.strip():
        raise ValueError(f"`scheduler` must be 'local', 'local:N' or a scheduler address (tcp://host:port or "
                         f"host:port), got {scheduler!r}")
    spec = scheduler.strip()
    if spec == "local" or spec.startswith("local:"):
        n = spec[6:] if spec != "local" else "2"
        if not re.fullmatch(r"\d+", n):
            raise ValueError(f"`scheduler` {scheduler!r}: 'local:N' needs an integer N")
        if int(n) < 1:
            raise ValueError(f"`scheduler` {scheduler!r}: N must be at least 1")
        return "local", int(n)
    proto, sep, rest = spec.partition("://")
    if not sep:
        proto, rest = "tcp", spec
    if proto not in _PROTOCOLS:
        raise ValueError(f"`scheduler` {scheduler!r}: unknown protocol {proto!r} (expected one of "
                         f"{', '.join(_PROTOCOLS)}, or 'local:N')")
    if proto != "inproc":
        host, colon, port = rest.rpartition(":")
        if not colon or not host or not re.fullmatch(r"\d+", port) or not 0 < int(port) < 65536:
            raise ValueError(f"`scheduler` {scheduler!r}: an address needs host:port with a port in 1-65535 "
                             "(or 'local:N' for worker processes on this machine)")
    return "address", f"{proto}://{rest}"


def connect(scheduler: str, *, timeout: float = 10.0):
    """A ``dask.distributed.Client`` from a scheduler spec (:func:`parse_scheduler`):
    ``"local:N"`` starts a ``LocalCluster`` of N worker processes (one thread each) on this
    machine; an address (``tcp://host:8786`` or ``host:8786``) connects to that scheduler. An
    address that does not answer within `timeout` seconds is a ``ConnectionError`` naming it."""
    kind, value = parse_scheduler(scheduler)
    _need_extra()
    from distributed import Client, LocalCluster

    if kind == "local":
        cluster = LocalCluster(n_workers=value, threads_per_worker=1, processes=True, dashboard_address=":0")
        return Client(cluster)
    scheduler = value
    try:
        return Client(scheduler, timeout=timeout)
    except (OSError, TimeoutError) as err:
        raise ConnectionError(f"`scheduler`: no Dask scheduler answered at {scheduler!r} within {timeout:g} s "
                              f"({type(err).__name__}: {err})") from None


def _output_spec(fn, names):
    """``{observable: (shape, dtype)}`` of one row, by ``jax.eval_shape`` (nothing runs)."""
    import jax
    import jax.numpy as jnp

    dtype = jnp.result_type(float)
    out = jax.eval_shape(fn, {k: jax.ShapeDtypeStruct((), dtype) for k in names})
    if not isinstance(out, Mapping):
        raise TypeError(f"`fn` must return a dict of observables, got {type(out).__name__}")
    return {k: (tuple(v.shape), np.dtype(v.dtype)) for k, v in out.items()}


def _sweep_hash(names, values, product, chunk_size, spec, key) -> str:
    h = hashlib.sha256()
    h.update(json.dumps({"names": names, "product": bool(product), "chunk_size": int(chunk_size),
                         "spec": {k: [list(s), str(d)] for k, (s, d) in spec.items()}, "key": str(key)},
                        sort_keys=True).encode())
    for k in names:
        h.update(np.ascontiguousarray(values[k], dtype=np.float64).tobytes())
    return h.hexdigest()


def _check_writable(store: str):
    parent = os.path.dirname(os.path.abspath(store)) or "."
    if not os.path.isdir(parent):
        raise ValueError(f"`store` {store!r}: its folder {parent!r} does not exist")
    probe_dir = store if os.path.isdir(store) else parent
    if not os.access(probe_dir, os.W_OK | os.X_OK):
        raise PermissionError(f"`store` {store!r}: {probe_dir!r} is not writable")


class _Plan(NamedTuple):
    """One distributed sweep: its `store` and its hash `digest`, the parameter table (`names`,
    `values`, `shape`, the flat rows `flat`, `product`), the rows `total` in `n_chunks`
    chunks of `chunk_size`, and the output `spec` ``{name: (shape, dtype)}``."""

    store: str
    digest: str
    names: list
    values: dict
    shape: tuple
    flat: dict
    product: bool
    total: int
    n_chunks: int
    chunk_size: int
    spec: dict


class _Task(NamedTuple):
    """What a chunk's task needs besides its rows: the parameter `names`, the `store`, the
    output `spec`, the batching `inner`, the compile cache folder and the driver's precision."""

    names: list
    store: str
    spec: dict
    inner: str
    cache_dir: str | None
    x64: bool


def _dims_of(k, s):
    return tuple(f"{k}_{i}" for i in range(len(s)))


def _open_or_create(plan: _Plan):
    """Open the store of this sweep (checked against its digest) or create it; returns the
    ``chunk_done`` flags."""
    import dask.array as da
    import xarray as xr

    store, digest, names, flat = plan.store, plan.digest, plan.names, plan.flat
    total, n_chunks, chunk_size, spec = plan.total, plan.n_chunks, plan.chunk_size, plan.spec

    if os.path.exists(store):
        try:
            old = xr.open_zarr(store, consolidated=False)
        except Exception as err:  # noqa: BLE001 - any unreadable store is foreign
            raise ValueError(f"`store` {store!r} exists and is not a sweep store ({type(err).__name__}: {err}); "
                             "choose another path or remove it") from None
        have = old.attrs.get(_STORE_ATTR)
        if have is None:
            raise ValueError(f"`store` {store!r} exists and was not written by activesolid_jax.sweep; choose another "
                             "path or remove it")
        if have != digest:
            raise ValueError(f"`store` {store!r} holds a different sweep (another parameter table, chunk size, "
                             "outputs or config): it cannot be resumed with this one; choose another path or "
                             "remove it")
        return np.asarray(old["chunk_done"].values, dtype=bool)
    data = {}
    for k, (s, d) in spec.items():
        fill = np.nan if np.issubdtype(d, np.floating) else 0
        data[k] = (("sample",) + _dims_of(k, s), da.full((total,) + s, fill, dtype=d, chunks=(chunk_size,) + s))
    data["failed"] = (("sample",), da.zeros(total, dtype=np.int8, chunks=chunk_size))
    data["error"] = (("sample",), da.full(total, "", dtype=f"<U{_ERROR_WIDTH}", chunks=chunk_size))
    data["chunk_done"] = (("chunk",), da.zeros(n_chunks, dtype=np.int8, chunks=1))
    coords = {k: ("sample", flat[k]) for k in names}
    attrs = {_STORE_ATTR: digest, "product": int(plan.product), "shape": json.dumps(list(plan.shape)),
             "names": json.dumps(names), "chunk_size": int(chunk_size)}
    # zarr format 2: its fixed-width unicode (the `error` messages) has a specification (v3 has none yet)
    # consolidated metadata: `xr.open_zarr(store)` reads it without a warning (the region writes
    # that follow change data only, never metadata)
    # built in a sibling folder and renamed into place: a reader (or a rerun after a kill) sees
    # either no store or a whole one, never the metadata half-written
    tmp = f"{store.rstrip(os.sep)}.creating-{uuid.uuid4().hex[:12]}"
    try:
        xr.Dataset(data, coords=coords, attrs=attrs).to_zarr(tmp, mode="w-", compute=False, consolidated=True,
                                                             zarr_format=2)
        try:
            os.rename(tmp, store)
        except OSError:
            if not os.path.exists(store):
                raise
            # another driver created it first: open theirs (checked against this sweep's digest)
            return _open_or_create(plan)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return np.zeros(n_chunks, dtype=bool)


def _short(err: BaseException) -> str:
    """A one-line error message: a runtime error raised inside a jitted function (an
    ``equinox.error_if``, a callback) carries its traceback in the message; keep its last
    ``...Error: message`` line."""
    text = f"{type(err).__name__}: {err}"
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    for ln in reversed(lines):
        head, sep, _ = ln.partition(": ")
        if sep and head.endswith(("Error", "Exception")) and not ln.startswith("File "):
            return ln[:_ERROR_WIDTH]
    return (lines[0] if lines else type(err).__name__)[:_ERROR_WIDTH]


_WORKER_FNS: dict = {}  # on a worker: the function of each sweep, by the hash of its pickle


def _worker_fn(blob):
    """The function pickled in `blob` ``(digest, bytes)``, unpickled once per worker process:
    every task and every later sweep of the same function get the same object, so the
    single-process sweep's compiled-program cache (keyed on the function) traces and compiles
    it once per shape on each worker."""
    digest, data = blob
    if digest not in _WORKER_FNS:
        import cloudpickle

        _WORKER_FNS[digest] = cloudpickle.loads(data)
    return _WORKER_FNS[digest]


def _run_chunk(fn, task: _Task, rows, c, start, n_valid, local_sweep):
    """One task: evaluate the rows of chunk `c` (padded to the chunk size; the first `n_valid`
    are rows ``start, start + 1, ...``) on this worker's devices with `local_sweep` (the
    single-process :func:`activesolid_jax.sweep`), in the driver's precision, write them to
    their region of the store, then mark the chunk done. Returns ``(c, failed rows [(row,
    message)], seconds)``."""
    import jax

    names, store, spec, inner, cache_dir, x64 = task

    jax.config.update("jax_enable_x64", bool(x64))
    if cache_dir:
        jax.config.update("jax_compilation_cache_dir", cache_dir)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    import xarray as xr

    fn = _worker_fn(fn)
    t0 = _time.perf_counter()
    n = len(next(iter(rows.values())))
    devices = jax.local_devices()
    per_dev = math.ceil(n / len(devices))
    failures = []
    try:
        ds = local_sweep(fn, rows, product=False, devices=devices, chunk_size=per_dev, inner=inner)
        out = {k: np.asarray(ds[k].values) for k in spec}
    except Exception:  # noqa: BLE001 - isolated row by row below
        out = {k: np.full((n,) + s, np.nan if np.issubdtype(d, np.floating) else 0, dtype=d)
               for k, (s, d) in spec.items()}
        for i in range(n_valid):
            one = {k: v[i:i + 1] for k, v in rows.items()}
            try:
                ds1 = local_sweep(fn, one, product=False, devices=devices[:1], chunk_size=1, inner=inner)
                for k in spec:
                    out[k][i] = np.asarray(ds1[k].values)[0]
            except Exception as err:  # noqa: BLE001 - recorded as a failed row
                failures.append((start + i, _short(err)))
    failed = np.zeros(n_valid, np.int8)
    error = np.full(n_valid, "", dtype=f"<U{_ERROR_WIDTH}")
    for row, msg in failures:
        failed[row - start] = 1
        error[row - start] = msg[:_ERROR_WIDTH]
    region = {"sample": slice(start, start + n_valid)}
    data = {k: (("sample",) + tuple(f"{k}_{i}" for i in range(len(s))), out[k][:n_valid])
            for k, (s, _) in spec.items()}
    data["failed"] = (("sample",), failed)
    data["error"] = (("sample",), error)
    xr.Dataset(data).to_zarr(store, region=region, consolidated=False)
    _mark_done(store, c)  # after the rows: a task killed between the two leaves the chunk to be redone
    return c, failures, _time.perf_counter() - t0


def _mark_done(store: str, c: int):
    """Mark chunk `c` of `store` finished (its own zarr chunk of ``chunk_done``, so concurrent
    tasks never write the same object). Written only after the chunk's rows, so a worker that
    dies in between leaves the chunk unmarked: the scheduler (or a rerun) redoes it and writes
    the same rows again."""
    import xarray as xr

    xr.Dataset({"chunk_done": (("chunk",), np.ones(1, np.int8))}).to_zarr(
        store, region={"chunk": slice(c, c + 1)}, consolidated=False)


class SweepOptions(NamedTuple):
    """The options of :func:`activesolid_jax.sweep` that a distributed sweep takes (their
    meaning is that function's)."""

    product: bool = True
    chunk_size: int | None = None
    inner: str = "vmap"
    key: str = ""
    progress: bool = True
    compilation_cache: str | None = None


def distributed_sweep(fn: Callable, params: Mapping, *, client, store, local: tuple,
                      options: SweepOptions = SweepOptions(), on_chunk: Callable | None = None):
    """:func:`activesolid_jax.sweep` with ``client=``: module docs. Returns the same labelled
    ``xarray.Dataset`` as the single-process sweep (read back from the store), with the
    variables ``failed`` and ``error`` per row and ``attrs`` ``n_chunks``, ``chunks_run``
    (this call), ``failed_rows`` and ``seconds``. `on_chunk(c, done, total)` is called on the
    driver as each chunk finishes (a progress hook). `local` is ``(local_sweep, table)``: the
    single-process sweep that each task runs and its parameter table (passed in, so that this
    module does not import the one that calls it)."""
    local_sweep, table = local
    product, chunk_size, inner, key, progress, compilation_cache = options
    _need_extra()
    import jax
    import xarray as xr

    if not callable(fn):
        raise TypeError("`fn` must be callable: fn(params_dict) -> {observable: array}")
    if inner not in ("vmap", "map"):
        raise ValueError(f"`inner` must be 'vmap' or 'map', got {inner!r}")
    if not isinstance(store, (str, os.PathLike)):
        raise TypeError(f"`store` must be a path (a zarr store for the results), got {store!r}")
    plan, n_workers = _make_plan(fn, params, (client, store), table, (product, chunk_size, key))
    done = _open_or_create(plan)
    todo = [c for c in range(plan.n_chunks) if not done[c]]
    cache_dir = compilation_cache if compilation_cache is not None else compile_cache_dir()
    t0 = _time.perf_counter()
    if progress:
        link = getattr(client, "dashboard_link", None)
        print(f"sweep: {len(todo)} of {plan.n_chunks} chunks to run ({plan.chunk_size} rows each) on {n_workers} "
              "workers" + (f"; dashboard {link}" if link else ""), file=sys.stderr, flush=True)
    task = _Task(plan.names, plan.store, plan.spec, inner, cache_dir, bool(jax.config.jax_enable_x64))
    futures = _submit(client, fn, plan, task, todo, local_sweep)
    _gather(futures, plan, progress, on_chunk)
    seconds = _time.perf_counter() - t0
    ds = xr.open_zarr(plan.store, consolidated=False).load()
    result = _reshape(ds, plan.names, plan.values, plan.shape, plan.product, plan.spec)
    result.attrs.update({"n_chunks": plan.n_chunks, "chunks_run": len(todo), "failed_rows": int(ds["failed"].sum()),
                         "seconds": seconds, "n_workers": n_workers, "store": plan.store})
    return result


def _make_plan(fn, params, where, table, how):
    """``(_Plan, workers)`` of a sweep of `fn` over `params` on the cluster and store `where`
    ``(client, store)``, with `how` ``(product, chunk_size, key)``; the chunk size defaults to
    a quarter of the rows per worker. The store is checked writable."""
    (client, store), (product, chunk_size, key) = where, how
    store = os.fspath(store)
    names, values, shape, flat = table(params, product)
    total = int(np.prod(shape))
    try:
        n_workers = max(1, len(client.scheduler_info()["workers"]))
    except Exception:  # noqa: BLE001 - an unusual client: size the chunks for two workers
        n_workers = 2
    if chunk_size is None:
        chunk_size = max(1, math.ceil(total / (4 * n_workers)))
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, (int, np.integer)) or chunk_size < 1:
        raise ValueError(f"`chunk_size` must be a positive integer (rows per task), got {chunk_size!r}")
    chunk_size = int(chunk_size)
    n_chunks = math.ceil(total / chunk_size)
    spec = _output_spec(fn, names)
    digest = _sweep_hash(names, values, product, chunk_size, spec, key)
    _check_writable(store)
    return _Plan(store, digest, names, values, shape, flat, product, total, n_chunks, chunk_size, spec), n_workers


def _submit(client, fn, plan: _Plan, task: _Task, todo, local_sweep):
    """One future per chunk in `todo`, each with its rows (padded to the chunk size); `fn` is
    scattered to every worker once."""
    if not todo:
        return []
    import cloudpickle

    data = cloudpickle.dumps(fn)
    fn_remote = client.scatter([(hashlib.sha256(data).hexdigest(), data)], broadcast=True, hash=False)[0]
    size, total = plan.chunk_size, plan.total
    padded = {k: np.concatenate([v, np.repeat(v[-1:], plan.n_chunks * size - total)]) for k, v in plan.flat.items()}
    return [client.submit(_run_chunk, fn_remote, task, {k: v[c * size:(c + 1) * size] for k, v in padded.items()},
                          c, c * size, min(size, total - c * size), local_sweep,
                          key=f"activesolid-sweep-{plan.digest[:12]}-{c}", pure=False)
            for c in todo]


def _gather(futures, plan: _Plan, progress, on_chunk):
    """Wait for the chunks as they finish: a warning per failed row (with its parameters), the
    progress bar, and `on_chunk(c, done, total)`."""
    from distributed import as_completed

    bar = None
    if progress and futures:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(futures), desc="sweep chunks", unit="chunk", file=sys.stderr)
    finished = 0
    try:
        for fut in as_completed(futures):
            c, failures, _ = fut.result()
            finished += 1
            for row, msg in failures:
                p = {k: float(plan.flat[k][row]) for k in plan.names}
                warnings.warn(f"sweep: row {row} {p} failed: {msg}", stacklevel=4)
            if bar is not None:
                bar.update(1)
            if on_chunk is not None:
                on_chunk(c, finished, len(futures))
    finally:
        if bar is not None:
            bar.close()


def _reshape(ds, names, values, shape, product, spec):
    """The store's rows as the single-process sweep lays them out (one dimension per name
    with ``product=True``, else ``"sample"``)."""
    import xarray as xr

    data = {}
    dims = tuple(names) if product else ("sample",)
    for k in list(spec) + ["failed", "error"]:
        arr = np.asarray(ds[k].values)
        extra = arr.shape[1:]
        data[k] = (dims + tuple(f"{k}_{i}" for i in range(len(extra))), arr.reshape(shape + extra))
    coords = {k: values[k] for k in names} if product else {k: ("sample", values[k]) for k in names}
    return xr.Dataset(data, coords=coords)
