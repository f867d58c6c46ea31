"""What a GPU should show (issue 43): the disk map and force balance on fine grids, a batched
sweep of torus equilibria, and a large cell equilibrium, in float32 and float64, each against
the same run's CPU figure where it fits.

Run from the repository root:

    python benchmarks/gpu.py            # the sizes for the machine's default backend
    python benchmarks/gpu.py --small    # the CPU sizes anywhere (under 2 minutes on 2 cores)

On an accelerator the cases are the disk 128×256 and 256×512 (map and equilibrium), a sweep
of 64 torus 32² equilibria (one vmapped program) and 10⁵ cells; on a CPU backend (or with
``--small``) they shrink to a 32×64 map, a 16×32 equilibrium, 4 torus equilibria and 432
cells, so that the script runs in under 2 minutes on 2 cores. The cases run in one subprocess per
precision (x64 is a process-wide switch): the first (compiling) call and the median of 2 warm calls, on
the default device and, when that is not the CPU and the case is small enough, on the CPU in
the same subprocess. The float32 error is the largest difference to the float64 result over
its scale. Prints one table (Markdown).
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile

CASES = {
    "disk map": """
grid = asj.DiskGrid(*SIZE)
g = disk_metric_with_max_mu(grid, 0.3)
def run():
    return jax.block_until_ready(asj.isothermal_coordinates(grid, g).values)
""",
    "disk equilibrium": """
grid = asj.DiskGrid(*SIZE)
g = disk_metric_with_max_mu(grid, 0.3)
def run():
    return jax.block_until_ready(asj.equilibrium(grid, g, asj.Material(bulk_modulus=2.0), throw=False).pressure)
""",
    "torus sweep": """
grid = asj.PeriodicGrid(32)
g0, _ = manufactured_metric(grid, map_with_max_mu(grid, 0.3), lam_amp=0.1)
def fn(p):
    sol = asj.equilibrium(grid, g0 * (1 + p["a"]), bulk_modulus=p["B"], throw=False)
    return {"pressure": jnp.mean(sol.pressure), "w": jnp.abs(sol.w.periodic).max()}
B = jnp.linspace(1.5, 3.0, SIZE[0])
def run():
    ds = asj.sweep(fn, {"a": jnp.zeros(1), "B": B})
    return np.stack([ds["pressure"].values.ravel(), ds["w"].values.ravel()])
""",
    "cells equilibrium": """
from activesolid_jax import cells
grid = asj.PeriodicGrid(16)
g, _ = manufactured_metric(grid, map_with_max_mu(grid, 0.3), lam_amp=0.1)
tis = cells.Tissue.from_metric(grid, g, n_cells=SIZE[0])
def run():  # float32: the largest force stalls near 1e-3 of the mean tension (issue 43), so no throw
    return jax.block_until_ready(cells.equilibrium(tis, bulk_modulus=2.0, start="reference", throw=False).centroids)
""",
}

SIZES = {  # (accelerator sizes, CPU sizes); the CPU comparison runs where its size is in the second list
    "disk map": ([(128, 256), (256, 512)], [(32, 64)]),
    "disk equilibrium": ([(128, 256), (256, 512)], [(16, 32)]),
    "torus sweep": ([(64,)], [(4,)]),
    "cells equilibrium": ([(100_000,)], [(432,)]),
}

PRELUDE = """
import json, statistics, sys, time, warnings
import jax
jax.config.update("jax_enable_x64", {x64})
import jax.numpy as jnp
import numpy as np
sys.path.insert(0, {tests!r})
import activesolid_jax as asj
from helpers import disk_metric_with_max_mu, manufactured_metric, map_with_max_mu
warnings.simplefilter("ignore")
JOBS = {jobs!r}
CASES = {cases!r}
"""

RUNNER = """
def timed(run, device):
    with jax.default_device(device):
        t = time.perf_counter()
        out = run()
        first = time.perf_counter() - t
        warm = []
        for _ in range(2):
            t = time.perf_counter()
            out = run()
            warm.append(time.perf_counter() - t)
    return out, first, statistics.median(warm)

for k, (case, size, cpu_too, path) in enumerate(JOBS):
    ns = dict(globals(), SIZE=tuple(size))
    exec(CASES[case], ns)
    out, first, warm = timed(ns["run"], jax.devices()[0])
    res = {"device": jax.devices()[0].platform, "first": first, "warm": warm}
    if cpu_too and jax.devices()[0].platform != "cpu":
        _, res["cpu_first"], res["cpu_warm"] = timed(ns["run"], jax.devices("cpu")[0])
    np.save(path, np.asarray(out))
    print("RESULT", k, json.dumps(res), flush=True)
"""


def measure(jobs, x64):
    """Run `jobs` ``[(case, size, cpu_too, output path)]`` in one subprocess in the precision
    `x64` (one import for all the cases); their results in order."""
    here = os.path.dirname(os.path.abspath(__file__))
    code = PRELUDE.format(x64=x64, tests=os.path.join(here, "..", "tests"), jobs=jobs, cases=CASES) + RUNNER
    env = dict(os.environ)
    env.pop("JAX_ENABLE_X64", None)
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    out = {}
    for line in p.stdout.splitlines():
        if line.startswith("RESULT "):
            _, k, rest = line.split(" ", 2)
            out[int(k)] = json.loads(rest)
    if len(out) != len(jobs):
        failed = jobs[len(out)]
        raise SystemExit(f"{failed[0]} {failed[1]} (x64={x64}) failed:\n{p.stderr[-3000:]}")
    return [out[k] for k in range(len(jobs))]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--small", action="store_true", help="the CPU sizes on any backend")
    ap.add_argument("--case", action="append", default=None, help="run only this case (repeatable)")
    a = ap.parse_args()
    import jax

    accel = jax.devices()[0].platform != "cpu" and not a.small
    import numpy as np

    print(f"backend: {jax.devices()[0].platform} ({jax.devices()[0].device_kind}); "
          f"{'accelerator' if accel else 'CPU'} sizes\n")
    print("| case | size | dtype | device first [s] | device warm [s] | CPU warm [s] | CPU / device | "
          "float32 error |")
    print("|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        todo = [(case, size) for case in (a.case or CASES) for size in SIZES[case][0 if accel else 1]]
        results = {}
        for x64 in (True, False):
            jobs = [(case, list(size), accel and size in SIZES[case][1], os.path.join(tmp, f"{k}-{x64}.npy"))
                    for k, (case, size) in enumerate(todo)]
            results[x64] = measure(jobs, x64)
        for k, (case, size) in enumerate(todo):
            ref, f32 = (np.load(os.path.join(tmp, f"{k}-{x64}.npy")) for x64 in (True, False))
            err = float(np.max(np.abs(f32 - ref)) / max(float(np.max(np.abs(ref))), 1e-300))
            for x64 in (True, False):
                r = results[x64][k]
                cpu = r.get("cpu_warm")
                cpu_s = "" if cpu is None else f"{cpu:.4f}"
                ratio = "" if cpu is None else f"{cpu / r['warm']:.1f}"
                err_s = "" if x64 else f"{err:.1e}"
                dtype = "float64" if x64 else "float32"
                print(f"| {case} | {'×'.join(map(str, size))} | {dtype} | {r['first']:.2f} | {r['warm']:.4f} | "
                      f"{cpu_s} | {ratio} | {err_s} |", flush=True)


if __name__ == "__main__":
    main()
