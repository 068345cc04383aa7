"""Pre-integrated opacity and colour of ray segments and of boxes (paper §3, Eq. 1-12).

Three colour formulas, selected by `formula=`:

- `"kraus"` (paper Eq. 8, 11-12): `alpha = 1 - exp(-d * mean tau)`,
  `C = alpha * mean(tau c) / (mean tau + eps)`. Robust: finite where the TF is empty, and it
  converges to the averaged colour as `alpha -> 1`.
- `"engel"` (Engel et al. 2001, paper Eq. 4 and 6): the same `alpha`, `C = d * mean(tau c)`,
  which neglects self-attenuation and grows without bound in `d`.
- `"exact"` (paper Eq. 1-2): the volume-rendering integral with self-attenuation along the
  straight segment from `s_front` to `s_back` in TF space, in closed form for the
  piecewise-constant TF: the segment is split at every bin boundary it crosses and the
  homogeneous pieces are composited analytically.

Means are over the value box (`Delta T / V` of Eq. 11), which for a 1-D segment is
`(T(s_b) - T(s_f)) / (s_b - s_f)` of Eq. 4. jaxvr adds `eps` to the *mean* extinction rather
than to `Delta T`: the two agree up to a rescaling of `eps` by the box volume, but the mean is well
defined for a box of zero width (the point value), so the robustness does not depend on how thin
the box is. `eps` is relative to the table's largest extinction (`IntegralTable.tau_scale`).

Surfaceness (paper Eq. 9-10) scales the optical depth `d * mean tau` by
`Surfaceness.extinction_scale`; the colour uses the same `alpha`, nothing else changes.
"""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from . import _checks
from ._numerics import attenuated_length, opacity_from_depth, ratio
from .integrals import (
    IntegralTable,
    as_integral_table,
    box_mean_planes,
    check_box,
)
from .tf.surfaceness import Surfaceness

FORMULAS = ("kraus", "engel", "exact")
DEFAULT_EPS = 1e-10


def _check_formula(formula: str, allowed=FORMULAS):
    if formula not in allowed:
        raise ValueError(f"formula must be one of {allowed}, got {formula!r}")


def _check_length(d, batch: tuple, name: str = "d"):
    """`d` as an array that broadcasts to the batch shape `batch`; concrete values must be
    finite and >= 0 (a negative length would give a negative opacity)."""
    v = None  # the concrete values, read once
    if not _checks.is_tracer(d):
        try:
            v = np.asarray(d, np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be an array of lengths, got {d!r}") from None
    shape = tuple(np.shape(d))
    try:
        ok = np.broadcast_shapes(shape, batch) == tuple(batch)
    except ValueError:
        ok = False
    if not ok:
        raise ValueError(f"{name} has shape {shape}, which does not broadcast to the batch "
                         f"shape {tuple(batch)}")
    if v is not None:
        if not np.all(np.isfinite(v)) or np.any(v < 0):
            raise ValueError(f"{name} must be finite and >= 0 (segment lengths)")
    return d


def _check_values(table, s_a, s_b, lookup, names):
    """The two value arrays `(..., F)` checked (`check_box`; concrete values finite)."""
    s_a, s_b = jnp.asarray(s_a), jnp.asarray(s_b)
    for s, name in zip((s_a, s_b), names, strict=True):
        if not jnp.issubdtype(s.dtype, jnp.floating):
            raise ValueError(f"{name} must be a float array (the field values), got dtype "
                             f"{s.dtype}")
    check_box(table, s_a, s_b, lookup, names=names)
    _checks.finite(s_a, names[0])
    _checks.finite(s_b, names[1])
    return s_a, s_b


def check_eps(eps):
    """`eps` checked (finite, >= 0) and returned as given: an array stays a dynamic argument."""
    if not _checks.is_tracer(eps):
        _checks.real(eps, "eps", lo=0)
    return eps


def _optical_scale(d, s_mid, surfaceness, gradient, dtype):
    """`d` times the Eq. 10 factor (just `d` without surfaceness)."""
    d = jnp.asarray(d, dtype=dtype)
    if surfaceness is None:
        if gradient is not None:
            raise ValueError("gradient was given without surfaceness")
        return d
    if not isinstance(surfaceness, Surfaceness):
        raise ValueError(f"surfaceness must be a Surfaceness, got {type(surfaceness).__name__}")
    if gradient is None:
        raise ValueError("surfaceness needs gradient= (the gradient magnitude per field, (..., F))")
    gradient = jnp.asarray(gradient, dtype=dtype)
    if gradient.shape[-1:] != s_mid.shape[-1:]:
        raise ValueError(
            f"gradient must have the {s_mid.shape[-1]} fields in its last axis, "
            f"got {gradient.shape}"
        )
    if surfaceness.ndim != s_mid.shape[-1]:
        raise ValueError(
            f"surfaceness has {surfaceness.ndim} fields but the TF has {s_mid.shape[-1]}"
        )
    return d * surfaceness.extinction_scale(s_mid, gradient)


def color_from_means(
    mean: Float[Array, "*b 4"],
    d: Float[Array, "*b"],
    *,
    formula: str = "kraus",
    eps_abs: Float[Array, ""] | float = 0.0,
) -> tuple[Float[Array, "*b 3"], Float[Array, "*b"]]:
    """Opacity and premultiplied colour of a segment of length `d` from the box means
    `(mean tau, mean tau*c)` `(..., 4)`: Eq. 4/11 for `alpha`, Eq. 8/12 (`"kraus"`, with the
    absolute `eps_abs`) or Eq. 6 (`"engel"`) for the colour. Returns `(rgb (..., 3), alpha (...))`.
    """
    _check_formula(formula, ("kraus", "engel"))
    mean = jnp.asarray(mean)
    if mean.ndim < 1 or mean.shape[-1] != 4:
        raise ValueError(f"mean must have shape (..., 4) (mean tau, mean tau*c), got {mean.shape}")
    d = _check_length(d, mean.shape[:-1])
    rgb, alpha = color_planes(mean[..., 0], [mean[..., c] for c in (1, 2, 3)], d,
                               formula=formula, eps_abs=eps_abs)
    return jnp.stack(rgb, axis=-1), alpha


def color_planes(mt, mk, d, *, formula: str = "kraus", eps_abs=0.0):
    """`color_from_means` with one array per channel: `mt` `(...)` mean extinction, `mk` a list
    of 3 arrays `(...)` (mean `tau*c`), `d` `(...)`. Returns `((r, g, b), alpha)`, arrays
    `(...)`. The one place of paper Eq. 3-4/11 (opacity), Eq. 5-6 (Engel) and Eq. 7-8/12 (the
    robust eps-ratio); the means stand for Eq. 3, 5 and 7's integrals over the segment."""
    alpha = opacity_from_depth(d * mt)  # Eq. 4 / Eq. 11
    if formula == "engel":
        return tuple(d * k for k in mk), alpha  # Eq. 6
    # Eq. 8 / Eq. 12 with the robust denominator: alpha / (mean tau + eps) once, then times each
    # channel's mean tau*c. mean tau >= 0, so the denominator is >= eps_abs > 0 and neither value
    # nor gradient can be NaN.
    q = ratio(alpha, mt + eps_abs)
    return tuple(q * k for k in mk), alpha


def absolute_eps(eps, table: IntegralTable, dtype) -> Float[Array, ""]:
    """The absolute `eps` of the eps-ratio: `eps * table.tau_scale`, but when `eps > 0` never
    below the square root of the dtype's smallest normal number (float32 1.1e-19, float64
    1.5e-154). Without a floor a table whose largest tau is below ~1e-28 (float32) underflows
    `eps * tau_scale` to 0 and an empty box's colour is 0 / 0 = NaN; and the floor must be the
    square root, because XLA rewrites the derivative's `(a / b) / b` as `a / (b * b)`, which
    underflows to 0 / 0 for `b` below it. `eps = 0` stays 0 (the literal ratio)."""
    eps = jnp.asarray(eps, dtype)
    scaled = eps * table.tau_scale.astype(dtype)
    floor = jnp.sqrt(jnp.asarray(jnp.finfo(dtype).tiny, dtype))
    return jnp.where(eps > 0, jnp.maximum(scaled, floor), scaled)


def preintegrate_box(
    tf,
    s_min: Float[Array, "*b F"],
    s_max: Float[Array, "*b F"],
    d: Float[Array, "*b"] | float,
    *,
    formula: str = "kraus",
    eps: float = DEFAULT_EPS,
    lookup: str = "linear",
    min_texel: bool = True,
    surfaceness: Surfaceness | None = None,
    gradient: Float[Array, "*b F"] | None = None,
) -> tuple[Float[Array, "*b 3"], Float[Array, "*b"]]:
    """Opacity and colour of a pixel frustum (or any segment) from its value box (Eq. 11-12).

    `tf`: a TF module, a `TFTable` or a prebuilt `IntegralTable` (build it once outside loops).
    `s_min`, `s_max`: `(..., F)` per-field range of the samples; `d` `(...)`: the segment length
    in world units. `formula`: `"kraus"` or `"engel"`. `eps`: relative to the table's largest
    extinction. `lookup`, `min_texel`: see `box_mean`. `surfaceness` with `gradient` (the gradient
    magnitude per field, `(..., F)`) applies Eq. 10 with `chi` at the box centre.
    Returns premultiplied `rgb` `(..., 3)` and `alpha` `(...)`.
    """
    _check_formula(formula, ("kraus", "engel"))
    table = as_integral_table(tf)
    s_min, s_max = _check_values(table, s_min, s_max, lookup, ("s_min", "s_max"))
    d = _check_length(d, np.broadcast_shapes(s_min.shape, s_max.shape)[:-1])
    return _preintegrate_box(table, s_min, s_max, d, formula=formula, eps=check_eps(eps),
                             lookup=lookup, min_texel=min_texel, surfaceness=surfaceness,
                             gradient=gradient)


@eqx.filter_jit
def _preintegrate_box(table, s_min, s_max, d, *, formula, eps, lookup, min_texel, surfaceness,
                      gradient):
    rgb, alpha = preintegrate_box_planes(
        table, s_min, s_max, d, formula=formula, eps_abs=absolute_eps(eps, table, s_min.dtype),
        lookup=lookup, min_texel=min_texel, surfaceness=surfaceness, gradient=gradient)
    return jnp.stack(rgb, axis=-1), alpha


def preintegrate_box_planes(table: IntegralTable, s_min, s_max, d, *, formula, eps_abs, lookup,
                            min_texel, surfaceness=None, gradient=None):
    """`preintegrate_box` for the renderer: the same arguments (`table` an `IntegralTable`,
    `eps_abs` absolute), the colour as separate planes: `((r, g, b), alpha)`, arrays `(...)`."""
    mean = box_mean_planes(table, table.to_bin_planes(s_min), table.to_bin_planes(s_max),
                           lookup=lookup, min_texel=min_texel, channels=table.lookup_channels)
    dt = mean[0].dtype
    d_eff = _optical_scale(d, 0.5 * (s_min + s_max), surfaceness, gradient, dt)
    d_eff = jnp.broadcast_to(d_eff, mean[0].shape)
    return color_planes(mean[0], color_means(table, mean), d_eff, formula=formula,
                         eps_abs=jnp.asarray(eps_abs, dt))


def color_means(table: IntegralTable, mean: tuple) -> list:
    """The three `mean tau*c` planes from the looked-up means `mean` (4 planes; 1 plane, the
    extinction, when `table.constant_color`: then `mean tau*c = colour * mean tau`)."""
    if table.constant_color:
        # loop-invariant: XLA computes this argmax once, outside the renderer's slice loops
        # (seen in the optimised HLO of a view-aligned post render)
        c = table.color().astype(mean[0].dtype)
        return [mean[0] * c[k] for k in range(3)]
    return list(mean[1:])


def preintegrate(
    tf,
    s_front: Float[Array, "*b F"],
    s_back: Float[Array, "*b F"],
    d: Float[Array, "*b"] | float,
    *,
    formula: str = "kraus",
    eps: float = DEFAULT_EPS,
    lookup: str = "linear",
    min_texel: bool = True,
    surfaceness: Surfaceness | None = None,
    gradient: Float[Array, "*b F"] | None = None,
) -> tuple[Float[Array, "*b 3"], Float[Array, "*b"]]:
    """Pre-integrated premultiplied colour `(..., 3)` and opacity `(...)` of ray segments.

    A segment has length `d` (world units, broadcast against the batch), front values `s_front`
    and back values `s_back` `(..., F)` (the F TF fields in the last axis), and the values are
    assumed linear in between. `tf` is a TF module, a `TFTable` or a prebuilt `IntegralTable`.

    - `formula="kraus"` (default): paper Eq. 8 (F = 1) and Eq. 11-12 (F >= 2, over the box
      spanned by front and back values), the robust eps-ratio; `eps` is relative to the table's
      largest extinction (default 1e-10).
    - `formula="engel"`: Eq. 4 and 6 (box version for F >= 2).
    - `formula="exact"`: Eq. 1-2 with self-attenuation along the straight line in TF space,
      in closed form (split at every bin boundary). `eps` and `lookup` do not apply.

    `lookup`: `"linear"` (exact integrals) or `"nearest"` (the paper's GPU lookups, with its
    one-texel minimum width unless `min_texel=False`). `surfaceness` and `gradient` (`(..., F)`
    gradient magnitudes) apply paper Eq. 9-10.
    """
    _check_formula(formula)
    table = as_integral_table(tf)
    s_front, s_back = _check_values(table, s_front, s_back, lookup, ("s_front", "s_back"))
    if s_front.shape != s_back.shape:
        raise ValueError(f"s_front {s_front.shape} and s_back {s_back.shape} must have one shape")
    d = _check_length(d, s_front.shape[:-1])
    return _preintegrate(table, s_front, s_back, d, formula=formula, eps=check_eps(eps),
                         lookup=lookup, min_texel=min_texel, surfaceness=surfaceness,
                         gradient=gradient)


@eqx.filter_jit
def _preintegrate(table, s_front, s_back, d, *, formula, eps, lookup, min_texel, surfaceness,
                  gradient):
    if formula != "exact":
        return _preintegrate_box(
            table, jnp.minimum(s_front, s_back), jnp.maximum(s_front, s_back), d,
            formula=formula, eps=eps, lookup=lookup, min_texel=min_texel,
            surfaceness=surfaceness, gradient=gradient,
        )
    dt = table.table.dtype
    d_eff = _optical_scale(d, 0.5 * (s_front + s_back), surfaceness, gradient, dt)
    d_eff = jnp.broadcast_to(d_eff, s_front.shape[:-1])
    return exact_segment_unchecked(table, s_front, s_back, d_eff)


def exact_segment(
    tf,
    s_front: Float[Array, "*b F"],
    s_back: Float[Array, "*b F"],
    d: Float[Array, "*b"],
    *,
    max_cuts: int | None = None,
) -> tuple[Float[Array, "*b 3"], Float[Array, "*b"]]:
    """Paper Eq. 1-2 in closed form for the piecewise-constant TF (values clamped to the domain).

    The segment `s(w) = (1 - w) s_front + w s_back`, `w in [0, 1]`, is split at the parameters
    where any field crosses an interior bin boundary (at most `sum_f (R_f - 1)` of them); on a
    piece of length `l_j` with constant `tau_j`, `tau_j c_j` and optical depth `x_j = d tau_j l_j`
    the emission is `tau_j c_j d l_j phi(x_j)` (`phi(x) = (1 - e^-x) / x`), attenuated by
    `exp(-sum_{i<j} x_i)`. `s_front`, `s_back` `(..., F)`, `d` `(...)` (world length, broadcast
    against the batch). Returns `(rgb (..., 3), alpha (...))`.

    `max_cuts` (static): consider only the first `max_cuts` boundaries above the lower end on
    each axis instead of all `R_f - 1` (much cheaper for short segments). The result is exact
    only if no segment crosses more than `max_cuts` boundaries on any axis: the caller
    guarantees that (the reference renderer bounds it from the data's largest gradient).
    """
    table = as_integral_table(tf)
    s_front, s_back = _check_values(table, s_front, s_back, "linear", ("s_front", "s_back"))
    if s_front.shape != s_back.shape:
        raise ValueError(f"s_front {s_front.shape} and s_back {s_back.shape} must have one shape")
    d = _check_length(d, s_front.shape[:-1])
    if max_cuts is not None:
        max_cuts = _checks.count(max_cuts, "max_cuts")
    return exact_segment_unchecked(table, s_front, s_back, d, max_cuts=max_cuts)


@eqx.filter_jit
def exact_segment_unchecked(table, s_front, s_back, d, *, max_cuts=None):
    ua, ub = table.to_bins(s_front), table.to_bins(s_back)
    du = ub - ua
    cuts = []
    for a, r in enumerate(table.shape):
        if r < 2:
            continue
        if max_cuts is None or max_cuts >= r - 1:
            k = jnp.arange(1, r, dtype=ua.dtype).reshape((1,) * (ua.ndim - 1) + (-1,))
            interior = True
        else:
            base = jnp.floor(jnp.minimum(ua[..., a], ub[..., a]))[..., None]
            k = base + 1 + jnp.arange(max_cuts, dtype=ua.dtype).reshape(
                (1,) * (ua.ndim - 1) + (-1,))
            interior = (k >= 1) & (k <= r - 1)
        num, dua = k - ua[..., a, None], du[..., a, None]
        # The cut w = num / dua lies in (0, 1) iff num and dua share a sign and |num| < |dua|.
        # Decide that without dividing and divide only there: for a tiny non-zero dua, num / dua
        # and its derivative (~ dua**-2) overflow, and the discarded branch's 0 * inf is a NaN
        # in the gradient. A valid cut has |dua| > |num| >= one ulp of k, so it cannot overflow.
        valid = (num != 0) & ((num > 0) == (dua > 0)) & (jnp.abs(num) < jnp.abs(dua)) & interior
        w = num / jnp.where(valid, dua, jnp.ones_like(dua))
        cuts.append(jnp.where(valid, w, jnp.ones_like(w)))
    batch = ua.shape[:-1]
    zero = jnp.zeros((*batch, 1), ua.dtype)
    one = jnp.ones((*batch, 1), ua.dtype)
    w = jnp.sort(jnp.concatenate([zero, *cuts, one], axis=-1), axis=-1) if cuts else \
        jnp.concatenate([zero, one], axis=-1)
    length = w[..., 1:] - w[..., :-1]  # (..., P)
    mid = 0.5 * (w[..., 1:] + w[..., :-1])
    u_mid = ua[..., None, :] + mid[..., None] * du[..., None, :]  # (..., P, F)
    idx = [jnp.clip(jnp.floor(u_mid[..., a]), 0, r - 1).astype(jnp.int32)
           for a, r in enumerate(table.shape)]
    vals = table.table[tuple(idx)]  # (..., P, 4)
    tau, tau_c = vals[..., 0], vals[..., 1:]
    dl = jnp.asarray(d, ua.dtype)[..., None] * length
    x = dl * tau
    # exclusive sum by shifting, not cumsum(x) - x: behind a deep piece (5e9) the difference
    # cancels to 0 in float32 and the pieces after it were left unattenuated (colour 1.63)
    depth_before = jnp.concatenate(
        [jnp.zeros_like(x[..., :1]), jnp.cumsum(x, axis=-1)[..., :-1]], axis=-1)
    emission = tau_c * (dl * attenuated_length(x) * jnp.exp(-depth_before))[..., None]
    rgb = jnp.sum(emission, axis=-2)
    alpha = opacity_from_depth(jnp.sum(x, axis=-1))
    return rgb, alpha


__all__ = ["FORMULAS", "IntegralTable", "color_from_means", "exact_segment", "preintegrate",
           "preintegrate_box"]
