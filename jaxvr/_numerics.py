"""NaN-safe numerical helpers shared by the pre-integration formulas, and the selections
(`select_max`, `select_min`, `select_clip`) that stand for `jnp.maximum`/`minimum`/`clip` on the
camera's path (docs/numerics.md).

Every helper here is safe in value *and* in gradient: where a naive expression would produce a
NaN in a branch that `jnp.where` discards, the input of that branch is first replaced by a
harmless value (the double-`where` trick), so no NaN can leak into reverse-mode gradients.
"""

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float


@jax.custom_jvp
def opacity_from_depth(x: Float[Array, "*b"]) -> Float[Array, "*b"]:
    """Opacity `1 - exp(-x)` of an optical depth `x >= 0`, computed as `-expm1(-x)`.

    In float32, `1 - exp(-x)` is exactly 0 for `x` below about 3e-8; `-expm1(-x)` keeps full
    relative precision down to the smallest normal number. The derivative is `exp(-x)`, given
    explicitly: JAX differentiates `expm1(y)` as `expm1(y) + 1`, which cancels to exactly 0 once
    `exp(-x)` is below one ulp of 1 (x > ~17 in float32, ~37 in float64), so deep segments would
    lose their opacity gradient. Shape is preserved.
    """
    return -jnp.expm1(-x)


@opacity_from_depth.defjvp
def _opacity_from_depth_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    return -jnp.expm1(-x), jnp.exp(-x) * dx


def attenuated_length(x: Float[Array, "*b"]) -> Float[Array, "*b"]:
    """`phi(x) = (1 - exp(-x)) / x`, with `phi(0) = 1`, safe in value and gradient.

    `phi` is the factor that turns the emission of a homogeneous piece into its attenuated
    contribution: a piece of optical depth `x` emitting `tau*c` over length `l` contributes
    `tau*c * l * phi(x)`. Shape is preserved.
    """
    small = x < 1e-3
    xs = jnp.where(small, jnp.ones_like(x), x)
    big = -jnp.expm1(-xs) / xs
    # Taylor series, accurate to < 1e-13 for x < 1e-3, evaluated at 0 where not taken: at a large
    # x its x**3 overflows, and the discarded branch's 0 * inf is a NaN in the gradient
    xt = jnp.where(small, x, jnp.zeros_like(x))
    series = 1.0 - xt / 2.0 + xt * xt / 6.0 - xt * xt * xt / 24.0
    return jnp.where(small, series, big)


def safe_divide(num: Float[Array, "*b"], den: Float[Array, "*b"]) -> Float[Array, "*b"]:
    """`num / den` where `den != 0`, and 0 where `den == 0`; no NaN in value or gradient."""
    zero = den == 0
    den_safe = jnp.where(zero, jnp.ones_like(den), den)
    return jnp.where(zero, jnp.zeros_like(num), num / den_safe)


@jax.custom_jvp
def ratio(num: Float[Array, "*b"], den: Float[Array, "*b"]) -> Float[Array, "*b"]:
    """`num / den` (broadcasting), whose derivative never forms `den**2`.

    JAX differentiates `num / den` through `den**-2`, which overflows (float32: `den` below about
    1e-19) even where the true derivative `(d num - (num / den) d den) / den` is small; at
    `num = 0` the overflow turns into `0 * inf = NaN`. The rule here divides once, at every order.
    """
    return num / den


@ratio.defjvp
def _ratio_jvp(primals, tangents):
    num, den = primals
    d_num, d_den = tangents
    out = ratio(num, den)
    return out, ratio(d_num - out * d_den, den)


def select_max(a, b):
    """`jnp.maximum(a, b)` (broadcast arrays) by a selection, for values that are differentiated.

    `jnp.maximum`, `jnp.minimum` and `jnp.clip` differentiate by comparing an operand for
    equality with the result; XLA may compute a fused operand twice with different rounding, so
    that under `jit` neither operand equals the result and the derivative is silently 0 (a
    jitted camera gradient through the ray-box test came out 4.6x the eager one). A selection's
    derivative follows the one predicate it was computed from. Ties take `b`."""
    return jnp.where(a > b, a, b)


def select_min(a, b):
    """`jnp.minimum(a, b)` by a selection (see `select_max`); ties take `b`."""
    return jnp.where(a < b, a, b)


def select_clip(x, lo, hi):
    """`jnp.clip(x, lo, hi)` by selections (see `select_max`), the same values (`hi` where
    `lo > hi`); `x`, and its derivative, wherever it lies in `[lo, hi]`, ends included."""
    inner = jnp.where(x < lo, lo, x)
    return jnp.where(inner > hi, hi, inner)
