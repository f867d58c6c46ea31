import os

from activesolid_jax._xla import configure as _configure_xla

_configure_xla()  # before JAX's CPU backend starts (the thread-pool deadlock; activesolid_jax._xla)

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

# JAX's persistent compilation cache under the project's cache directory (override with
# ACTIVESOLID_JAX_CACHE; an empty value switches it off): the two xdist workers and the
# modules after each `clear_caches` below load the programs compiled before instead of
# compiling them again.
_CACHE = os.environ.get("ACTIVESOLID_JAX_CACHE", os.path.join(os.path.dirname(__file__), "..", ".cache", "jax"))
if _CACHE:
    jax.config.update("jax_compilation_cache_dir", os.path.abspath(_CACHE))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

import pytest  # noqa: E402


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drop JAX's in-memory compiled programs after each test module: an xdist worker
    otherwise keeps every executable of the ~180 tests (measured 5-6 GB per worker after 11
    minutes), and two workers crashed inside XLA compilation late in such runs. Programs
    needed again come back from the persistent cache above."""
    yield
    jax.clear_caches()
