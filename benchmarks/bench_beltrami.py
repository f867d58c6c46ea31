"""Beltrami solver: error and time against n and max|μ|, in FFT-equivalents; gradient cost.

Run: python benchmarks/bench_beltrami.py
"""

import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)
import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
import activesolid_jax as asj  # noqa: E402
from helpers import manufactured_metric, map_with_max_mu  # noqa: E402


def timeit(f, *args, reps=5):
    jax.block_until_ready(f(*args))
    best = float("inf")
    for _ in range(reps):
        t = time.perf_counter()
        jax.block_until_ready(f(*args))
        best = min(best, time.perf_counter() - t)
    return best


def median_time(f, *args, reps=10):
    jax.block_until_ready(f(*args))
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        jax.block_until_ready(f(*args))
        ts.append(time.perf_counter() - t)
    return sorted(ts)[reps // 2]


def interleaved_medians(calls, reps=15):
    """Median times of several calls measured alternately, so machine drift hits all alike."""
    for f, a in calls:
        jax.block_until_ready(f(a))
    ts = [[] for _ in calls]
    for _ in range(reps):
        for i, (f, a) in enumerate(calls):
            t = time.perf_counter()
            jax.block_until_ready(f(a))
            ts[i].append(time.perf_counter() - t)
    return [sorted(t)[reps // 2] for t in ts]


def main():
    print("| n | max|μ| | solver | steps | error | time [ms] | FFT pair [ms] | FFT-equivalents |")
    print("|---|---|---|---|---|---|---|---|")
    for n in (64, 128, 256, 512):
        grid = asj.PeriodicGrid(n)
        x = jnp.ones(grid.shape, complex)
        fft = jax.jit(lambda v: jnp.fft.ifft2(jnp.fft.fft2(v)))
        t_fft = timeit(fft, x, reps=20)
        for target in (0.3, 0.6, 0.9):
            zt = map_with_max_mu(grid, target)
            g, _ = manufactured_metric(grid, zt)
            for solver in (asj.Neumann(), asj.GMRES()):
                solve = eqx.filter_jit(lambda g: asj.isothermal_coordinates(grid, g, options=asj.TorusOptions(solver=solver)))
                sol = solve(g)
                err = float(jnp.max(jnp.abs(sol.values - zt.values)))
                t = timeit(solve, g)
                print(f"| {n} | {target} | {type(solver).__name__} | {int(sol.num_steps)} | {err:.1e} | "
                      f"{t * 1e3:.2f} | {t_fft * 1e3:.3f} | {t / t_fft:.1f} |", flush=True)
    # gradient cost at n = 256, max|μ| = 0.6
    grid = asj.PeriodicGrid(256)
    zt = map_with_max_mu(grid, 0.6)
    g, _ = manufactured_metric(grid, zt)
    wgt = jnp.cos(grid.xi.real)

    def loss(g):
        return jnp.sum(wgt * jnp.abs(asj.isothermal_coordinates(grid, g).map.periodic) ** 2)

    fwd = jax.jit(loss)
    grad = jax.jit(jax.grad(loss))
    _, pullback = jax.vjp(loss, g)
    pull = jax.jit(lambda c: pullback(c))
    tf, tg, tp = interleaved_medians([(fwd, g), (grad, g), (pull, jnp.asarray(1.0))])
    print(f"\ngradient at n=256, max|μ|=0.6 (interleaved medians of 15): forward {tf * 1e3:.1f} ms; "
          f"VJP pullback alone {tp * 1e3:.1f} ms (ratio {tp / tf:.2f}); "
          f"jax.grad = forward + pullback {tg * 1e3:.1f} ms (ratio {tg / tf:.2f})")


if __name__ == "__main__":
    main()
