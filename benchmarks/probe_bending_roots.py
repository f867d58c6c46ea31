"""Two roots of one bending problem (issue 40, RESULTS "The bending continuation under jit"):
on 8×16 with K = 0.01, Newton from the reference alone (``fallback=False``) and the full solve
(the K continuation when Newton fails), at amplitudes of μ around the given ones; per root the
rim's smallest stretch |∂θ w|, its largest curvature and the resolution estimate.

    python benchmarks/probe_bending_roots.py [0.49999,0.5,0.50001]
"""

import os
import sys
import warnings

import jax
import jax.numpy as jnp

jax.config.update("jax_enable_x64", True)
sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))

from helpers import bending_amplitude_solve  # noqa: E402


def rim(e, grid):
    b = e.w.values[0]
    zt = grid.partial_theta(b[None])[0]
    ztt = grid.partial_theta(zt[None])[0]
    kappa = jnp.imag(jnp.conj(zt) * ztt) / jnp.abs(zt) ** 3
    return float(jnp.min(jnp.abs(zt))), float(jnp.max(jnp.abs(kappa)))


def main():
    amps = [float(a) for a in (sys.argv[1] if len(sys.argv) > 1 else "0.49999,0.5,0.50001").split(",")]
    grid, solve = bending_amplitude_solve(0.01)
    warnings.simplefilter("ignore")
    for a in amps:
        for name, kw in (("Newton alone", dict(fallback=False)), ("full solve", {})):
            e = solve(a, **kw)
            s, k = rim(e, grid)
            print(f"max|mu| {a}: {name}: converged {bool(e.converged)}, {int(e.num_steps)} steps, min stretch {s:.3f}, "
                  f"max curvature {k:.2f}, resolution {float(e.resolution):.1e}", flush=True)


if __name__ == "__main__":
    main()
