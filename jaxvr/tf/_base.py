"""The piecewise-constant transfer-function table every parameterisation produces (DESIGN §1).

A table has `R_1 x ... x R_F` bins over the TF domain `[(lo_1, hi_1), ..., (lo_F, hi_F)]`; inside
a bin the extinction `tau >= 0` (per unit world length) and the colour `c in [0, 1]^3` are
constant. Tables store `tau` and the premultiplied `tau * c`.
"""

import abc
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .. import _checks

PARAMETERIZATIONS = ("softplus", "bounded")


def check_domain(domain, ndim: int | None = None) -> tuple[tuple[float, float], ...]:
    """Validate a TF domain `[(lo, hi), ...]` and return it as a tuple of float pairs."""
    try:
        dom = tuple((float(lo), float(hi)) for lo, hi in domain)
    except (TypeError, ValueError) as err:
        raise ValueError(f"domain must be a sequence of (lo, hi) pairs, got {domain!r}") from err
    if not 1 <= len(dom) <= 3:
        raise ValueError(f"domain must have 1, 2 or 3 (lo, hi) pairs, got {len(dom)}")
    if ndim is not None and len(dom) != ndim:
        raise ValueError(f"domain has {len(dom)} pairs but the table has {ndim} dimensions")
    for f, (lo, hi) in enumerate(dom):
        if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
            raise ValueError(f"domain[{f}] = ({lo}, {hi}) must be finite with hi > lo")
    return dom


def check_parameterization(p: str) -> str:
    if p not in PARAMETERIZATIONS:
        raise ValueError(f"parameterization must be one of {PARAMETERIZATIONS}, got {p!r}")
    return p


def inverse_softplus(y):
    """Inverse of `jax.nn.softplus` for `y > 0` (numpy, used at construction time)."""
    y = np.asarray(y, dtype=np.float64)
    return y + np.log(-np.expm1(-y))


def logit(p):
    """Inverse of the logistic sigmoid for `p in (0, 1)` (numpy, used at construction time)."""
    p = np.asarray(p, dtype=np.float64)
    return np.log(p) - np.log1p(-p)


def positive(raw, parameterization: str):
    """Map a raw parameter to a value `>= 0`: softplus, or the identity under explicit bounds."""
    return jax.nn.softplus(raw) if parameterization == "softplus" else raw


def unit_interval(raw, parameterization: str):
    """Map a raw parameter to `[0, 1]`: logistic sigmoid, or the identity under explicit bounds."""
    return jax.nn.sigmoid(raw) if parameterization == "softplus" else raw


def bin_centres(domain, shape) -> list:
    """Bin-centre coordinates per axis: a list of `(R_f,)` numpy float64 arrays."""
    out = []
    for (lo, hi), r in zip(domain, shape, strict=True):
        out.append(lo + (np.arange(r) + 0.5) * (hi - lo) / r)
    return out


class TFTable(eqx.Module):
    """A piecewise-constant TF table: `tau` `(R_1, ..., R_F)` and `tau_c` `(R_1, ..., R_F, 3)`.

    `domain` is static: one `(lo, hi)` pair per field. Values outside the domain are clamped,
    i.e. the TF is extended by its boundary bins.
    """

    tau: Float[Array, "*bins"]
    tau_c: Float[Array, "*bins 3"]
    domain: tuple[tuple[float, float], ...] = eqx.field(static=True)

    def __check_init__(self):
        if self.tau_c.shape != (*self.tau.shape, 3):
            raise ValueError(
                f"tau_c must have shape tau.shape + (3,) = {(*self.tau.shape, 3)}, "
                f"got {self.tau_c.shape}"
            )
        if len(self.domain) != self.tau.ndim:
            raise ValueError(
                f"domain has {len(self.domain)} pairs but tau has {self.tau.ndim} axes"
            )
        check_domain(self.domain, self.tau.ndim)
        if 0 in self.tau.shape:
            raise ValueError(f"tau must have at least one bin per axis, got shape {self.tau.shape}")
        # concrete tables only (inside jit the values are unknown)
        if not _checks.is_tracer(self.tau):
            tau = np.asarray(self.tau)  # one read of each array
            if not np.all(np.isfinite(tau)):
                raise ValueError("tau contains NaN or Inf")
            if np.any(tau < 0):
                raise ValueError("tau must be >= 0 everywhere")
        check_concrete_finite(self.tau_c, "tau_c")

    @property
    def ndim(self) -> int:
        """Number of TF dimensions F."""
        return self.tau.ndim

    @property
    def shape(self) -> tuple[int, ...]:
        """Bins per axis `(R_1, ..., R_F)`."""
        return tuple(self.tau.shape)


class AbstractTF(eqx.Module):
    """A transfer-function parameterisation: anything whose `table()` is a `TFTable` (`tau`
    `(R_1, ..., R_F)`, `tau_c` `(R_1, ..., R_F, 3)`) with `ndim` = F TF dimensions.

    Subclasses are equinox modules, so `jit`, `grad` and `vmap` go through them; their
    `parameterization` is `"softplus"` (unconstrained raw parameters mapped to a valid table) or
    `"bounded"` (raw parameters are the physical values; `bounds()` gives the box for jaxopt).
    """

    @abc.abstractmethod
    def table(self) -> TFTable:
        """The piecewise-constant table `(tau (R...), tau_c (R..., 3))` of this TF."""

    @property
    @abc.abstractmethod
    def ndim(self) -> int:
        """Number of TF dimensions F."""

    def bounded(self) -> "AbstractTF":
        """The same TF with `parameterization="bounded"` (physical values as raw parameters,
        box bounds from `bounds()`), for jaxopt's box-constrained solvers: the same table. A
        bounded TF returns itself; a kind that cannot convert raises `ValueError`."""
        if getattr(self, "parameterization", "bounded") == "bounded":
            return self
        raise ValueError(f"a {type(self).__name__} with parameterization="
                         f"{self.parameterization!r} cannot be converted to 'bounded'")

    @abc.abstractmethod
    def bounds(self) -> tuple["AbstractTF", "AbstractTF"]:
        """`(lower, upper)`: two copies of this module holding elementwise bounds of every array
        parameter (`-inf`/`inf` where unbounded), as jaxopt's box-constrained solvers take them."""


def full_like_tree(module, value_fn):
    """Copy of `module` with every inexact array leaf `x` replaced by `value_fn(x)`."""
    arrays, static = eqx.partition(module, eqx.is_inexact_array)
    filled = jax.tree_util.tree_map(value_fn, arrays)
    return eqx.combine(filled, static)


def as_float_array(x, name: str, dtype=None) -> Array:
    """`x` as a jax float array (float32 for non-float input unless `dtype` is given, which must
    be a floating dtype)."""
    if dtype is not None:
        dtype = _checks.float_dtype(dtype)
    try:
        arr = jnp.asarray(x) if dtype is None else jnp.asarray(x, dtype=dtype)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be an array of numbers, got {x!r}") from err
    if not jnp.issubdtype(arr.dtype, jnp.floating):
        arr = arr.astype(jnp.float32)
    return arr


check_concrete_finite = _checks.finite


def normalize_shape(shape: Sequence[int] | int, ndim: int | None = None,
                    name: str = "resolution") -> tuple[int, ...]:
    """`shape` (an int or a sequence of ints, each >= 1) as a tuple of ints, else `ValueError`
    naming `name`."""
    items = [shape] if np.isscalar(shape) else list(np.atleast_1d(np.asarray(shape, object)))
    if not 1 <= len(items) <= 3:
        raise ValueError(f"{name} must have 1, 2 or 3 entries, got {shape!r}")
    out = tuple(_checks.count(r, f"{name} entries") for r in items)
    if ndim is not None and len(out) != ndim:
        raise ValueError(f"{name} must have {ndim} entries, got {shape!r}")
    return out
