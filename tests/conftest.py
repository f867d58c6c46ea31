import jax

jax.config.update("jax_enable_x64", True)

import pytest  # noqa: E402


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drop JAX's compiled programs after each test module: an xdist worker otherwise keeps
    every executable of the ~180 tests (measured 5-6 GB per worker after 11 minutes), and two
    workers crashed inside XLA compilation late in such runs."""
    yield
    jax.clear_caches()
