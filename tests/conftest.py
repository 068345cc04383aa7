"""Strict test configuration: float64 on, rank and dtype promotion raise, warnings are errors.

The one warning filtered (in pyproject.toml) is jaxopt's import-time DeprecationWarning.
"""

import jax
import pytest

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_numpy_dtype_promotion", "strict")


@pytest.fixture
def key():
    return jax.random.key(0)
