"""One atomic-write helper for every file the package writes (trajectories, checkpoints,
netCDF, design states, the command line's JSON and arrays): write to a temporary file in the
destination's directory, then rename it over the destination, so that a crash or Ctrl-C never
leaves a half-written file."""

from __future__ import annotations

import contextlib
import os
import tempfile


@contextlib.contextmanager
def atomic_path(path, suffix: str = ""):
    """Yield a temporary path next to `path`; on a clean exit it replaces `path`, on an error
    it is removed and `path` is untouched."""
    path = os.fspath(path)
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(os.path.abspath(path)), suffix=suffix or ".tmp")
    os.close(fd)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
