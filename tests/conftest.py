"""Strict test configuration: float64 on, rank and dtype promotion raise, warnings are errors.

The one warning filtered (in pyproject.toml) is jaxopt's import-time DeprecationWarning.
"""

import os
import shutil
import tempfile

import jax
import pytest

from jaxvr import compile_cache

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_numpy_dtype_promotion", "strict")

# One persistent compilation cache for the whole run, shared by the xdist workers and the
# `jaxvr` subprocesses that tests start (through $JAXVR_COMPILE_CACHE), never the user's: the
# controller makes it before the workers start, and removes it at the end.
_CACHE_OWNER = "JAXVR_TEST_CACHE_OWNER"


def pytest_configure(config):
    if not hasattr(config, "workerinput"):  # the controller (or the only process)
        os.environ[compile_cache.ENV] = tempfile.mkdtemp(prefix="jaxvr-test-xla-")
        os.environ[_CACHE_OWNER] = str(os.getpid())
    compile_cache.enable(os.environ[compile_cache.ENV])


def pytest_unconfigure(config):
    if os.environ.get(_CACHE_OWNER) == str(os.getpid()):
        shutil.rmtree(os.environ[compile_cache.ENV], ignore_errors=True)


def _mapped_regions() -> int:
    """Memory regions this process maps now (Linux; 0 where /proc is absent)."""
    try:
        with open("/proc/self/maps", "rb") as f:
            return sum(1 for _ in f)
    except OSError:
        return 0


# Linux allows 65530 regions per process by default (vm.max_map_count). Freed below this, a
# test that compiles ~100 programs (~200-250 regions each) still fits under the limit.
_MAX_REGIONS = 30_000


@pytest.fixture(autouse=True)
def _free_compiled_programs():
    """Free the compiled programs once the process maps many memory regions. XLA's CPU backend
    maps about 200 memory regions per compiled program: the whole suite in one process, keeping
    every program, crashed in XLA's compiler ("LLVM compilation error: Cannot allocate memory",
    then a segfault). Freeing only when needed (not after every module) keeps the programs that
    later modules share, so they are not compiled again."""
    yield
    if _mapped_regions() > _MAX_REGIONS:
        jax.clear_caches()


@pytest.fixture
def key():
    return jax.random.key(0)
