"""`activesolid infer` end to end, as a user runs it: wall time cold (an empty compilation
cache) and warm (the cache of the cold run), the time to the first progress line, the error
of the recovered coefficients, and, as the same-run baseline, the cost of one warm evaluation
of the loss (the forward model at the fitted coefficients, compiled beforehand).

Cases: ``example`` (the shipped ``infer_disk_tracks.toml``: 80 tracks x 12 frames, 10x20 disk,
T1s and force balance) and ``twin`` (``make_twin_tracks.py``: 500 tracks x 31 frames made on a
32x64 disk with T1s and force balance, fitted on 16x32). ``--eigen-threads`` runs with XLA's
multi-threaded Eigen back on (``ACTIVESOLID_JAX_EIGEN_THREADS=1``), for the cost of the
deadlock guard (``activesolid_jax._xla``).

Run from the repository root: ``python benchmarks/bench_field_inference.py --case example``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))


def run_cli(cfg, out, cache, env_extra):
    env = {**os.environ, "ACTIVESOLID_JAX_CACHE": cache, **env_extra}
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "activesolid_jax.cli", "infer", cfg, "--out", out, "--force"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    first, lines = None, []
    for line in proc.stdout:
        if first is None:
            first = time.perf_counter() - t0
        lines.append(line)
    proc.wait()
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit("".join(lines))
    return wall, first, json.load(open(os.path.join(out, "summary.json")))


def loss_cost(cfg_path, summary):
    """Seconds of one warm evaluation of the loss at the fitted coefficients (same run)."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import equinox as eqx
    import jax.numpy as jnp

    import activesolid_jax as asj
    from activesolid_jax.cli._infer_steps import load_data
    from activesolid_jax._results.config import load_config
    from activesolid_jax._core.domain import domain_of

    cfg = load_config(cfg_path, "infer")
    g = cfg["grid"]
    grid = asj.DiskGrid(g["n_r"], g["n_theta"])
    prep = load_data(cfg, cfg_path, grid)
    b, m, f = cfg["basis"], cfg["model"], cfg["fit"]
    basis = domain_of(grid).rate_basis(grid, b["max_order"], n_time=b["n_time"],
                                       t_span=(0.0, float(prep.data.times[-1])), components=("shear",))
    inf = asj.TrackInference(grid, basis, prep.data, gamma_t1=m["gamma_t1"], mechanics=m["mechanics"],
                             rtol=f["rtol"], atol=f["atol"], g0=None if prep.shape is None else prep.shape.g0)
    loss = eqx.filter_jit(lambda s, p: s.loss(p))
    p = jnp.asarray(summary["coefficients"])
    loss(inf, p).block_until_ready()
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        loss(inf, p).block_until_ready()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", choices=("example", "twin"), default="example")
    ap.add_argument("--eigen-threads", action="store_true")
    a = ap.parse_args()
    env = {"ACTIVESOLID_JAX_EIGEN_THREADS": "1"} if a.eigen_threads else {}
    work = tempfile.mkdtemp(prefix="bench_infer_")
    if a.case == "example":
        from activesolid_jax._results.config import example_dir

        cfg = os.path.join(example_dir(), "infer_disk_tracks.toml")
        truth = json.load(open(os.path.join(example_dir(), "tracks_disk_example_truth.json")))
    else:
        sys.path.insert(0, HERE)
        from make_twin_tracks import make_twin

        cfg = make_twin(os.path.join(work, "twin"))
        truth = json.load(open(os.path.join(work, "twin", "truth.json")))
    cache = os.path.join(work, "cache")
    cold, first, s = run_cli(cfg, os.path.join(work, "cold"), cache, env)
    warm, first_w, s_w = run_cli(cfg, os.path.join(work, "warm"), cache, env)
    c, ct = np.asarray(s["coefficients"]), np.asarray(truth["coefficients"])
    err = float(np.linalg.norm(c - ct) / np.linalg.norm(ct))
    z = float(np.max(np.abs((c - ct) / np.asarray(s["coefficient_std"]))))
    same = float(np.max(np.abs(np.asarray(s_w["coefficients"]) - c)))
    per_loss = loss_cost(cfg, s)
    print(f"case {a.case} ({'Eigen threads on' if a.eigen_threads else 'default: --xla_cpu_multi_thread_eigen=false'}):"
          f" {s['tracks']} tracks x {s['frames']} frames")
    print(f"  cold {cold:.1f} s (first line after {first:.1f} s), warm cache {warm:.1f} s (first line {first_w:.1f} s)")
    print(f"  {s['iterations']} LM iterations in {s['stages']} stages; stopped: {s['stopped']}")
    print(f"  coefficient error {100 * err:.2f}% of |c*|, max |c - c*|/std = {z:.2f}; warm-cold difference {same:.1e}")
    print(f"  one warm loss evaluation {per_loss:.3f} s: cold fit = {cold / per_loss:.0f} x, warm = "
          f"{warm / per_loss:.0f} x")


if __name__ == "__main__":
    main()
