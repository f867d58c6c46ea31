"""The bean design on a free disk with a bending cable (issue 40): ``ShapeDesign`` with the
force-balanced shape (``rim=Free(bending=K)``), against the same design on the stress-free
reference (``rim=None``, the default) and on the bare free rim (``rim=Free()``), in the same run.

Each line: converged (the optimiser's reason), the Hausdorff error over the target's diameter,
the optimiser's iterations, the wall time of the whole design (compiles included), and its
ratio to the first design's time (the stress-free one, by default).

    python benchmarks/bench_design_bending.py [--n 8] [--bending 0.01] [--dent 0.5] [--max-iter 80] [--rims reference,free,bending]
"""

from __future__ import annotations

import argparse
import time
import warnings

import jax

jax.config.update("jax_enable_x64", True)

import activesolid_jax as asj  # noqa: E402


def _run(grid, target, rim, max_iter):
    prob = asj.ShapeDesign(grid, target, max_order=4, rigid=True, rim=rim)
    t = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = asj.design(prob.loss, prob.basis.zeros(), max_iter=max_iter, ftol=1e-5, log=False)
        err = prob.error(res.params)
    return err, res, time.perf_counter() - t


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=8)
    ap.add_argument("--bending", default="0.01")
    ap.add_argument("--dent", type=float, default=0.5)
    ap.add_argument("--max-iter", type=int, default=80)
    ap.add_argument("--rims", default="reference,free,bending", help="which designs (the first is the ratios' baseline)")
    a = ap.parse_args(argv)
    grid = asj.DiskGrid(a.n, 2 * a.n)
    target = asj.bean_curve(dent=a.dent)
    want = a.rims.split(",")
    rims = [("stress-free reference (rim=None)", None)] if "reference" in want else []
    rims += [("free rim, no cable (rim=Free())", asj.Free())] if "free" in want else []
    rims += [(f"free rim, K = {K:g} (rim=Free(bending=K))", asj.Free(bending=K))
             for K in (float(x) for x in a.bending.split(","))] if "bending" in want else []
    base = None
    print(f"bean (dent {a.dent}) on {a.n}x{2 * a.n}, Zernike order 4, rigid, L-BFGS ftol 1e-5, max_iter {a.max_iter}")
    for name, rim in rims:
        err, res, t = _run(grid, target, rim, a.max_iter)
        base = t if base is None else base
        print(f"{name}: error {100 * err:.3f}% of the diameter, {len(res.losses)} iterations, converged {res.converged} "
              f"'{res.reason}', {t:.0f} s = {t / base:.2f}x the first design", flush=True)


if __name__ == "__main__":
    main()
