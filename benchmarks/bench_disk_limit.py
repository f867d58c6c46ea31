"""The disk map at the limit (issue 43 item 2): cost, error, iterations and compiled constants
from 32×64 to 256×512, float64 and float32.

For each grid, the manufactured natural-BC problem of ``tests/test_disk_beltrami.py``:

- ``error``: max |z − z_exact| after the rigid gauge (float64); ``f32 err``: the same for the
  float32 map, over max |z|;
- ``first [s]``: the first (compiling) call; ``warm [s]``: the best of 3 warm calls;
- ``/ FFT``: the warm time over one complex 2-D FFT of the grid's shape measured in the same
  run (the baseline);
- ``cycles``: GMRES cycles (of 10 Krylov vectors) of the ``Δ_g`` solve (``num_steps``);
- ``largest constant``: the largest array constant in the lowered program, in MB.

Run: ``python benchmarks/bench_disk_limit.py`` (``--grids 32x64,64x128`` to choose the grids,
``--no-f32`` to skip the float32 column). ``--equilibrium`` times the free equilibrium of the
spherical cap (R = 1.5, the density gradient of ``bench_disk.py``, B = 2) instead: Newton steps,
the reported residual and integrated residual (``DiskEquilibriumSolution.integrated_residual``), the first and warm calls of a jitted loss on ``w``, with ``--grad``
``jax.grad`` of it over the forward call, and the float32 residual and relative mean-pressure
error against float64. Each precision runs in its own subprocess
(x64 is a process-wide switch). Prints a Markdown table and the cost growth ``N^a`` between
the second and the last grid.
"""

import argparse
import json
import os
import subprocess
import sys

CHILD = r"""
import json, sys, time, warnings
import jax
jax.config.update("jax_enable_x64", X64)
import jax.numpy as jnp
import numpy as np
sys.path.insert(0, TESTS)
import activesolid_jax as asj
from test_disk_beltrami import _manufactured
from helpers import largest_constant_bytes
warnings.simplefilter("ignore")


def best(f, k=3):
    ts = []
    for _ in range(k):
        t = time.perf_counter()
        jax.block_until_ready(f())
        ts.append(time.perf_counter() - t)
    return min(ts)


def largest_constant_mb(lowered):
    return largest_constant_bytes(lowered) / 1e6


def equilibrium_rows():
    from test_disk_equilibrium import cap_metric, density_field
    rows = []
    for nr, nt in GRIDS:
        grid = asj.DiskGrid(nr, nt)
        dt = jnp.float64 if X64 else jnp.float32
        gc, rho = cap_metric(grid).astype(dt), density_field(grid).astype(dt)
        X = grid.xi.real.astype(dt)

        def sol_of(g):
            return asj.equilibrium(grid, g, density=rho, bulk_modulus=2.0, throw=False)

        def loss(g):
            return jnp.sum(X * sol_of(g).w.values.real)

        fwd = jax.jit(loss)
        t0 = time.perf_counter()
        jax.block_until_ready(fwd(gc))
        first = time.perf_counter() - t0
        warm = best(lambda: fwd(gc))
        sol = sol_of(gc)
        row = dict(grid=[nr, nt], first=first, warm=warm, steps=int(sol.num_steps), residual=float(sol.residual),
                   integrated=float(sol.integrated_residual),
                   converged=bool(sol.converged), pressure=float(jnp.mean(sol.pressure)),
                   const=largest_constant_mb(fwd.lower(gc)))
        if GRAD:
            grad = jax.jit(jax.grad(loss))
            t0 = time.perf_counter()
            jax.block_until_ready(grad(gc))
            row["grad_first"] = time.perf_counter() - t0
            row["grad"] = best(lambda: grad(gc))
        rows.append(row)
        print(json.dumps(row), file=sys.stderr, flush=True)
    return rows


if PART == "equilibrium":
    print("RESULT" + json.dumps(equilibrium_rows()))
    sys.exit(0)
out = []
for nr, nt in GRIDS:
    grid = asj.DiskGrid(nr, nt)
    zt, g = _manufactured(grid)
    dt = jnp.float64 if X64 else jnp.float32
    g = g.astype(dt)
    run = jax.jit(lambda g: asj.isothermal_coordinates(grid, g, throw=False))
    t0 = time.perf_counter()
    sol = jax.block_until_ready(run(g))
    first = time.perf_counter() - t0
    warm = best(lambda: run(g).values)
    x = jnp.asarray(np.random.default_rng(0).standard_normal(grid.shape) + 0j, dtype=jnp.result_type(dt, 1j))
    fft = jax.jit(jnp.fft.fft2)
    jax.block_until_ready(fft(x))
    t_fft = best(lambda: fft(x), 20)
    o = jnp.zeros(1, complex)
    z0, dz0 = grid.interpolate(zt.values, o)[0], grid.interpolate(zt.wirtinger()[0], o)[0]
    ref = (zt.values - z0) * jnp.exp(-1j * jnp.angle(dz0))
    err = float(jnp.max(jnp.abs(sol.values - ref)))
    const = largest_constant_mb(run.lower(g))
    out.append(dict(grid=[nr, nt], err=err, first=first, warm=warm, fft=t_fft, cycles=int(sol.num_steps),
                    converged=bool(sol.converged), const=const, zmax=float(jnp.max(jnp.abs(sol.values)))))
    print(json.dumps(out[-1]), file=sys.stderr, flush=True)
print("RESULT" + json.dumps(out))
"""


def child(grids, x64, part="map", grad=False):
    here = os.path.dirname(os.path.abspath(__file__))
    src = (CHILD.replace("X64", repr(x64)).replace("TESTS", repr(os.path.join(here, "..", "tests")))
           .replace("GRIDS", repr(grids)).replace("PART", repr(part)).replace("GRAD", repr(grad)))
    p = subprocess.run([sys.executable, "-c", src], capture_output=True, text=True)
    if p.returncode:
        sys.exit(p.stderr)
    line = [ln for ln in p.stdout.splitlines() if ln.startswith("RESULT")][-1]
    return json.loads(line[6:])


def main():
    import numpy as np

    ap = argparse.ArgumentParser()
    ap.add_argument("--grids", default="32x64,64x128,128x256,256x512")
    ap.add_argument("--no-f32", action="store_true")
    ap.add_argument("--equilibrium", action="store_true", help="the free equilibrium instead of the map")
    ap.add_argument("--grad", action="store_true", help="with --equilibrium: also time jax.grad of a loss on w")
    args = ap.parse_args()
    grids = [tuple(int(v) for v in s.split("x")) for s in args.grids.split(",")]
    if args.equilibrium:
        return equilibrium_table(grids, args)
    r64 = child(grids, True)
    r32 = None if args.no_f32 else child(grids, False)
    print("| grid | N | error | converged | first [s] | warm [s] | FFT [ms] | warm / FFT | cycles | largest constant [MB] "
          "| f32 warm [s] | f32 err |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for i, r in enumerate(r64):
        nr, nt = r["grid"]
        f32 = ""
        if r32 is not None:
            s = r32[i]
            f32 = f" {s['warm']:.4f} | {s['err'] / s['zmax']:.1e} ({s['cycles']} cycles{'' if s['converged'] else ', not converged'})"
        else:
            f32 = " | "
        print(f"| {nr}x{nt} | {nr * nt} | {r['err']:.1e} | {r['converged']} | {r['first']:.1f} | {r['warm']:.4f} | "
              f"{r['fft'] * 1e3:.3f} | {r['warm'] / r['fft']:.0f} | {r['cycles']} | {r['const']:.2f} |{f32} |")
    if len(r64) >= 3:
        a, b = r64[1], r64[-1]
        na, nb = np.prod(a["grid"]), np.prod(b["grid"])
        print(f"\ncost growth from {a['grid'][0]}x{a['grid'][1]} to {b['grid'][0]}x{b['grid'][1]}: "
              f"N^{np.log(b['warm'] / a['warm']) / np.log(nb / na):.2f} (float64)")


def equilibrium_table(grids, args):
    import numpy as np

    r64 = child(grids, True, "equilibrium", args.grad)
    r32 = None if args.no_f32 else child(grids, False, "equilibrium")
    print("| grid | N | Newton steps | residual | integrated residual | converged | first [s] | warm [s] | grad / forward "
          "| grad first [s] | largest constant [MB] | f32 residual | f32 integrated | f32 pressure error |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for i, r in enumerate(r64):
        nr, nt = r["grid"]
        g = f"{r['grad'] / r['warm']:.2f} | {r['grad_first']:.1f}" if "grad" in r else " | "
        f32 = " |  | "
        if r32 is not None:
            s = r32[i]
            f32 = (f"{s['residual']:.1e}{'' if s['converged'] else ' (not converged)'} | {s['integrated']:.1e} | "
                   f"{abs(s['pressure'] - r['pressure']) / abs(r['pressure']):.1e}")
        print(f"| {nr}x{nt} | {nr * nt} | {r['steps']} | {r['residual']:.1e} | {r['integrated']:.1e} | {r['converged']} | "
              f"{r['first']:.1f} | "
              f"{r['warm']:.3f} | {g} | {r['const']:.2f} | {f32} |")
    if len(r64) >= 3:
        a, b = r64[1], r64[-1]
        na, nb = np.prod(a["grid"]), np.prod(b["grid"])
        print(f"\ncost growth from {a['grid'][0]}x{a['grid'][1]} to {b['grid'][0]}x{b['grid'][1]}: "
              f"N^{np.log(b['warm'] / a['warm']) / np.log(nb / na):.2f} (float64)")


if __name__ == "__main__":
    main()
