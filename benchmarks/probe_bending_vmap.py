"""The traced bending continuation under ``vmap`` (issue 40): two 8×16 metrics with K = 0.01 in one
vmapped, jitted equilibrium (``fallback=True``), one that Newton solves directly (max|μ| 0.45) and
one that needs the K continuation (0.6); each against its eager solve.

    python benchmarks/probe_bending_vmap.py
"""

import os
import sys
import warnings

import jax
import jax.numpy as jnp

jax.config.update("jax_enable_x64", True)
sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))

import activesolid_jax as asj  # noqa: E402
from helpers import disk_metric_with_max_mu  # noqa: E402


def main():
    warnings.simplefilter("ignore")
    grid = asj.DiskGrid(8, 16)
    mu = asj.beltrami_coefficient(disk_metric_with_max_mu(grid, 1.0))
    lam = jnp.exp(0.1 * grid.xi.real * grid.xi.imag)
    opts = asj.DiskOptions(boundary=asj.Free(bending=0.01))

    def solve(a, **kw):
        return asj.equilibrium(grid, asj.metric_from_beltrami(a * mu, lam), bulk_modulus=2.0, throw=False,
                               options=opts, **kw)

    amps = [0.45, 0.6]
    v = jax.jit(jax.vmap(lambda a: solve(a, fallback=True)))(jnp.array(amps))
    for i, a in enumerate(amps):
        e = solve(a)
        print(f"max|mu| {a}: vmapped converged {bool(v.converged[i])} in {int(v.num_steps[i])} steps; eager "
              f"converged {bool(e.converged)} in {int(e.num_steps)}; largest difference "
              f"{float(jnp.max(jnp.abs(v.w.values[i] - e.w.values))):.1e}")


if __name__ == "__main__":
    main()
