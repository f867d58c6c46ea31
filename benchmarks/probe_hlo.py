"""The disk 32×64 gradient case of ``bench_cost.py``, looked at directly: the size of its
lowered program (HLO characters, while loops) and its warm time, with the jitted forward
solve beside it. Run once per tree to tell a program change from machine drift:

    PYTHONPATH=../base python benchmarks/probe_hlo.py ../base
    python benchmarks/probe_hlo.py .
"""

import sys
import time
import warnings

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402

tree = sys.argv[1] if len(sys.argv) > 1 else "."
sys.path.insert(0, tree + "/tests")
import activesolid_jax as asj  # noqa: E402
from helpers import disk_metric_with_max_mu  # noqa: E402

warnings.simplefilter("ignore")
grid = asj.DiskGrid(32, 64)
g = disk_metric_with_max_mu(grid, 0.3)
X = grid.xi.real


def fwd(B):
    return jnp.sum(X * asj.equilibrium(grid, g, bulk_modulus=B, throw=False).w.values.real)


f = jax.jit(jax.grad(fwd))
txt = f.lower(2.0).as_text()
print(f"{tree}: gradient HLO {len(txt)} characters, {txt.count('stablehlo.while')} while loops")
for name, fn in (("gradient", f), ("forward", jax.jit(fwd))):
    fn(2.0)
    ts = []
    for _ in range(7):
        t = time.perf_counter()
        jax.block_until_ready(fn(2.0))
        ts.append(time.perf_counter() - t)
    print(f"{tree}: warm {name} {sorted(ts)[3]:.3f} s (median of 7)")
