"""Nonlinear equilibrium: Newton steps and time against n (curved anisotropic metric, B = 2).

Run: python benchmarks/bench_equilibrium.py
"""

import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
import activesolid_jax as asj  # noqa: E402
from helpers import manufactured_metric, map_with_max_mu  # noqa: E402


def main():
    print("| n | Newton steps | force residual | cold (compile+solve) [s] | warm solve [s] | warm / FFT pair |")
    print("|---|---|---|---|---|---|")
    for n in (16, 32, 64, 128):
        grid = asj.PeriodicGrid(n)
        g, _ = manufactured_metric(grid, map_with_max_mu(grid, 0.4), lam_amp=0.15)
        fft = jax.jit(lambda v: jnp.fft.ifft2(jnp.fft.fft2(v)))
        x = jnp.ones(grid.shape, complex)
        jax.block_until_ready(fft(x))
        t = time.perf_counter()
        for _ in range(50):
            jax.block_until_ready(fft(x))
        t_fft = (time.perf_counter() - t) / 50
        t = time.perf_counter()
        sol = asj.equilibrium(grid, g, bulk_modulus=2.0)
        jax.block_until_ready(sol.w.periodic)
        cold = time.perf_counter() - t
        t = time.perf_counter()
        sol = asj.equilibrium(grid, g, bulk_modulus=2.0)
        jax.block_until_ready(sol.w.periodic)
        warm = time.perf_counter() - t
        print(f"| {n} | {int(sol.num_steps)} | {float(sol.residual):.1e} | {cold:.2f} | {warm:.3f} | {warm / t_fft:.0f} |",
              flush=True)


if __name__ == "__main__":
    main()
