"""float32 runs in a subprocess: the rest of the suite enables x64 globally."""

import os
import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent(
    """
    import sys
    import jax.numpy as jnp
    sys.path.insert(0, {tests!r})
    import activesolid_jax as asj
    from helpers import manufactured_metric, map_with_max_mu
    grid = asj.PeriodicGrid(32)
    zt = map_with_max_mu(grid, 0.6)
    g, _ = manufactured_metric(grid, zt)
    assert g.dtype == jnp.float32, g.dtype
    sol = asj.isothermal_coordinates(grid, g)
    assert sol.values.dtype == jnp.complex64, sol.values.dtype
    err = float(jnp.max(jnp.abs(sol.values - zt.values)))
    print("ERR", err, int(sol.num_steps), bool(sol.converged))
    """
)


def test_beltrami_float32_accuracy():
    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    tests = os.path.dirname(__file__)
    out = subprocess.run([sys.executable, "-c", SCRIPT.format(tests=tests)], capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    tag, err, steps, converged = out.stdout.split()[-4:]
    assert tag == "ERR" and converged == "True"
    assert float(err) < 2e-5  # float32 round-off level for O(1) positions
