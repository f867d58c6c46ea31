"""XLA:CPU settings the package needs before JAX's CPU backend starts.

**The thread-pool deadlock.** On the CPU, XLA runs an FFT (``FftThunk``) on a worker of its
intra-op Eigen thread pool and hands that same pool to the FFT library (ducc0), which fans the
transform out into it and waits for the sub-tasks. When every worker runs such an FFT at once
(batched spectral transforms under ``vmap``, and a small pool: two workers on a 2-core
machine), every worker waits for a free worker and the process hangs with all its threads
parked, using no CPU. The package's solvers are spectral and vmapped (e.g. the inference's
per-track label fits), and a held-back ``activesolid infer`` run hung this way for 40
minutes. The flag ``--xla_cpu_multi_thread_eigen=false`` runs those operations on the calling
thread and avoids it (the same diagnosis and fix: PyAutoFit issues 1528 and 1530).

:func:`configure` adds the flag to ``XLA_FLAGS`` when the package is imported, unless the
user's ``XLA_FLAGS`` already says ``--xla_cpu_multi_thread_eigen=...`` or the environment
variable ``ACTIVESOLID_JAX_EIGEN_THREADS=1`` opts out. It has no effect if JAX's CPU backend
was started before the package was imported (set the flag yourself then). Its cost on the
2-core CPU is in benchmarks/RESULTS.md.

**The persistent compile cache.** :func:`compile_cache_dir` is the folder where the command
line and the workers of a Dask sweep keep their compiled programs: the user's cache folder
(``$XDG_CACHE_HOME/activesolid_jax/jax``, default ``~/.cache/activesolid_jax/jax``), or the
folder that ``ACTIVESOLID_JAX_CACHE`` names (empty: no cache). Never the results folder.
"""

from __future__ import annotations

import os

FLAG = "--xla_cpu_multi_thread_eigen=false"


def configure() -> bool:
    """Add :data:`FLAG` to ``XLA_FLAGS`` (module docs); True if it is in effect."""
    if os.environ.get("ACTIVESOLID_JAX_EIGEN_THREADS", "") == "1":
        return False
    flags = os.environ.get("XLA_FLAGS", "")
    if "--xla_cpu_multi_thread_eigen" in flags:
        return FLAG in flags
    os.environ["XLA_FLAGS"] = (flags + " " + FLAG).strip()
    return True


def compile_cache_dir() -> str | None:
    """The persistent compile cache's folder (module docs), or None when switched off."""
    default = os.path.join(os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"),
                           "activesolid_jax", "jax")
    return os.environ.get("ACTIVESOLID_JAX_CACHE", default) or None
