"""A fit that starts where the data are (issue "inference on real movies", item 1): twins of
a disk tissue that extends by half its size and more.

Data: a drive in Zernike n ≤ 2 × Legendre degree ≤ `--n-time - 1` in time (shear), with a
uniform shear of amplitude `--stretch` on top of random modes of amplitude 0.1, integrated with
adaptive steps on a 16×32 grid (the fit's is 10×20); 150 cells, 30% of them in the outer ring
(0.9 ≤ |ξ| ≤ 0.99), 30% first seen at a random frame of the first half, 20% of the samples
missing; 10 frames over t ∈ [0, 2]; noise of 1% and 3% of the displacement RMS. The fit
starts from m = 0, where most rim tracks lie outside the modelled tissue: their labels are held
on the rim until the fit brings the tissue out to them.

Prints, per seed and noise level: the tissue's extension (largest rim radius at the end over
the initial radius), the relative L2 error of the coefficients, the fraction within 2 reported
standard deviations, how many tracks were held on the rim at the start and at the end, and the
fit's wall time against one warm loss evaluation (the baseline of the same run).

Run: ``python benchmarks/bench_extension_fit.py [--seeds 0 1 2] [--stretch 1.2] [--n-time 2]``.
"""

import argparse
import os
import sys
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)
sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
import activesolid_jax as asj  # noqa: E402
from helpers import extending_disk_twin  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--noise", type=float, nargs="+", default=[0.01, 0.03])
    ap.add_argument("--stretch", type=float, default=1.2)
    ap.add_argument("--n-time", type=int, default=2)
    ap.add_argument("--t1", type=float, default=0.0)
    ap.add_argument("--log", action="store_true", help="one line per fit iteration")
    a = ap.parse_args()
    fine, coarse = asj.DiskGrid(16, 32), asj.DiskGrid(10, 20)
    bf = asj.ZernikeRate(fine, 2, n_time=a.n_time, t_span=(0.0, 2.0))
    bc = asj.ZernikeRate(coarse, 2, n_time=a.n_time, t_span=(0.0, 2.0))
    print(f"{'seed':>4} {'noise':>6} {'ext':>5} {'err':>8} {'2σ':>5} {'held0':>5} {'held1':>5} {'fit s':>6} "
          f"{'loss s':>7} {'ratio':>6}")
    pooled = {n: [] for n in a.noise}
    for seed in a.seeds:
        p = 0.1 * np.random.default_rng(100 + seed).standard_normal(bf.shape)
        p[0, 0, 0] += a.stretch
        p_true = jnp.asarray(p)
        for noise_level in a.noise:
            data, noise, ext = extending_disk_twin(fine, bf, p_true, n_tracks=150, n_frames=10,
                                                   noise_level=noise_level, seed=seed, t1=a.t1)
            inf = asj.TrackInference(coarse, bc, data, noise=noise, gamma_t1=a.t1)
            held0 = int(inf.held_at_rim(bc.zeros()).sum())
            t0 = time.perf_counter()
            res = inf.fit(max_iter=60, log=a.log)
            t_fit = time.perf_counter() - t0
            held1 = int(inf.held_at_rim(res.params).sum())
            loss = eqx.filter_jit(inf.loss)
            loss(jnp.asarray(res.params)).block_until_ready()
            t1 = time.perf_counter()
            loss(jnp.asarray(res.params)).block_until_ready()
            t_loss = time.perf_counter() - t1
            err = float(jnp.sqrt(bc.amplitude(jnp.asarray(res.params) - p_true) / bc.amplitude(p_true)))
            z = np.abs(res.params - np.asarray(p_true)) / res.std
            pooled[noise_level] += list(np.ravel(z))
            print(f"{seed:4d} {noise_level:6.2f} {ext:5.2f} {err:8.2e} {np.mean(z < 2):5.2f} {held0:5d} {held1:5d} "
                  f"{t_fit:6.1f} {t_loss:7.3f} {t_fit / t_loss:6.0f}", flush=True)
    for n, z in pooled.items():
        print(f"noise {n:.2f}: pooled 2σ coverage {np.mean(np.asarray(z) < 2):.2f} over {len(z)} coefficients")


if __name__ == "__main__":
    main()
