"""Argument checks shared by the public functions: each raises `ValueError` naming the argument
and the value, shape or range it needed, before anything is traced."""

import math
import os

import jax
import numpy as np


def is_tracer(x) -> bool:
    """Whether `x` is a JAX tracer (inside `jit`/`vmap`/`grad`), whose values are unknown."""
    return isinstance(x, jax.core.Tracer)


def count(value, name: str, *, minimum: int = 1, maximum: int | None = None) -> int:
    """`value` as an `int` in `[minimum, maximum]`; integral floats (`8.0`) pass, `2.5`, `True`,
    strings, NaN and Inf raise `ValueError` naming `name`."""
    bad = isinstance(value, (bool, np.bool_, str, bytes))
    try:
        f = float(value)
    except (TypeError, ValueError):
        bad = True
    if bad or not math.isfinite(f) or f != math.floor(f):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    n = int(f)
    if n < minimum or (maximum is not None and n > maximum):
        rng = f">= {minimum}" if maximum is None else f"in [{minimum}, {maximum}]"
        raise ValueError(f"{name} must be an integer {rng}, got {value!r}")
    return n


def real(value, name: str, *, lo: float | None = None, hi: float | None = None,
         lo_open: bool = False, hi_open: bool = False) -> float:
    """`value` as a finite `float` inside the stated bounds (`lo < value` with `lo_open`, else
    `lo <= value`; likewise `hi`), else `ValueError` naming `name` and the range."""
    try:
        f = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real number, got {value!r}") from None
    ok = math.isfinite(f)
    if ok and lo is not None:
        ok = f > lo if lo_open else f >= lo
    if ok and hi is not None:
        ok = f < hi if hi_open else f <= hi
    if not ok:
        parts = ["finite"]
        if lo is not None:
            parts.append(f"{'>' if lo_open else '>='} {lo:g}")
        if hi is not None:
            parts.append(f"{'<' if hi_open else '<='} {hi:g}")
        raise ValueError(f"{name} must be {' and '.join(parts)}, got {value!r}")
    return f


def finite(x, name: str) -> None:
    """`ValueError` naming `name` where a concrete array holds NaN or Inf (tracers pass)."""
    if is_tracer(x):
        return
    if not np.all(np.isfinite(np.asarray(x))):
        raise ValueError(f"{name} contains NaN or Inf")


def float_dtype(dtype, name: str = "dtype") -> np.dtype:
    """`dtype` as a NumPy floating dtype, else `ValueError` (an integer dtype would truncate)."""
    try:
        dt = np.dtype(dtype)
    except TypeError:
        raise ValueError(f"{name} must be a floating dtype, got {dtype!r}") from None
    if not jax.numpy.issubdtype(dt, jax.numpy.floating):
        raise ValueError(f"{name} must be a floating dtype (float32 or float64), got {dt}")
    return dt


# set to 0 to turn the memory checks off (`fits_in_memory`), for a machine whose memory they
# misjudge
MEMORY_CHECK_ENV = "JAXVR_MEMORY_CHECK"


def available_memory(device=None) -> int | None:
    """Bytes of memory a process can have now: on `device` when it is an accelerator (its free
    memory, `memory_stats`: its limit less what is in use), else the host's (Linux
    `MemAvailable`); None where that is unknown."""
    if device is not None and device.platform != "cpu":
        try:
            stats = device.memory_stats() or {}
        except (RuntimeError, NotImplementedError):
            return None
        if "bytes_limit" in stats:
            return int(stats["bytes_limit"]) - int(stats.get("bytes_in_use", 0))
        return None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def fits_in_memory(n_bytes: float, what: str, name: str, *, fraction: float = 0.5,
                   hint: str = "", device=None) -> None:
    """`ValueError` naming `name` when `what` (a request, in words) needs more than `fraction`
    of the memory available now (`available_memory(device)`, the host's by default; half by
    default, for requests whose arrays are copied on their way): said before the arrays are
    allocated, instead of XLA's RESOURCE_EXHAUSTED or the kernel's out-of-memory kill, with
    `hint` (what to change).
    Requests under 64 MiB pass without reading the machine's state (every render asks);
    `JAXVR_MEMORY_CHECK=0` turns the check off."""
    if n_bytes < 2**26 or os.environ.get(MEMORY_CHECK_ENV, "1") == "0":
        return
    avail = available_memory(device)
    if avail is not None and n_bytes > avail * fraction:
        more = f"; {hint}" if hint else ""
        where = "this machine" if device is None or device.platform == "cpu" else str(device)
        raise ValueError(f"{name}: {what} needs about {n_bytes / 2**30:.3g} GiB, and {where} "
                         f"has {avail / 2**30:.3g} GiB available{more} ({MEMORY_CHECK_ENV}=0 "
                         "turns this check off)")
