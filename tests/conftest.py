"""Strict test configuration: float64 on, rank and dtype promotion raise, warnings are errors.

The one warning filtered (in pyproject.toml) is jaxopt's import-time DeprecationWarning.
"""

import jax
import pytest

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_numpy_dtype_promotion", "strict")


@pytest.fixture(autouse=True, scope="module")
def _free_compiled_programs():
    """Free each test module's compiled programs when it ends. XLA's CPU backend maps about 200
    memory regions per compiled program and Linux allows 65530 per process by default
    (vm.max_map_count): the whole suite in one process, keeping every program, crashed in
    XLA's compiler ("LLVM compilation error: Cannot allocate memory", then a segfault)."""
    yield
    jax.clear_caches()


@pytest.fixture
def key():
    return jax.random.key(0)
