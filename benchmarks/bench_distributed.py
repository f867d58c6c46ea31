"""A sweep on a 2-worker Dask LocalCluster against the single-process sweep (issue 26).

Measures, in one run on this machine:

- **throughput**: one table of `--rows` rows (the T1 convergent-extension observables of the
  torus, ``PeriodicGrid(--n)``, integrated to ``t = 1``) by the single-process
  ``sweep(..., chunk_size=k)`` and by ``sweep(..., client=, store=, chunk_size=k)`` on a
  ``LocalCluster`` of 2 worker processes with one thread each, for each chunk size `k` of
  `--chunks`; the ratio cluster / single. Both are timed warm: the single process after one
  call that compiles, the cluster after one sweep that compiles on each worker (later sweeps
  send a new copy of the function, which the workers' persistent compilation cache serves);
- **the per-chunk overhead**: a sweep of a trivial function (``a·b``) in `--rows` one-row
  chunks, wall time per chunk (scheduling, the zarr region and the chunk mark);
- **the break-even chunk size**: the smallest `k` at which the cluster is faster.

Run (one XLA thread per process, so that the single process and each worker use one core):

    XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1" \\
        python benchmarks/bench_distributed.py --rows 32 --chunks 1,2,4,8,16
"""

import argparse
import os
import shutil
import sys
import tempfile
import time
import warnings

import jax

jax.config.update("jax_enable_x64", True)
import cloudpickle  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import activesolid_jax as asj  # noqa: E402

cloudpickle.register_pickle_by_value(sys.modules[__name__])
N = 16


def observables(p):
    grid = asj.PeriodicGrid(N)
    eye = jnp.broadcast_to(jnp.eye(2), grid.shape + (2, 2))
    model = asj.ActiveSolid(m=jnp.diag(jnp.stack([p["rate"], -p["rate"]])), gamma_t1=p["gamma_t1"], mechanics=False)
    g, a = asj.integrate(grid, eye, eye, model=model, ts=jnp.array([0.0, 1.0]), rtol=1e-9, atol=1e-11)
    f = asj.derive_fields(grid, model, 1.0, g[-1], a[-1])
    return {"aspect_ratio": jnp.abs(f.boundary[0]) / jnp.abs(f.boundary[1])}


def trivial(p):
    return {"y": p["rate"] * p["gamma_t1"]}


def table(rows):
    return {"rate": np.linspace(0.1, 0.6, rows), "gamma_t1": np.linspace(0.5, 4.0, rows)}


def main():
    global N
    ap = argparse.ArgumentParser()
    ap.add_argument("--rows", type=int, default=32)
    ap.add_argument("--n", type=int, default=16)
    ap.add_argument("--chunks", default="1,2,4,8,16")
    a = ap.parse_args()
    N = a.n
    params = table(a.rows)
    chunks = [int(x) for x in a.chunks.split(",")]
    tmp = tempfile.mkdtemp()
    cache = os.path.join(tmp, "jax_cache")
    client = asj.connect("local:2")
    rows = []
    print(f"{a.rows} rows, PeriodicGrid({N}) T1 runs to t = 1; warm wall times [s]")
    print("| rows per chunk | chunks | single process | cluster, first sweep (compiles) | cluster | cluster / single "
          "| bitwise equal |")
    print("|---|---|---|---|---|---|---|")
    try:
        for k in chunks:
            asj.sweep(observables, params, product=False, chunk_size=k)  # compiles the k-row program
            t = time.perf_counter()
            single = asj.sweep(observables, params, product=False, chunk_size=k)
            t_single = time.perf_counter() - t
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                t = time.perf_counter()
                asj.sweep(observables, params, product=False, chunk_size=k, client=client,
                          store=os.path.join(tmp, f"w{k}.zarr"), progress=False, compilation_cache=cache)
                t_first = time.perf_counter() - t
                t = time.perf_counter()
                ds = asj.sweep(observables, params, product=False, chunk_size=k, client=client,
                               store=os.path.join(tmp, f"c{k}.zarr"), progress=False, compilation_cache=cache)
                t_cluster = time.perf_counter() - t
            same = bool(np.array_equal(ds["aspect_ratio"].values, single["aspect_ratio"].values))
            rows.append((k, t_single, t_first, t_cluster, same))
            print(f"| {k} | {-(-a.rows // k)} | {t_single:.2f} | {t_first:.2f} | {t_cluster:.2f} | "
                  f"{t_cluster / t_single:.2f} | {same} |", flush=True)
        t = time.perf_counter()
        asj.sweep(trivial, params, product=False, chunk_size=1, client=client, store=os.path.join(tmp, "t0.zarr"),
                  progress=False)
        t = time.perf_counter()
        asj.sweep(trivial, params, product=False, chunk_size=1, client=client, store=os.path.join(tmp, "t1.zarr"),
                  progress=False)
        t_triv = time.perf_counter() - t
        t = time.perf_counter()
        asj.sweep(trivial, params, product=False, chunk_size=1)
        t_triv_single = time.perf_counter() - t
    finally:
        cluster = client.cluster
        client.close()
        cluster.close()
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"per-chunk overhead (trivial fn, {a.rows} one-row chunks on 2 workers): "
          f"{1e3 * t_triv / a.rows:.0f} ms per chunk (single process, same table: {1e3 * t_triv_single / a.rows:.1f} "
          f"ms per row)")
    faster = [k for k, ts, _, tc, _ in rows if tc < ts]
    print(f"break-even chunk size: {min(faster) if faster else 'none of ' + a.chunks} rows "
          f"(the smallest chunk at which the 2-worker cluster beats the single process)")


if __name__ == "__main__":
    main()
