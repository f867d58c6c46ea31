"""Batch parameter sweeps: ``vmap`` on one device, ``shard_map`` + ``vmap`` across many.

``sweep(fn, {"gamma_t1": [...], "rate": [...]})`` evaluates a pure function of one
parameter set over a whole table and returns a labelled ``xarray.Dataset`` (parameters
as coordinates, the observables `fn` returns as variables).

**Devices.** The batch axis is split over the devices with ``jax.shard_map``; each
device runs ``vmap(fn)`` on its share. Adaptive time stepping inside `fn` (a diffrax
``while_loop``) therefore runs in lock-step only within a device: a stiff sample slows its
own device's share, never the other devices. The function is compiled once per
``(fn, parameter names, devices, chunk size)``, never per batch element or chunk.

**Multi-host (e.g. Slurm).** Call ``jax.distributed.initialize()`` first in every process;
``jax.devices()`` then lists all devices of all hosts and :func:`sweep` shards over them
(every process passes the same parameter table and receives the whole result)::

    #!/bin/bash
    #SBATCH --nodes=4 --ntasks-per-node=1 --gpus-per-task=4
    srun python my_sweep.py

    # my_sweep.py
    import jax; jax.distributed.initialize()   # reads the Slurm environment
    import activesolid_jax as asj
    ds = asj.sweep(observables, {"gamma_t1": gammas, "rate": rates})
    if jax.process_index() == 0:
        ds.to_netcdf("sweep.nc")
"""

from __future__ import annotations

import math
import sys
import time as _time
from collections.abc import Callable, Mapping

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

_CACHE: dict = {}


def parameter_table(params, product: bool):
    """The rows of a sweep: ``(names, values, shape, flat)`` with `values` the checked 1-D
    arrays of `params`, `shape` the table's (one axis per name with `product`, else one
    ``"sample"`` axis) and `flat` each name's value per row (C order)."""
    if not isinstance(params, Mapping) or not params:
        raise ValueError("`params` must be a non-empty mapping {name: 1-D array of values}")
    names = list(params)
    values = {}
    for k in names:
        try:
            v = np.asarray(params[k], dtype=float)
        except (TypeError, ValueError):
            raise TypeError(f"`params[{k!r}]` must be a 1-D array of numbers, got {params[k]!r}") from None
        if v.ndim != 1 or v.size == 0:
            raise ValueError(f"`params[{k!r}]` must be a non-empty 1-D array, got shape {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError(f"`params[{k!r}]` contains NaN or inf")
        values[k] = v
    if product:
        shape = tuple(values[k].size for k in names)
        grids = np.meshgrid(*(values[k] for k in names), indexing="ij")
        return names, values, shape, {k: m.reshape(-1) for k, m in zip(names, grids)}
    sizes = {values[k].size for k in names}
    if len(sizes) != 1:
        raise ValueError(f"with product=False all `params` arrays need one length, got "
                         f"{ {k: values[k].size for k in names} }")
    return names, values, (sizes.pop(),), values


def _compiled(fn, names, devices, inner):
    key = (fn, tuple(names), tuple(d.id for d in devices), inner)
    if key not in _CACHE:
        vf = jax.vmap(fn) if inner == "vmap" else (lambda batch: jax.lax.map(fn, batch))
        if len(devices) > 1:
            mesh = Mesh(np.asarray(devices), ("batch",))
            f = jax.jit(jax.shard_map(vf, mesh=mesh, in_specs=(P("batch"),), out_specs=P("batch"), check_vma=False))
            sharding = NamedSharding(mesh, P("batch"))
        else:
            f = jax.jit(vf)
            sharding = jax.sharding.SingleDeviceSharding(devices[0])
        _CACHE[key] = (f, sharding)
    return _CACHE[key]


def _place(x, sharding):
    return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])


def sweep(
    fn: Callable[[dict], Mapping[str, jax.Array]],
    params: Mapping[str, object],
    *,
    product: bool = True,
    devices=None,
    chunk_size: int | None = None,
    progress: bool = False,
    inner: str = "vmap",
    client=None,
    store=None,
    key: str = "",
    compilation_cache: str | None = None,
):
    """Evaluate ``fn`` over a table of parameters; returns an ``xarray.Dataset``.

    **Arguments:**

    - `fn`: a pure, jittable function of one parameter set, a dict ``{name: scalar}``,
      returning a dict ``{observable: array}`` with fixed shapes (e.g. final aspect ratio,
      max anisotropy, a boundary curve). Simulations inside use :func:`integrate`.
    - `params`: ``{name: 1-D values}``. With ``product=True`` (default) the sweep covers
      the Cartesian product and each name becomes a dimension; with ``product=False`` all
      arrays have one length and are zipped along a ``"sample"`` dimension.
    - `devices`: devices to shard over (default all of ``jax.devices()``).
    - `chunk_size`: samples per device per call (bounds memory; default the whole batch
      in one call). The last chunk is padded by repeating the last sample.
    - `progress`: one line per chunk to stderr (off by default; the command line turns it on).
    - `inner`: how each device runs its share: ``"vmap"`` (default; one batched program,
      the fast choice on accelerators) or ``"map"`` (``lax.map``, one sample after the
      other; same numbers). Vmapped disk simulations with T1s and force balance run on the
      CPU (tested): the disk solvers have no triangular (LU) solve inside a loop, which is
      what deadlocked XLA:CPU's thread pool with the former dense backend. On a single
      CPU device ``vmap`` brings little speed-up (see ``benchmarks/RESULTS.md``).

    **On a Dask cluster** (``pip install activesolid_jax[distributed]``):

    - `client`: a ``dask.distributed.Client`` (:func:`activesolid_jax.connect` makes one from
      ``"local:N"`` or a scheduler address). Each task is a chunk of `chunk_size` rows (default
      a quarter of the rows per worker), evaluated on a worker by this same jitted core.
    - `store`: the zarr store the results go to, one region per chunk; rerunning the same
      sweep on it runs only the unfinished chunks, and a store of another sweep is refused.
    - `key`: what else identifies the sweep (e.g. the hash of a config), part of the store's hash.
    - `compilation_cache`: the JAX persistent compilation cache the workers share (default the
      user's cache folder, ``~/.cache/activesolid_jax/jax``, or ``$ACTIVESOLID_JAX_CACHE``;
      never the results folder).

    A row that raises is recorded (``failed = 1``, its ``error``, outputs NaN) and the others go
    on; see ``activesolid_jax._distributed.distributed`` and docs/distributed.md.

    Output variables with extra axes get dimensions ``<name>_0, <name>_1, ...``. The
    attributes record the number of devices, chunks and seconds. Ctrl-C after the first
    chunk returns the finished chunks (the rest NaN) with ``attrs["partial"] = 1``.
    """
    if client is not None:
        from .distributed import distributed_sweep

        if devices is not None:
            raise ValueError("`devices` applies to the single-process sweep; on a cluster each worker uses its own "
                             "local devices")
        if store is None:
            raise ValueError("`client` needs `store`: the zarr store the results are written to (and resumed from)")
        from .distributed import SweepOptions

        return distributed_sweep(fn, params, client=client, store=store, local=(sweep, parameter_table),
                                 options=SweepOptions(product, chunk_size, inner, key, progress, compilation_cache))
    if store is not None:
        raise ValueError("`store` applies to a sweep on a Dask cluster: pass `client` too (activesolid_jax.connect)")
    return _single_process(fn, params, product, devices, chunk_size, progress, inner)


def _single_process(fn, params, product, devices, chunk_size, progress, inner):
    """:func:`sweep` on this process's devices: the table padded to whole chunks, each chunk
    one sharded call of the compiled core."""
    if not callable(fn):
        raise TypeError("`fn` must be callable: fn(params_dict) -> {observable: array}")
    if inner not in ("vmap", "map"):
        raise ValueError(f"`inner` must be 'vmap' or 'map', got {inner!r}")
    names, values, shape, flat = parameter_table(params, product)
    total = int(np.prod(shape))
    devices = list(jax.devices() if devices is None else devices)
    if not devices:
        raise ValueError("`devices` is empty")
    n_dev = len(devices)
    per_dev = math.ceil(total / n_dev) if chunk_size is None else int(chunk_size)
    if per_dev < 1:
        raise ValueError(f"`chunk_size` must be >= 1, got {chunk_size}")
    chunk = per_dev * n_dev
    n_chunks = math.ceil(total / chunk)
    padded = n_chunks * chunk
    dtype = jnp.result_type(float)
    flat = {k: np.concatenate([v, np.repeat(v[-1:], padded - total)]).astype(dtype) for k, v in flat.items()}
    f, sharding = _compiled(fn, names, devices, inner)
    t0 = _time.perf_counter()
    outs, interrupted = _run_chunks(f, sharding, flat, (chunk, n_chunks, total), progress)
    seconds = _time.perf_counter() - t0
    if interrupted:
        outs.append({k: np.full((padded - len(outs) * chunk,) + v.shape[1:], np.nan) for k, v in outs[0].items()})
    return _labelled(outs, (names, values, shape, product), {"n_devices": n_dev, "n_chunks": n_chunks,
                                                             "seconds": seconds, "partial": int(interrupted)})


def _run_chunks(f, sharding, flat, layout, progress):
    """The chunks of the padded table `flat` (`layout`: ``(rows per chunk, chunks, rows)``), in
    order: ``(outputs per chunk, interrupted)``. Ctrl-C after the first chunk keeps those done."""
    chunk, n_chunks, total = layout
    outs, t0 = [], _time.perf_counter()
    for c in range(n_chunks):
        try:
            batch = {k: _place(v[c * chunk:(c + 1) * chunk], sharding) for k, v in flat.items()}
            res = jax.block_until_ready(f(batch))
        except KeyboardInterrupt:
            if not outs:
                raise
            return outs, True  # keep the finished chunks; the rest is NaN
        if not isinstance(res, Mapping):
            raise TypeError(f"`fn` must return a dict of observables, got {type(res).__name__}")
        if jax.process_count() > 1:  # pragma: no cover - multi-host only
            from jax.experimental import multihost_utils

            res = multihost_utils.process_allgather(res, tiled=True)
        outs.append({k: np.asarray(v) for k, v in res.items()})
        if progress:
            print(f"  sweep chunk {c + 1}/{n_chunks} ({min((c + 1) * chunk, total)}/{total} samples, "
                  f"{_time.perf_counter() - t0:.1f} s)", file=sys.stderr, flush=True)
    return outs, False


def _labelled(outs, table, attrs):
    """The labelled ``xarray.Dataset`` of the chunks' outputs `outs`; `table` is ``(names,
    values, shape, product)`` of :func:`parameter_table`. Extra output axes get dimensions
    ``<name>_0, <name>_1, ...``."""
    import xarray as xr

    names, values, shape, product = table
    dims = tuple(names) if product else ("sample",)
    total = int(np.prod(shape))
    data = {}
    for k in outs[0]:
        arr = np.concatenate([o[k] for o in outs])[:total]
        extra = arr.shape[1:]
        data[k] = (dims + tuple(f"{k}_{i}" for i in range(len(extra))), arr.reshape(shape + extra))
    coords = {k: values[k] for k in names} if product else {k: ("sample", values[k]) for k in names}
    return xr.Dataset(data, coords=coords, attrs=attrs)


def sweep_cache_size(fn) -> int:
    """How many compiled variants :func:`sweep` holds for `fn` (one per device set / names)."""
    return sum(entry[0]._cache_size() for key, entry in _CACHE.items() if key[0] is fn)
