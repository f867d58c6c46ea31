"""One atomic-write helper for every file the package writes (trajectories, checkpoints,
netCDF, design states, the command line's JSON and arrays): write to a temporary file in the
destination's directory, then rename it over the destination, so that a crash or Ctrl-C never
leaves a half-written file. Files are created with the permissions an ordinary ``open`` gives
(``0666`` less the umask, e.g. ``0644``), not the ``0600`` of a temporary file."""

from __future__ import annotations

import contextlib
import os
import tempfile


def _mode() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


@contextlib.contextmanager
def atomic_path(path, suffix: str = ""):
    """Yield a temporary path next to `path`; on a clean exit it replaces `path`, on an error
    it is removed and `path` is untouched."""
    path = os.fspath(path)
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(os.path.abspath(path)), suffix=suffix or ".tmp")
    os.close(fd)
    try:
        yield tmp
        if os.path.exists(tmp):
            os.chmod(tmp, _mode())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
