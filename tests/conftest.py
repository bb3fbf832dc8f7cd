"""Test configuration: float64, strict dtype promotion, rank promotion errors, a persistent
compilation cache, a key fixture."""

import gc
import importlib.util
import os
from pathlib import Path

import jax
import pytest

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")
jax.config.update("jax_numpy_rank_promotion", "raise")

# Most of the suite's time is XLA compilation, and many tests compile the same program from a
# fresh closure (or after the per-module cache release below), which the in-memory cache cannot
# reuse. A disk cache keyed by the program can, across the xdist workers of one run too:
# tests/test_simulate.py alone went 214 -> 171 s starting from an empty cache. JAX's own
# JAX_COMPILATION_CACHE_DIR, when set, takes precedence. The size cap (least recently used
# entries evicted) needs filelock, a dev dependency; without it the cache stays off.
if not os.environ.get("JAX_COMPILATION_CACHE_DIR") and importlib.util.find_spec("filelock") is not None:
    jax.config.update("jax_compilation_cache_dir", str(Path(__file__).resolve().parents[1] / ".pytest_cache" / "jax"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    jax.config.update("jax_compilation_cache_max_size", 2 * 1024**3)


@pytest.fixture
def getkey():
    """Return a function that hands out fresh, never reused PRNG keys."""
    state = {"key": jax.random.key(20261214)}

    def _getkey():
        state["key"], sub = jax.random.split(state["key"])
        return sub

    return _getkey


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_functions():
    """Drop the compiled functions of a test module when it ends.

    The suite compiles hundreds of large XLA programs; kept alive in one process they exhaust the
    machine's memory before the last modules run.
    """
    yield
    jax.clear_caches()
    gc.collect()
