"""Inverse design and sweeps: gradient cost, adjoint memory, sweep throughput.

1. Gradient time ÷ forward time of a 100-step simulation loss (fixed Heun steps), on the
   torus without T1s (16², one isothermal solve per evaluation) and with T1s and force
   balance (8², two isothermal solves and a Newton force balance per evaluation). The
   baseline is the jitted forward run measured in the same process.
2. Peak temporary memory of the jitted gradient (XLA's compiled memory analysis, exact
   and deterministic) against the number of steps, for diffrax's
   ``RecursiveCheckpointAdjoint`` storing every step (no checkpointing), √steps
   checkpoints, and the default (binomial, about log(steps) checkpoints). The baseline
   is the size of one ODE state (g, a).
3. Sweep throughput (samples/s) against batch size on this CPU; the baseline is a loop
   of single jitted simulations.

Run: python benchmarks/bench_design.py [--quick]
"""

import math
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)
import diffrax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import activesolid_jax as asj  # noqa: E402

QUICK = "--quick" in sys.argv


def best(f, k=3):
    out = []
    for _ in range(k):
        t = time.perf_counter()
        jax.block_until_ready(f())
        out.append(time.perf_counter() - t)
    return min(out)


def make_loss(grid, n_steps, t1s, adjoint=None):
    basis = asj.FourierRate(grid, 1)

    def loss(p):
        model = asj.ActiveSolid(m=basis.rate(p), gamma_t1=1.0 if t1s else 0.0, mechanics=t1s)
        g0 = jnp.broadcast_to(jnp.eye(2), grid.shape + (2, 2))
        g, a = asj.integrate(grid, g0, g0, model=model, ts=jnp.array([0.0, 1.0]), solver=diffrax.Heun(),
                             stepsize_controller=diffrax.ConstantStepSize(), dt0=1.0 / n_steps, max_steps=n_steps,
                             adjoint=adjoint)
        z = asj.isothermal_coordinates(grid, g[-1], throw=False).values
        return jnp.mean(jnp.abs(z - grid.xi) ** 2) + jnp.mean((a[-1] - g[-1]) ** 2)

    p = basis.zeros().at[0, 0, 0].set(0.5).at[0, 5, 1].set(0.2)
    return loss, p


def grad_ratio():
    print("## gradient / forward, 100 fixed Heun steps")
    print("| case | forward (s) | value_and_grad (s) | ratio |")
    print("|---|---|---|---|")
    for label, n, t1s in [("torus 16², no T1s", 16, False), ("torus 8², T1s + force balance", 8, True)]:
        loss, p = make_loss(asj.PeriodicGrid(n), 100, t1s)
        f = jax.jit(loss)
        vg = jax.jit(jax.value_and_grad(loss))
        jax.block_until_ready(f(p))
        jax.block_until_ready(vg(p))
        tf, tg = best(lambda: f(p)), best(lambda: vg(p))
        print(f"| {label} | {tf:.3f} | {tg:.3f} | {tg / tf:.2f} |")


def memory():
    print("\n## peak temporary memory of jit(grad) against steps (torus 16², no T1s)")
    grid = asj.PeriodicGrid(16)
    state_bytes = 2 * 16 * 16 * 4 * 8
    steps_list = [25, 50, 100] if QUICK else [25, 50, 100, 200, 400]
    print(f"one ODE state (g, a) = {state_bytes / 1024:.1f} KiB")
    print("| steps | store every step (MiB) | √steps checkpoints (MiB) | default binomial (MiB) |")
    print("|---|---|---|---|")
    for n in steps_list:
        row = []
        for adj in [diffrax.RecursiveCheckpointAdjoint(checkpoints=n),
                    diffrax.RecursiveCheckpointAdjoint(checkpoints=max(2, int(math.isqrt(n)))),
                    diffrax.RecursiveCheckpointAdjoint()]:
            loss, p = make_loss(grid, n, False, adjoint=adj)
            comp = jax.jit(jax.grad(loss)).lower(p).compile()
            row.append(comp.memory_analysis().temp_size_in_bytes / 2**20)
        print(f"| {n} | {row[0]:.2f} | {row[1]:.2f} | {row[2]:.2f} |")


def throughput():
    print("\n## sweep throughput (torus 8², adaptive Tsit5 to t = 1, T1s on, no force balance)")
    grid = asj.PeriodicGrid(8)

    def fn(p):
        eye = jnp.broadcast_to(jnp.eye(2), grid.shape + (2, 2))
        model = asj.ActiveSolid(m=jnp.diag(jnp.stack([p["rate"], -p["rate"]])), gamma_t1=p["gamma_t1"],
                                mechanics=False)
        g, a = asj.integrate(grid, eye, eye, model=model, ts=jnp.array([0.0, 1.0]), rtol=1e-8, atol=1e-10)
        return {"mu": jnp.abs(asj.beltrami_coefficient(g[-1])[0, 0])}

    single = jax.jit(lambda r, gm: fn({"rate": r, "gamma_t1": gm}))
    jax.block_until_ready(single(0.3, 1.0))
    rates = np.linspace(0.1, 0.8, 16)
    t_loop = best(lambda: [single(r, 1.0)["mu"] for r in rates[:8]], k=2) / 8
    print(f"serial loop of jitted single runs: {1 / t_loop:.1f} samples/s")
    print("| batch | seconds | samples/s | ÷ serial |")
    print("|---|---|---|---|")
    for b in [1, 2, 4, 8, 16]:
        params = {"rate": rates[:b], "gamma_t1": np.ones(b)}
        asj.sweep(fn, params, product=False, progress=False)  # compile this batch shape
        t = best(lambda: asj.sweep(fn, params, product=False, progress=False)["mu"].values, k=2)
        print(f"| {b} | {t:.3f} | {b / t:.1f} | {(b / t) * t_loop:.2f} |")


if __name__ == "__main__":
    print(f"devices: {jax.devices()}")
    grad_ratio()
    memory()
    throughput()
