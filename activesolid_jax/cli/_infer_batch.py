"""``activesolid infer CONFIG --datasets PATTERN``: one fit per dataset, in this process or as
Dask tasks (``--scheduler local:N | ADDRESS``), a result folder per dataset and an index table.

Each dataset (a file of tracks or of PIV, whichever `data` of the config reads) is fitted by
the single-dataset command with the config's every other setting: ``OUT/<dataset name>/`` holds
its ``inference.nc``, ``summary.json`` and figures. ``OUT/index.csv`` lists every dataset with
its status, error estimate (the largest 1-σ of the fitted coefficients, in the basis's rate
units), noise, rms residual, iterations and wall time. Rerunning the command skips the
datasets whose folder already holds a finished fit (``--force`` fits them again). A dataset
whose fit fails is listed with its error; the others go on.
"""

from __future__ import annotations

import csv
import glob
import json
import os
import sys
import time


def _datasets(spec: str) -> list[str]:
    """The files named by `spec`: comma-separated paths or glob patterns, sorted, de-duplicated."""
    out = []
    for part in (p.strip() for p in spec.split(",")):
        if not part:
            continue
        hits = sorted(glob.glob(part)) if any(ch in part for ch in "*?[") else [part]
        out.extend(os.path.abspath(h) for h in hits)
    seen, unique = set(), []
    for p in out:
        if p not in seen:
            seen.add(p)
            unique.append(p)
    return unique


def _folders(paths: list[str]) -> list[str]:
    """A result folder name per dataset: its file name without the extension (numbered where
    two datasets share one)."""
    names, count = [], {}
    for p in paths:
        stem = os.path.splitext(os.path.basename(p))[0] or "dataset"
        count[stem] = count.get(stem, 0) + 1
        names.append(stem if count[stem] == 1 else f"{stem}_{count[stem]}")
    return names


def _finished(folder: str) -> dict | None:
    try:
        with open(os.path.join(folder, "summary.json"), encoding="utf-8") as fh:
            s = json.load(fh)
    except (OSError, ValueError):
        return None
    return None if s.get("partial") else s


class _Tee:
    """Text to a buffer and on to `stream` (the single fit's messages stay visible in this process)."""

    def __init__(self, buf, stream):
        self.buf, self.stream = buf, stream

    def write(self, text):
        self.buf.write(text)
        return self.stream.write(text) if self.stream is not None else len(text)

    def flush(self):
        if self.stream is not None:
            self.stream.flush()


def fit_one(config: str, dataset: str, folder: str, flags: list[str], echo: bool = False) -> dict:
    """One dataset (a task): the single-dataset command, its messages captured (and shown with
    `echo`). Returns a row of the index (status ``ok``, ``failed``, ``partial`` or
    ``interrupted``: the fit was stopped by Ctrl-C, exit status 130)."""
    import argparse
    import contextlib
    import io

    from ._infer import _infer_cmd

    t0 = time.perf_counter()
    buf = io.StringIO()
    args = argparse.Namespace(config=config, out=folder, force=True, resume=False, quick="--quick" in flags,
                              drop_outliers="--drop-outliers" in flags, dataset=dataset, datasets=None,
                              scheduler=None)
    try:
        with contextlib.redirect_stderr(_Tee(buf, sys.stderr if echo else None)), \
                contextlib.redirect_stdout(io.StringIO()):
            rc = _infer_cmd(args)
    except Exception as err:  # noqa: BLE001 - recorded in the index, the other datasets go on
        rc, buf = 1, io.StringIO(f"error: {type(err).__name__}: {err}")
    seconds = time.perf_counter() - t0
    s = _finished(folder)
    if rc == 0 and s is not None:
        return _row(dataset, folder, "ok", s, seconds, "")
    errors = [ln for ln in buf.getvalue().splitlines() if ln.startswith("error:")]
    msg = errors[-1][len("error: "):] if errors else f"exit status {rc}"
    status = "interrupted" if rc == 130 else ("partial" if rc == 0 else "failed")
    return _row(dataset, folder, status, {}, seconds, msg)


def _row(dataset, folder, status, s, seconds, error):
    noise = next((v for k, v in s.items() if k.startswith("noise_")), "")
    rms = next((v for k, v in s.items() if k.startswith("rms_residual_")), "")
    unit = next((k[len("noise_"):] for k in s if k.startswith("noise_")), "")
    std = s.get("coefficient_std")
    import numpy as np

    err = float(np.max(np.abs(np.asarray(std, float)))) if std else ""  # the fit's error estimate: its largest 1-σ
    return {"dataset": dataset, "status": status, "error_estimate": err, "noise": noise, "rms_residual": rms,
            "unit": unit,
            "iterations": s.get("iterations", ""), "converged": s.get("converged", ""),
            "seconds": round(float(s.get("seconds", seconds)), 3), "folder": folder, "error": error}


_COLUMNS = ("dataset", "status", "error_estimate", "noise", "rms_residual", "unit", "iterations", "converged", "seconds", "folder",
            "error")


def _write_index(out: str, rows: list[dict]) -> str:
    from .._results.atomic import atomic_path

    path = os.path.join(out, "index.csv")
    with atomic_path(path, ".csv") as tmp:
        with open(tmp, "w", newline="", encoding="utf-8") as fh:
            w = csv.DictWriter(fh, fieldnames=_COLUMNS)
            w.writeheader()
            for r in sorted(rows, key=lambda r: r["dataset"]):
                w.writerow(r)
    return path


def batch_infer(args) -> int:
    """The ``--datasets`` form of ``activesolid infer`` (module docs)."""
    from ._common import _connect, _disconnect, _load, _out_dir

    paths = _datasets(args.datasets)
    if not paths:
        print(f"error: --datasets {args.datasets!r}: names no file", file=sys.stderr)
        return 2
    missing = [p for p in paths if not os.path.isfile(p)]
    if missing:
        print(f"error: --datasets: no such file: {missing[0]}" + (f" (and {len(missing) - 1} more)"
                                                                  if len(missing) > 1 else ""), file=sys.stderr)
        return 2
    cfg = _load(args, "infer")  # checks the config once, before any fit
    if cfg is None:
        return 2
    out = _out_dir(args, cfg, "activesolid-infer-batch")
    if out is None:
        return 2
    folders = [os.path.join(out, f) for f in _folders(paths)]
    flags = (["--quick"] if args.quick else []) + (["--drop-outliers"] if args.drop_outliers else [])
    rows, todo = [], []
    for p, f in zip(paths, folders):
        s = None if args.force else _finished(f)
        if s is not None:
            rows.append(_row(p, f, "ok", s, 0.0, ""))
        else:
            todo.append((p, f))
    print(f"infer: {len(todo)} of {len(paths)} datasets to fit ({len(paths) - len(todo)} already done)",
          file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    from tqdm.auto import tqdm

    bar = tqdm(total=len(todo), desc="infer datasets", unit="dataset", file=sys.stderr)
    try:
        if args.scheduler is None:
            for p, f in todo:
                rows.append(fit_one(args.config, p, f, flags, echo=True))
                _write_index(out, rows)  # after each dataset: an abrupt stop keeps the finished rows
                bar.update(1)
                if rows[-1]["status"] == "interrupted":  # Ctrl-C stopped that fit: stop the batch
                    raise KeyboardInterrupt
        else:
            client = _connect(args.scheduler)
            if client is None:
                return 2
            try:
                from distributed import as_completed

                link = getattr(client, "dashboard_link", None)
                if link:
                    print(f"infer: dashboard {link}", file=sys.stderr, flush=True)
                futures = [client.submit(fit_one, args.config, p, f, flags, pure=False) for p, f in todo]
                for fut in as_completed(futures):
                    rows.append(fut.result())
                    _write_index(out, rows)
                    bar.update(1)
            finally:
                _disconnect(client, args.scheduler)
    finally:
        bar.close()
        index = _write_index(out, rows)  # the finished rows, also after an interruption
    failed = [r for r in rows if r["status"] != "ok"]
    for r in failed:
        print(f"warning: {r['dataset']}: {r['status']}: {r['error']}", file=sys.stderr)
    print(f"done in {time.perf_counter() - t0:.1f} s: {len(rows) - len(failed)} of {len(paths)} datasets fitted; "
          f"wrote {index}")
    return 0 if not failed else 1
