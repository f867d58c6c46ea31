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

import activesolid_jax as asj  # noqa: E402
from helpers import disk_metric_with_max_mu  # noqa: E402


def rim(e, grid):
    b = e.w.values[0]
    zt = grid.partial_theta(b[None])[0]
    ztt = grid.partial_theta(zt[None])[0]
    kappa = jnp.imag(jnp.conj(zt) * ztt) / jnp.abs(zt) ** 3
    return float(jnp.min(jnp.abs(zt))), float(jnp.max(jnp.abs(kappa)))


def main():
    amps = [float(a) for a in (sys.argv[1] if len(sys.argv) > 1 else "0.49999,0.5,0.50001").split(",")]
    grid = asj.DiskGrid(8, 16)
    mu = asj.beltrami_coefficient(disk_metric_with_max_mu(grid, 1.0))
    lam = jnp.exp(0.1 * grid.xi.real * grid.xi.imag)
    opts = asj.DiskOptions(boundary=asj.Free(bending=0.01))
    warnings.simplefilter("ignore")
    for a in amps:
        g = asj.metric_from_beltrami(a * mu, lam)
        for name, kw in (("Newton alone", dict(fallback=False)), ("full solve", {})):
            e = asj.equilibrium(grid, g, bulk_modulus=2.0, throw=False, options=opts, **kw)
            s, k = rim(e, grid)
            print(f"max|mu| {a}: {name}: converged {bool(e.converged)}, {int(e.num_steps)} steps, min stretch {s:.3f}, "
                  f"max curvature {k:.2f}, resolution {float(e.resolution):.1e}", flush=True)


if __name__ == "__main__":
    main()
