"""Same-run cost against a baseline commit: the robust-solve changes (issue 12) and the
domain-interface refactor (issue 13) on cases that converged before them.

Measures, for this checkout and for a baseline commit checked out in another directory, in
the same run and on the same machine, the warm time of:

- ``equilibrium`` on the torus, 64², the curved metric of ``bench_equilibrium.py``
  (max|μ| 0.4, ``log λ`` 0.15), eager;
- its gradient (``jax.grad`` of a linear functional of ``w`` through the implicit adjoint),
  jitted;
- ``equilibrium`` on the free disk, 32×64, ``disk_metric_with_max_mu(0.3)``, eager;
- ``isothermal_coordinates`` on that disk, eager;
- ``simulate`` of the convergent-extension drive on a 16×32 disk with force balance and T1s
  (two saved times, ``t = 0.5``).

Also the disk gradient, the disk linear theory and the statics of 1152 cells on the torus.
Each case runs in a fresh subprocess per tree: the first call (compile included) is timed,
then the median of `--repeat` warm calls. The baseline and the current tree alternate case by
case so that machine drift hits both. Prints the table with the ratio current / baseline.

Run (the baseline is the commit before the robust-solve work, 2550fb4, or the one before
the domain interface, b34a9bd):

    git worktree add ../base b34a9bd
    python benchmarks/bench_cost.py --baseline ../base

`--cpu-time` times each call by the process's CPU time (all threads) instead of the wall
clock: on a shared machine the wall clock of the same tree varies by 1.5× between rounds,
while the CPU time counts the work done.
"""

import argparse
import json
import os
import subprocess
import sys

CASES = {
    "torus 64² equilibrium": """
grid = asj.PeriodicGrid(64)
g, _ = manufactured_metric(grid, map_with_max_mu(grid, 0.4), lam_amp=0.15)
def run():
    jax.block_until_ready(asj.equilibrium(grid, g, bulk_modulus=2.0).w.periodic)
""",
    "torus 64² gradient": """
grid = asj.PeriodicGrid(64)
g, _ = manufactured_metric(grid, map_with_max_mu(grid, 0.4), lam_amp=0.15)
X = grid.xi.real
f = jax.jit(jax.grad(lambda B: jnp.sum(jnp.sin(X) * asj.equilibrium(grid, g, bulk_modulus=B).w.values.real)))
def run():
    jax.block_until_ready(f(2.0))
""",
    "torus 128² isothermal map": """
grid = asj.PeriodicGrid(128)
g, _ = manufactured_metric(grid, map_with_max_mu(grid, 0.6), lam_amp=0.15)
def run():
    jax.block_until_ready(asj.isothermal_coordinates(grid, g).values)
""",
    "torus 32² simulate (T1s, no force balance)": """
grid = asj.PeriodicGrid(32)
g0 = jnp.broadcast_to(jnp.eye(2), grid.shape + (2, 2))
X = grid.xi.real
m = 0.5 * jnp.cos(X)[..., None, None] * jnp.diag(jnp.array([1.0, -1.0]))
model = asj.ActiveSolid(m=m, gamma_t1=1.0)
def run():
    tr = asj.simulate(grid, g0, model=model, ts=[0.0, 0.25, 0.5], progress=False)
    jax.block_until_ready(tr.w)
""",
    "disk 32×64 equilibrium": """
grid = asj.DiskGrid(32, 64)
g = disk_metric_with_max_mu(grid, 0.3)
def run():
    jax.block_until_ready(asj.equilibrium(grid, g, bulk_modulus=2.0).w.values)
""",
    "disk 32×64 isothermal map": """
grid = asj.DiskGrid(32, 64)
g = disk_metric_with_max_mu(grid, 0.3)
def run():
    jax.block_until_ready(asj.isothermal_coordinates(grid, g).values)
""",
    "disk 16×32 simulate (force balance, T1s)": """
grid = asj.DiskGrid(16, 32)
g0 = jnp.broadcast_to(jnp.eye(2), grid.shape + (2, 2))
band = jnp.exp(-(grid.xi.imag / 0.4) ** 2)
m = 0.5 * band[..., None, None] * jnp.diag(jnp.array([1.0, -1.0]))
model = asj.ActiveSolid(m=m, gamma_t1=1.0, mechanics=True)
def run():
    tr = asj.simulate(grid, g0, model=model, ts=[0.0, 0.25, 0.5], progress=False)
    jax.block_until_ready(tr.w)
""",
    "disk 32×64 gradient": """
grid = asj.DiskGrid(32, 64)
g = disk_metric_with_max_mu(grid, 0.3)
X = grid.xi.real
f = jax.jit(jax.grad(lambda B: jnp.sum(X * asj.equilibrium(grid, g, bulk_modulus=B, throw=False).w.values.real)))
def run():
    jax.block_until_ready(f(2.0))
""",
    "disk 32×64 linear equilibrium": """
grid = asj.DiskGrid(32, 64)
X, Y = grid.xi.real, grid.xi.imag
def run():
    jax.block_until_ready(asj.linear_equilibrium(grid, 0.05 * X * Y, 0.02 * Y, 2.0).displacement)
""",
    "cells 1152 statics (torus)": """
from activesolid_jax import cells
grid = asj.PeriodicGrid(16)
g, _ = manufactured_metric(grid, map_with_max_mu(grid, 0.3), lam_amp=0.1)
tis = cells.Tissue.from_metric(grid, g, n_cells=1152)
def run():
    jax.block_until_ready(cells.equilibrium(tis, bulk_modulus=2.0).centroids)
""",
}

PRELUDE = """
import json, statistics, sys, time, warnings
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
sys.path.insert(0, {tests!r})
import activesolid_jax as asj
from helpers import disk_metric_with_max_mu, manufactured_metric, map_with_max_mu
warnings.simplefilter("ignore")
"""

TAIL = """
t = time.{clock}()
run()
first = time.{clock}() - t
ts = []
for _ in range({repeat}):
    t = time.{clock}()
    run()
    ts.append(time.{clock}() - t)
print("RESULT", json.dumps([first, statistics.median(ts)]))
"""


def measure(tree, case, repeat, clock="perf_counter"):
    code = PRELUDE.format(tests=os.path.join(tree, "tests")) + CASES[case] + TAIL.format(repeat=repeat, clock=clock)
    env = dict(os.environ, PYTHONPATH=tree)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, cwd=tree)
    for line in out.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[7:])
    raise RuntimeError(f"{case} in {tree} failed:\n{out.stderr[-2000:]}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--baseline", required=True, help="a checkout of the baseline commit")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--case", action="append", default=None, help="run only this case (repeatable)")
    ap.add_argument("--rounds", type=int, default=1, help="fresh subprocesses per tree and case, alternating; "
                    "the fastest round is reported (machine drift and other load hit a round, not a tree)")
    ap.add_argument("--cpu-time", action="store_true", help="time by the process's CPU time (all its threads) "
                    "instead of the wall clock: the work done, insensitive to what else the machine runs")
    a = ap.parse_args()
    clock = "process_time" if a.cpu_time else "perf_counter"
    here = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))
    unit = "CPU s" if a.cpu_time else "s"
    print(f"| case | baseline first call [{unit}] | current first call [{unit}] | ratio | baseline warm [{unit}] | "
          f"current warm [{unit}] | current / baseline |")
    print("|---|---|---|---|---|---|---|")
    for case in a.case or CASES:
        if case not in CASES:
            raise SystemExit(f"unknown case {case!r}; cases: {', '.join(CASES)}")
        runs = {"base": [], "cur": []}
        for _ in range(a.rounds):
            runs["base"].append(measure(os.path.abspath(a.baseline), case, a.repeat, clock))
            runs["cur"].append(measure(here, case, a.repeat, clock))
        base = [min(r[0] for r in runs["base"]), min(r[1] for r in runs["base"])]
        cur = [min(r[0] for r in runs["cur"]), min(r[1] for r in runs["cur"])]
        print(f"| {case} | {base[0]:.2f} | {cur[0]:.2f} | {cur[0] / base[0]:.2f} | {base[1]:.3f} | {cur[1]:.3f} | "
              f"{cur[1] / base[1]:.2f} |", flush=True)


if __name__ == "__main__":
    main()
