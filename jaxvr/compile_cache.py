"""JAX's persistent compilation cache for jaxvr's command line and runner: compiled programs kept
on disk between processes, so that a second run of the same job skips XLA's compile.

Where: `$JAXVR_COMPILE_CACHE` if set (`off` turns the cache off), else
`$XDG_CACHE_HOME/jaxvr/xla` (default `~/.cache/jaxvr/xla`). The command line takes
`--compile-cache DIR|off` before its command. A cache directory that JAX was already given
(`JAX_COMPILATION_CACHE_DIR`, or `jax.config.update("jax_compilation_cache_dir", ...)` in your
own program) is left as it is. Library calls (`jaxvr.render`, `jaxvr.fit`) never turn it on:
call `enable()` in your own script to get it there.
"""

from __future__ import annotations

import os
from pathlib import Path

ENV = "JAXVR_COMPILE_CACHE"
OFF = ("off", "none", "0", "false", "no")
# programs that compile faster than this are not written (JAX's default, 1 s, leaves out most
# of a first render's programs; docs/tuning.md)
MIN_COMPILE_SECONDS = 0.1


def default_dir() -> Path | None:
    """The cache directory `enable()` uses without an argument, or None when `$JAXVR_COMPILE_CACHE`
    turns it off."""
    value = os.environ.get(ENV)
    if value is not None:
        return None if value.strip().lower() in OFF or not value.strip() else Path(value)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "jaxvr" / "xla"


def enable(path: str | os.PathLike | None = None) -> Path | None:
    """Turn JAX's persistent compilation cache on in `path` (default `default_dir()`; `"off"`:
    leave it off) and return the directory in use, or None. A directory JAX already has is kept
    (and returned). A directory that cannot be created leaves the cache off: compiling again is
    slower, never wrong."""
    import jax

    current = jax.config.jax_compilation_cache_dir
    if current:
        return Path(current)
    if isinstance(path, str) and path.strip().lower() in OFF:
        return None
    where = default_dir() if path is None else Path(path)
    if where is None:
        return None
    try:
        where.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", str(where))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
    return where


__all__ = ["ENV", "MIN_COMPILE_SECONDS", "default_dir", "enable"]
