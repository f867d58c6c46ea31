"""The ``activesolid`` command line (the edge of the package; physics never imports it).

Subcommands: ``demo`` (convergent extension of a disk tissue with and without T1s;
``--statics`` for the free curved disk statics example), ``run CONFIG.toml`` (a forward
simulation), ``design CONFIG.toml`` (inverse design or flow inference), ``sweep
CONFIG.toml`` (a batch sweep and phase diagram), ``examples`` (the shipped configs),
``plot`` (re-plot a saved result) and ``info``.

A result directory holds the data (netCDF through xarray, plus ``.npz``), the resolved
config (``config.json``), provenance (package version, git revision, JAX version and
devices) and the figures. Files are written atomically and an existing result is
never overwritten without ``--force``. Ctrl-C during ``run`` leaves a valid partial
result (the states saved so far), marked ``"partial": true`` in ``summary.json``.

One module per command (``_demo``, ``_run``, ``_design``, ``_sweep``, ``_infer``, ``_plot``;
``_common`` what they share)."""

from __future__ import annotations

import argparse
import os
import sys

from ._demo import _demo
from ._design import _design_cmd
from ._infer import _infer_cmd
from ._infer_batch import batch_infer
from ._plot import _examples, _info, _plot
from ._run import _run
from ._sweep import _sweep_cmd
from ._common import _make_model as _make_model  # a run's model from a config (tests, scripts)


def _infer_or_batch(args) -> int:
    """``activesolid infer``: one fit, or with ``--datasets`` one fit per dataset (``_infer_batch``)."""
    return batch_infer(args) if getattr(args, "datasets", None) else _infer_cmd(args)


def main(argv=None) -> int:
    # XLA's own log lines (e.g. "Very slow compile?" alarms) are not for the terminal; the
    # commands say what they are doing ("compiling the model (first run only) ...")
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
    parser = argparse.ArgumentParser(prog="activesolid", description="activesolid_jax: simulate, design and sweep active solids")
    sub = parser.add_subparsers(dest="command", required=True)
    d = sub.add_parser("demo", help="run the built-in demo (convergent extension with/without T1s)")
    d.add_argument("--out", default="activesolid-demo", help="output directory")
    d.add_argument("--quick", action="store_true", help="small grid (16x32 instead of 24x48)")
    d.add_argument("--force", action="store_true", help="overwrite an existing result")
    d.add_argument("--statics", action="store_true", help="the statics demo instead (free curved disk)")
    d.set_defaults(func=_demo)
    for name, func, helptext in (("run", _run, "a forward simulation from a TOML config"),
                                 ("design", _design_cmd, "inverse design / flow inference from a TOML config"),
                                 ("sweep", _sweep_cmd, "a batch parameter sweep from a TOML config"),
                                 ("infer", _infer_or_batch, "fit the tension dynamics m to observed cell tracks or PIV")):
        c = sub.add_parser(name, help=helptext)
        c.add_argument("config", nargs="?", default=None,
                       help="CONFIG.toml, or the name of a shipped example (see `activesolid examples`)")
        c.add_argument("--out", default=None, help="output directory (default: output.dir or activesolid-NAME)")
        c.add_argument("--force", action="store_true", help="overwrite an existing result (a checkpoint too)")
        c.add_argument("--resume", action="store_true", help="continue an interrupted run from its checkpoint")
        c.add_argument("--quick", action="store_true", help="a coarser, shorter version (for the shipped examples)")
        if name == "sweep":
            c.add_argument("--scheduler", default=None, metavar="local:N|ADDRESS",
                           help="run the chunks on a Dask cluster (pip install 'activesolid_jax[distributed]'): "
                                "'local:N' starts N worker processes here, else a scheduler address "
                                "(tcp://host:8786); results go to OUT/sweep.zarr, and rerunning the command "
                                "runs only the unfinished chunks")
        if name == "infer":
            c.add_argument("--datasets", default=None, metavar="PATTERN",
                           help="fit each of these data files (comma-separated paths or glob patterns) with this "
                                "config: OUT/<name>/ per dataset and OUT/index.csv; a rerun skips finished fits")
            c.add_argument("--dataset", default=None, help=argparse.SUPPRESS)  # one file instead of the config's
            c.add_argument("--scheduler", default=None, metavar="local:N|ADDRESS",
                           help="with --datasets: one Dask task per dataset ('local:N' worker processes here, or "
                                "a scheduler address; pip install 'activesolid_jax[distributed]')")
            c.add_argument("--drop-outliers", action="store_true",
                           help="drop the observations that fail screening instead of refusing the data")
        c.set_defaults(func=func)
    e = sub.add_parser("examples", help="list the example configs shipped with the package")
    e.set_defaults(func=_examples)
    pl = sub.add_parser("plot", help="re-plot any result: a result directory or a .npz/.nc file the CLI wrote")
    pl.add_argument("result", help="a result directory (demo, run, design, sweep, infer), a trajectory .npz/.nc, "
                    "sweep.nc or inference.nc")
    pl.add_argument("--out", default=None, help="where to write replot.png / replot.gif (default: beside it)")
    pl.set_defaults(func=_plot)
    i = sub.add_parser("info", help="version, JAX devices and precision")
    i.set_defaults(func=_info)
    args = parser.parse_args(argv)
    import warnings

    shown = warnings.showwarning

    def one_line(message, category, filename, lineno, file=None, line=None):
        """Warnings of the package (e.g. a ResolutionWarning) as one line on stderr."""
        if category.__module__.startswith("activesolid_jax"):
            print(f"warning: {message}", file=sys.stderr, flush=True)
        else:
            shown(message, category, filename, lineno, file, line)

    warnings.showwarning = one_line
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print("\ninterrupted", file=sys.stderr)
        return 130
    finally:
        warnings.showwarning = shown


if __name__ == "__main__":
    raise SystemExit(main())
