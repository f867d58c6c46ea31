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

from helpers import bending_amplitude_solve  # noqa: E402


def main():
    warnings.simplefilter("ignore")
    _, solve = bending_amplitude_solve(0.01)
    amps = [0.45, 0.6]
    v = jax.jit(jax.vmap(lambda a: solve(a, fallback=True)))(jnp.array(amps))
    for i, a in enumerate(amps):
        e = solve(a)
        print(f"max|mu| {a}: vmapped converged {bool(v.converged[i])} in {int(v.num_steps[i])} steps; eager "
              f"converged {bool(e.converged)} in {int(e.num_steps)}; largest difference "
              f"{float(jnp.max(jnp.abs(v.w.values[i] - e.w.values))):.1e}")


if __name__ == "__main__":
    main()
