"""The surfaceness TF `chi(s) in [0, 1]` per field (Kraus 2008, Eq. 10)."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._base import (
    as_float_array,
    check_concrete_finite,
    check_domain,
    check_parameterization,
    full_like_tree,
    logit,
    unit_interval,
)


class Surfaceness(eqx.Module):
    """Per-field piecewise-constant surfaceness `chi_f` `(F, R)` and reference gradients `g0`.

    `chi = 0` is plain volume rendering, `chi = 1` full gradient-dependent scaling of the
    extinction (Kraus 2005, paper Eq. 9). `raw_chi` goes through a sigmoid under `"softplus"`,
    and is `chi` itself under `"bounded"`. `g0` `(F,)` (static) is the gradient magnitude at which
    the scaling is neutral (1 in the paper), in the units of the gradient magnitudes passed to
    `preintegrate`.
    """

    raw_chi: Float[Array, "F R"]
    domain: tuple[tuple[float, float], ...] = eqx.field(static=True)
    g0: tuple[float, ...] = eqx.field(static=True)
    parameterization: str = eqx.field(static=True, default="bounded")

    def __init__(self, chi, *, domain, g0=1.0, parameterization="bounded", dtype=None):
        """`chi` `(F, R)` or `(R,)` (one field) with values in [0, 1]; `domain` one `(lo, hi)`
        per field; `g0` a float or one per field."""
        check_parameterization(parameterization)
        chi = as_float_array(chi, "chi", dtype)
        if chi.ndim == 1:
            chi = chi[None]
        if chi.ndim != 2 or not 1 <= chi.shape[0] <= 3 or chi.shape[1] < 1:
            raise ValueError(f"chi must have shape (F, R) or (R,) with F in 1..3 and R >= 1, "
                             f"got {chi.shape}")
        check_concrete_finite(chi, "chi")
        c = np.asarray(chi)
        if np.any(c < 0) or np.any(c > 1):
            raise ValueError("chi must lie in [0, 1]")
        self.domain = check_domain(domain, chi.shape[0])
        try:
            g = np.broadcast_to(np.asarray(g0, np.float64), (chi.shape[0],))
        except (TypeError, ValueError):
            raise ValueError(f"g0 must be one number or one per field ({chi.shape[0]}), got "
                             f"{g0!r}") from None
        if not np.all(np.isfinite(g)) or np.any(g <= 0):
            raise ValueError(f"g0 must be finite and > 0, got {g0}")
        self.g0 = tuple(float(x) for x in g)
        self.parameterization = parameterization
        if parameterization == "softplus":
            chi = jnp.asarray(logit(np.clip(c.astype(np.float64), 1e-6, 1 - 1e-6)), chi.dtype)
        self.raw_chi = chi

    @property
    def ndim(self) -> int:
        """Number of fields F."""
        return self.raw_chi.shape[0]

    def chi(self, s: Float[Array, "*b F"]) -> Float[Array, "*b F"]:
        """`chi_f(s_f)` per field at values `s` `(..., F)`; clamped outside the domain."""
        chi = unit_interval(self.raw_chi, self.parameterization)
        r = chi.shape[1]
        out = []
        for f, (lo, hi) in enumerate(self.domain):
            u = (s[..., f] - lo) * (r / (hi - lo))
            idx = jnp.clip(jnp.floor(u), 0, r - 1).astype(jnp.int32)
            out.append(chi[f][idx])
        return jnp.stack(out, axis=-1)

    def extinction_scale(
        self, s_mid: Float[Array, "*b F"], grad_mag: Float[Array, "*b F"]
    ) -> Float[Array, "*b"]:
        """The factor on the optical depth, paper Eq. 10 (Eq. 9, scaling by `|grad s|` alone, is
        its `chi = 1`), one factor per field multiplied:
        `prod_f (1 - chi_f(s_mid_f) * (1 - |grad s_f| / g0_f))`. Always >= 0 for chi in [0, 1]."""
        chi = self.chi(s_mid)
        g0 = jnp.asarray(self.g0, dtype=grad_mag.dtype).reshape((1,) * (grad_mag.ndim - 1) + (-1,))
        return jnp.prod(1.0 - chi * (1.0 - grad_mag / g0), axis=-1)

    def bounds(self) -> tuple["Surfaceness", "Surfaceness"]:
        """Box bounds `(lower, upper)` for jaxopt, copies whose `raw_chi` `(F, R)` holds the
        bounds: `chi in [0, 1]` (bounded); unbounded (`-inf`, `inf`) under softplus."""
        if self.parameterization == "softplus":
            return (full_like_tree(self, lambda x: jnp.full_like(x, -jnp.inf)),
                    full_like_tree(self, lambda x: jnp.full_like(x, jnp.inf)))
        return (full_like_tree(self, jnp.zeros_like), full_like_tree(self, jnp.ones_like))
