"""1-D piecewise-linear transfer function from control points, tabulated at bin centres."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._base import (
    AbstractTF,
    TFTable,
    as_float_array,
    bin_centres,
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


class PiecewiseLinear(AbstractTF):
    """`K` control points `(x_k, tau_k, c_k)` joined linearly, constant beyond the end points.

    Trainable positions: under `"softplus"`, `raw_positions` `(K + 1,)` are logits of the gaps
    between `lo`, the points and `hi` (so the points stay ordered and inside the domain); under
    `"bounded"` they are the positions themselves (kept sorted by the caller's bounds). Also
    `raw_tau` `(K,)` and `raw_color` `(K, 3)`. `resolution` (static) is the number of bins.
    """

    raw_positions: Float[Array, " P"]
    raw_tau: Float[Array, " K"]
    raw_color: Float[Array, "K 3"]
    domain: tuple[tuple[float, float], ...] = eqx.field(static=True)
    resolution: int = eqx.field(static=True)
    parameterization: str = eqx.field(static=True, default="softplus")

    def __init__(self, positions, tau, colors, *, domain, resolution=256,
                 parameterization="softplus", dtype=None):
        """`positions` `(K,)` strictly increasing inside the domain, `tau` `(K,)` >= 0,
        `colors` `(K, 3)` in [0, 1]; `domain` `[(lo, hi)]`; `resolution` bins."""
        check_parameterization(parameterization)
        pos = as_float_array(positions, "positions", dtype)
        dt = pos.dtype
        (lo, hi), = check_domain(domain, 1)
        p = np.asarray(pos, np.float64)
        t = np.asarray(tau, np.float64)
        c = np.asarray(colors, np.float64)
        for name, x in (("positions", p), ("tau", t), ("colors", c)):
            check_concrete_finite(x, name)
        k = p.shape[0] if p.ndim == 1 else -1
        if p.ndim != 1 or k < 2:
            raise ValueError(f"positions must have shape (K,) with K >= 2, got {p.shape}")
        if np.any(np.diff(p) <= 0) or p[0] < lo or p[-1] > hi:
            raise ValueError("positions must be strictly increasing and inside the domain")
        if t.shape != (k,) or np.any(t < 0):
            raise ValueError(f"tau must have shape {(k,)} and be >= 0, got {t.shape}")
        if c.shape != (k, 3) or np.any(c < 0) or np.any(c > 1):
            raise ValueError(f"colors must have shape {(k, 3)} with values in [0, 1]")
        self.domain = ((lo, hi),)
        self.resolution = normalize_shape(resolution, 1)[0]
        self.parameterization = parameterization
        if parameterization == "softplus":
            gaps = np.diff(np.concatenate([[lo], p, [hi]]))
            gaps = np.maximum(gaps, 1e-9 * (hi - lo))
            raw_p = np.log(gaps / gaps.sum())
            raw_t = inverse_softplus(np.maximum(t, 1e-6))
            raw_c = logit(np.clip(c, 1e-6, 1 - 1e-6))
        else:
            raw_p, raw_t, raw_c = p, t, c
        self.raw_positions = jnp.asarray(raw_p, dt)
        self.raw_tau = jnp.asarray(raw_t, dt)
        self.raw_color = jnp.asarray(raw_c, dt)

    @property
    def ndim(self) -> int:
        """Always 1."""
        return 1

    def positions(self) -> Float[Array, " K"]:
        """Control-point positions `(K,)` in domain units."""
        if self.parameterization == "bounded":
            return self.raw_positions
        (lo, hi), = self.domain
        frac = jnp.cumsum(jax.nn.softmax(self.raw_positions))[:-1]
        return lo + (hi - lo) * frac

    def table(self) -> TFTable:
        """The table at bin centres: `tau` `(R,)`, `tau_c` `(R, 3)`."""
        x = jnp.asarray(bin_centres(self.domain, (self.resolution,))[0], self.raw_tau.dtype)
        xp = self.positions()
        tau_k = positive(self.raw_tau, self.parameterization)
        c_k = unit_interval(self.raw_color, self.parameterization)
        tau = jnp.interp(x, xp, tau_k)
        c = jnp.stack([jnp.interp(x, xp, c_k[:, i]) for i in range(3)], axis=-1)
        return TFTable(tau, tau[:, None] * c, self.domain)

    def bounded(self) -> "PiecewiseLinear":
        """This TF with `parameterization="bounded"` (positions, tau `(P,)` and colours
        `(P, 3)` as physical values), the same table."""
        if self.parameterization == "bounded":
            return self
        return PiecewiseLinear(np.asarray(self.positions(), np.float64),
                               np.asarray(jax.nn.softplus(self.raw_tau), np.float64),
                               np.asarray(jax.nn.sigmoid(self.raw_color), np.float64),
                               domain=self.domain, resolution=self.resolution,
                               parameterization="bounded", dtype=self.raw_tau.dtype)

    def bounds(self) -> tuple["PiecewiseLinear", "PiecewiseLinear"]:
        """Box bounds for jaxopt (bounded: positions in the domain, tau >= 0, c in [0, 1])."""
        lo = full_like_tree(self, lambda x: jnp.full_like(x, -jnp.inf))
        hi = full_like_tree(self, lambda x: jnp.full_like(x, jnp.inf))
        if self.parameterization == "softplus":
            return lo, hi
        (dlo, dhi), = self.domain
        lo = eqx.tree_at(lambda m: (m.raw_positions, m.raw_tau, m.raw_color), lo,
                         (jnp.full_like(self.raw_positions, dlo), jnp.zeros_like(self.raw_tau),
                          jnp.zeros_like(self.raw_color)))
        hi = eqx.tree_at(lambda m: (m.raw_positions, m.raw_color), hi,
                         (jnp.full_like(self.raw_positions, dhi), jnp.ones_like(self.raw_color)))
        return lo, hi
