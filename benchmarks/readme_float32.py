"""The README tour in float32 against float64 (issue 43, "The README tour runs in float32").

Runs every Python block of README.md twice, each time in a fresh process and folder: once as
written (float64) and once with ``jax_enable_x64`` off (float32). After each block it stores
every array leaf of every name the block bound (solutions, trajectories, datasets), then
prints, per block, the time in each precision and the float32 error of each name: the largest
difference over the largest float64 magnitude of that name's leaves, with the leaf where it
occurs. A block that raises in float32 is reported with its error and the run goes on.

    python benchmarks/readme_float32.py                 # both runs, then the table
    python benchmarks/readme_float32.py --precision 32  # one run (what the driver calls)
"""

from __future__ import annotations

import argparse
import os
import pathlib
import re
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
X64_ON = 'jax.config.update("jax_enable_x64", True)'
#: leaves that are solver diagnostics or optimiser state, not results: not compared
DIAGNOSTIC = re.compile(r"residual|resolution|truncation|diagnosis|steps|state|_tol|tolerance|force|energy|history")


def python_blocks(path):
    return re.findall(r"^```python\n(.*?)^```", path.read_text(encoding="utf-8"), flags=re.S | re.M)


def _leaves(obj):
    """The inexact array leaves of `obj` (a pytree, or an xarray Dataset), by path."""
    import jax

    try:
        import xarray as xr
        if isinstance(obj, xr.Dataset):
            return {f"[{k}]": np.asarray(v.values) for k, v in obj.data_vars.items()
                    if np.issubdtype(v.dtype, np.inexact)}
    except ImportError:  # pragma: no cover
        pass
    out = {}
    try:
        flat = jax.tree_util.tree_flatten_with_path(obj)[0]
    except Exception:  # noqa: BLE001 - an object that is not a pytree has no leaves to compare
        return out
    for path, leaf in flat:
        if isinstance(leaf, (jax.Array, np.ndarray)) and np.issubdtype(np.asarray(leaf).dtype, np.inexact):
            out[jax.tree_util.keystr(path)] = np.asarray(leaf)
    return out


def run_one(precision: int, dump: pathlib.Path):
    import jax

    blocks = python_blocks(ROOT / "README.md")
    ns = {"__name__": "__readme__"}
    times, errors, arrays = [], [], {}
    for i, code in enumerate(blocks):
        if precision == 32:
            code = code.replace(X64_ON, 'jax.config.update("jax_enable_x64", False)')
        before = {k: id(v) for k, v in ns.items()}
        t = time.perf_counter()
        try:
            exec(compile(code, f"README block {i + 1}", "exec"), ns)
            jax.effects_barrier()
            errors.append("")
        except Exception as err:  # noqa: BLE001 - report the block and go on
            errors.append(f"{type(err).__name__}: {str(err).splitlines()[0][:200]}")
        times.append(time.perf_counter() - t)
        for name, val in ns.items():
            if name.startswith("__") or before.get(name) == id(val):
                continue
            for key, a in _leaves(val).items():
                arrays[f"{i}|{name}|{key}"] = a
        print(f"float{precision} block {i + 1}: {times[-1]:.1f} s {errors[-1]}", flush=True)
    np.savez(dump, times=np.asarray(times), errors=np.asarray(errors), **arrays)


def compare(d64, d32, n_blocks):
    rows = []
    for i in range(n_blocks):
        names = sorted({k.split("|")[1] for k in d64.files if k.startswith(f"{i}|")})
        errs = []
        for name in names:
            worst, where, scale = 0.0, "", 0.0
            keys = [k for k in d64.files if k.startswith(f"{i}|{name}|") and not DIAGNOSTIC.search(k.split("|")[2])]
            for k in keys:
                a = d64[k]
                scale = max(scale, float(np.max(np.abs(a))) if a.size else 0.0)
            for k in keys:
                a = d64[k]
                if k not in d32.files or d32[k].shape != a.shape:
                    worst, where = np.inf, k.split("|")[2] + " (missing in float32)"
                    break
                d = float(np.max(np.abs(d32[k].astype(a.dtype) - a))) if a.size else 0.0
                if d / max(scale, 1e-300) > worst:
                    worst, where = d / max(scale, 1e-300), k.split("|")[2]
            if keys:
                errs.append(f"{name} {worst:.1e} ({where})")
        rows.append(errs)
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--precision", type=int, choices=(32, 64))
    ap.add_argument("--dump", type=pathlib.Path)
    ap.add_argument("--keep", type=pathlib.Path, help="keep both runs' arrays in this folder (f64.npz, f32.npz)")
    ap.add_argument("--compare-only", action="store_true", help="only compare the arrays kept in --keep")
    args = ap.parse_args()
    if args.precision:
        run_one(args.precision, args.dump.resolve())
        return
    n_blocks = len(python_blocks(ROOT / "README.md"))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = args.keep or tmp
        dumps = {p: pathlib.Path(tmp) / f"f{p}.npz" for p in (64, 32)}
        for prec in () if args.compare_only else (64, 32):
            work = pathlib.Path(tmp) / f"f{prec}"
            work.mkdir(parents=True, exist_ok=True)
            t = time.perf_counter()
            subprocess.run([sys.executable, os.path.abspath(__file__), "--precision", str(prec), "--dump",
                            str(dumps[prec])], cwd=work, check=True)
            print(f"float{prec}: whole tour {time.perf_counter() - t:.0f} s (with start-up)", flush=True)
        d64, d32 = np.load(dumps[64]), np.load(dumps[32])
        rows = compare(d64, d32, n_blocks)
    eps32 = float(np.finfo(np.float32).eps)
    print(f"\nfloat32 eps = {eps32:.2e}; error = max |f32 − f64| / max |f64| over each name's result leaves (not its diagnostics)\n")
    print("| block | float64 | float32 | float32 / float64 | float32 outcome | float32 error per name |")
    print("|---|---|---|---|---|---|")
    for i in range(n_blocks):
        t64, t32 = float(d64["times"][i]), float(d32["times"][i])
        outcome = str(d32["errors"][i]) or "ran"
        print(f"| {i + 1} | {t64:.1f} s | {t32:.1f} s | {t32 / t64:.2f} | {outcome} | {'; '.join(rows[i])} |")


if __name__ == "__main__":
    main()
