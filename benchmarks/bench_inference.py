"""Twin experiments of the track inference (issue 14): accuracy, calibration on one seed and
wall time.

Data: a known drive (Fourier modes |k| ≤ 1 on the torus, Zernike n ≤ 2 on the disk, shear,
constant in time) integrated with adaptive steps on a grid twice as fine as the fit's; 100
cells at random off-grid labels; 10 frames at irregular times in [0, 1]; 20% of the samples
missing; complex Gaussian noise of 1% (or ``--noise``) of the displacement RMS. The fit runs
on the coarse grid with the noise level given, no regulariser, L-BFGS from zero.

Prints the relative L2 error of m, the fraction of coefficients within 2 reported standard
deviations, the fit's wall time, and for scale the time of one loss evaluation (warm).

Run: ``python benchmarks/bench_inference.py [--grid torus|disk|both] [--noise 0.01] [--seed 0]``;
``--calibration 20`` instead checks the reported standard deviations over 20 noise seeds;
``--perf`` times the 16×32 disk fit to 500 tracks × 30 frames.
"""

import argparse
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)
sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
import activesolid_jax as asj  # noqa: E402
from test_inference import _twin  # noqa: E402


def run(kind, noise, seed, n_tracks, n_frames):
    if kind == "torus":
        fine, coarse = asj.PeriodicGrid(32), asj.PeriodicGrid(16)
        bf, bc = asj.FourierRate(fine, 1), asj.FourierRate(coarse, 1)
        p_true = jnp.asarray(0.4 * np.random.default_rng(0).standard_normal(bf.shape))
    else:
        fine, coarse = asj.DiskGrid(16, 32), asj.DiskGrid(10, 20)
        bf, bc = asj.ZernikeRate(fine, 2), asj.ZernikeRate(coarse, 2)
        p_true = jnp.asarray(0.3 * np.random.default_rng(100).standard_normal(bf.shape))
    data, sigma = _twin(fine, coarse, bf, bc, p_true, n_tracks=n_tracks, n_frames=n_frames, noise_level=noise,
                        seed=seed)
    inf = asj.TrackInference(coarse, bc, data, noise=sigma, smoothness=0.0)
    import equinox as eqx

    loss = eqx.filter_jit(inf.loss)
    loss(p_true).block_until_ready()
    t = time.perf_counter()
    loss(p_true).block_until_ready()
    t_loss = time.perf_counter() - t
    t = time.perf_counter()
    res = inf.fit(max_iter=100)
    t_fit = time.perf_counter() - t
    err = float(jnp.sqrt(bc.amplitude(jnp.asarray(res.params) - p_true) / bc.amplitude(p_true)))
    inside = float(np.mean(np.abs(res.params - np.asarray(p_true)) <= 2 * res.std))
    print(f"| {kind} {coarse.shape} from {fine.shape} | {n_tracks} × {n_frames} | {noise:.0%} | {100 * err:.2f}% | "
          f"{inside:.2f} ({res.params.size} coefficients) | {len(res.design.losses)} | {t_fit:.1f} | "
          f"{t_loss:.3f} |", flush=True)


def calibration(seeds):
    """Fraction of the true coefficients within two reported standard deviations over `seeds`
    noise seeds (torus 8² fit of data made on 16², 30 cells × 4 frames, 2% noise; the same
    cells, one noise draw per seed)."""
    fine, coarse = asj.PeriodicGrid(16), asj.PeriodicGrid(8)
    bf, bc = asj.FourierRate(fine, 1), asj.FourierRate(coarse, 1)
    p_true = jnp.asarray(0.3 * np.random.default_rng(11).standard_normal(bf.shape))
    inside, errs = [], []
    draws = _twin(fine, coarse, bf, bc, p_true, n_tracks=30, n_frames=4, noise_level=0.02, seed=0,
                  noise_seeds=range(seeds))
    for seed, (data, sigma) in enumerate(draws):
        t = time.perf_counter()
        res = asj.TrackInference(coarse, bc, data, noise=sigma, smoothness=0.0).fit(max_iter=60)
        z = np.abs(res.params - np.asarray(p_true)) / res.std
        inside.append(z <= 2)
        errs.append(z)
        print(f"seed {seed}: within 2σ {np.mean(z <= 2):.2f}, max |error|/σ {z.max():.2f} "
              f"({time.perf_counter() - t:.1f} s)", flush=True)
    z = np.concatenate([e.ravel() for e in errs])
    print(f"calibration over {seeds} seeds: {np.mean(z <= 2):.3f} of {z.size} coefficients within 2σ "
          f"(Gaussian: 0.954); RMS of error/σ {np.sqrt(np.mean(z**2)):.2f} (Gaussian: 1)")


def perf(n_tracks=500, n_frames=30):
    """Wall time of a 16×32 disk fit to `n_tracks` × `n_frames` (data made on 20×40, 1% noise),
    with the progress log, against one warm loss evaluation and one warm gradient."""
    import equinox as eqx

    fine, coarse = asj.DiskGrid(20, 40), asj.DiskGrid(16, 32)
    bf, bc = asj.ZernikeRate(fine, 2), asj.ZernikeRate(coarse, 2)
    p_true = jnp.asarray(0.3 * np.random.default_rng(100).standard_normal(bf.shape))
    t = time.perf_counter()
    data, sigma = _twin(fine, coarse, bf, bc, p_true, n_tracks=n_tracks, n_frames=n_frames, noise_level=0.01, seed=0)
    print(f"data: {data.n_obs} positions ({time.perf_counter() - t:.1f} s)", flush=True)
    inf = asj.TrackInference(coarse, bc, data, noise=sigma, smoothness=0.0)
    t = time.perf_counter()
    res = inf.fit(max_iter=100, log=True, log_every=5)
    t_fit = time.perf_counter() - t
    loss, grad = eqx.filter_jit(inf.loss), eqx.filter_jit(eqx.filter_grad(inf.loss))
    loss(p_true).block_until_ready()
    jax.block_until_ready(grad(p_true))
    t = time.perf_counter()
    loss(p_true).block_until_ready()
    t_loss = time.perf_counter() - t
    t = time.perf_counter()
    jax.block_until_ready(grad(p_true))
    t_grad = time.perf_counter() - t
    err = float(jnp.sqrt(bc.amplitude(jnp.asarray(res.params) - p_true) / bc.amplitude(p_true)))
    print(f"16×32 disk fit, {n_tracks} tracks × {n_frames} frames: {t_fit:.1f} s wall (compile included, "
          f"{len(res.design.losses)} iterations, covariance included); error in m {100 * err:.2f}%; warm loss "
          f"{t_loss:.3f} s, warm gradient {t_grad:.3f} s (ratio {t_grad / t_loss:.1f})", flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--grid", default="both", choices=("torus", "disk", "both"))
    ap.add_argument("--noise", type=float, default=0.01)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tracks", type=int, default=100)
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--calibration", type=int, default=0, help="run the calibration over this many seeds instead")
    ap.add_argument("--perf", action="store_true", help="time the 16×32 disk fit to 500 tracks × 30 frames instead")
    a = ap.parse_args()
    if a.calibration:
        return calibration(a.calibration)
    if a.perf:
        return perf()
    print("| fit grid | tracks × frames | noise | error in m | within 2σ | iterations | fit wall [s] | loss [s] |")
    print("|---|---|---|---|---|---|---|---|")
    for kind in (("torus", "disk") if a.grid == "both" else (a.grid,)):
        run(kind, a.noise, a.seed, a.tracks, a.frames)


if __name__ == "__main__":
    main()
