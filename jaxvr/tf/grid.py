"""Dense-grid transfer function: one free (tau, colour) per bin, in 1, 2 or 3 dimensions."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .. import _checks
from ._base import (
    AbstractTF,
    TFTable,
    as_float_array,
    check_concrete_finite,
    check_domain,
    check_parameterization,
    full_like_tree,
    inverse_softplus,
    logit,
    normalize_shape,
    positive,
    unit_interval,
)


class Grid(AbstractTF):
    """A dense grid TF: raw extinction `(R_1, ..., R_F)` and raw colour `(R_1, ..., R_F, 3)`.

    With `parameterization="softplus"` (the default) the raw arrays are unconstrained and the
    table is `tau = softplus(raw_tau)`, `c = sigmoid(raw_color)`; with `"bounded"` the raw arrays
    *are* `tau` and `c`, valid inside `bounds()` (`tau >= 0`, `0 <= c <= 1`), for jaxopt.
    Build one with `Grid.from_table` or `Grid.constant`.
    """

    raw_tau: Float[Array, "*bins"]
    raw_color: Float[Array, "*bins 3"]
    domain: tuple[tuple[float, float], ...] = eqx.field(static=True)
    parameterization: str = eqx.field(static=True, default="softplus", kw_only=True)

    def __check_init__(self):
        check_parameterization(self.parameterization)
        check_domain(self.domain, self.raw_tau.ndim)
        if 0 in self.raw_tau.shape:
            raise ValueError(f"raw_tau must have at least one bin per axis, got shape "
                             f"{self.raw_tau.shape}")
        for name, x in (("raw_tau", self.raw_tau), ("raw_color", self.raw_color)):
            # NaN only: bounds() holds infinite raw values
            if not _checks.is_tracer(x) and np.any(np.isnan(np.asarray(x))):
                raise ValueError(f"{name} contains NaN")
        if self.raw_color.shape != (*self.raw_tau.shape, 3):
            raise ValueError(
                f"color must have shape {(*self.raw_tau.shape, 3)} (tau's shape + (3,)), "
                f"got {self.raw_color.shape}"
            )

    @classmethod
    def from_table(
        cls,
        tau,
        color,
        *,
        domain,
        parameterization: str = "softplus",
        tau_floor: float = 1e-6,
        dtype=None,
    ) -> "Grid":
        """A grid reproducing the table `tau` `(R_1[, R_2[, R_3]])`, `color` `(..., 3)`.

        `domain` is `[(lo, hi), ...]`, one pair per axis. Under `"softplus"` a zero `tau` cannot
        be represented, so `tau` is floored at `tau_floor` (absolute, per unit length) and
        colours are kept inside `[1e-6, 1 - 1e-6]`; `"bounded"` stores the table exactly.
        `dtype` defaults to `tau`'s float dtype (float32 for non-float input).
        """
        check_parameterization(parameterization)
        if _checks.is_tracer(tau) or _checks.is_tracer(color):
            raise ValueError("Grid.from_table converts concrete tables (with NumPy): inside "
                             "jit/grad/vmap build Grid(raw_tau, raw_color, domain, "
                             "parameterization='bounded') from your arrays instead")
        tau = as_float_array(tau, "tau", dtype)
        color = as_float_array(color, "color", tau.dtype)
        if tau.ndim not in (1, 2, 3) or 0 in tau.shape:
            raise ValueError(f"tau must have 1, 2 or 3 axes of at least one bin, got shape "
                             f"{tau.shape}")
        tau_floor = _checks.real(tau_floor, "tau_floor", lo=0, lo_open=True)
        if color.shape != (*tau.shape, 3):
            raise ValueError(f"color must have shape {(*tau.shape, 3)}, got {color.shape}")
        dom = check_domain(domain, tau.ndim)
        check_concrete_finite(tau, "tau")
        check_concrete_finite(color, "color")
        if np.any(np.asarray(tau) < 0):
            raise ValueError("tau must be >= 0 everywhere")
        c = np.asarray(color)
        if np.any(c < 0) or np.any(c > 1):
            raise ValueError("color must lie in [0, 1]")
        if parameterization == "softplus":
            t = np.maximum(np.asarray(tau, np.float64), tau_floor)
            raw_tau = jnp.asarray(inverse_softplus(t), tau.dtype)
            raw_color = jnp.asarray(logit(np.clip(c.astype(np.float64), 1e-6, 1 - 1e-6)), tau.dtype)
        else:
            raw_tau, raw_color = tau, color
        return cls(raw_tau, raw_color, dom, parameterization=parameterization)

    @classmethod
    def constant(
        cls, shape, *, domain, tau=1.0, color=(1.0, 1.0, 1.0), parameterization="softplus",
        dtype=jnp.float32,
    ) -> "Grid":
        """A grid of `shape` `(R_1[, R_2[, R_3]])` with the same `tau` and `color` in every bin."""
        shape = normalize_shape(shape, name="shape")
        dtype = _checks.float_dtype(dtype)
        if np.shape(tau) != ():
            raise ValueError(f"tau must be one number (every bin's), got shape {np.shape(tau)}")
        if np.shape(color) not in ((), (3,)):
            raise ValueError(f"color must be one RGB triple (3,) or one grey value, got shape "
                             f"{np.shape(color)}")
        t = jnp.full(shape, tau, dtype=dtype)
        c = jnp.broadcast_to(jnp.asarray(color, dtype=dtype), (*shape, 3))
        return cls.from_table(t, c, domain=domain, parameterization=parameterization)

    @property
    def ndim(self) -> int:
        """Number of TF dimensions F."""
        return self.raw_tau.ndim

    @property
    def shape(self) -> tuple[int, ...]:
        """Bins per axis."""
        return tuple(self.raw_tau.shape)

    def table(self) -> TFTable:
        """The table: `tau` `(R...)`, `tau_c` `(R..., 3)`."""
        tau = positive(self.raw_tau, self.parameterization)
        c = unit_interval(self.raw_color, self.parameterization)
        return TFTable(tau, tau[..., None] * c, self.domain)

    def bounded(self) -> "Grid":
        """This grid with `parameterization="bounded"`: tau and colour `(R..., )`, `(R..., 3)`
        as raw parameters, the same table."""
        if self.parameterization == "bounded":
            return self
        return Grid(jax.nn.softplus(self.raw_tau), jax.nn.sigmoid(self.raw_color), self.domain,
                    parameterization="bounded")

    def bounds(self) -> tuple["Grid", "Grid"]:
        """Box bounds for jaxopt: `tau in [0, inf)`, `c in [0, 1]` (bounded); unbounded under
        softplus."""
        if self.parameterization == "softplus":
            return (full_like_tree(self, lambda x: jnp.full_like(x, -jnp.inf)),
                    full_like_tree(self, lambda x: jnp.full_like(x, jnp.inf)))
        p = self.parameterization
        lower = Grid(jnp.zeros_like(self.raw_tau), jnp.zeros_like(self.raw_color), self.domain,
                     parameterization=p)
        upper = Grid(jnp.full_like(self.raw_tau, jnp.inf), jnp.ones_like(self.raw_color),
                     self.domain, parameterization=p)
        return lower, upper
