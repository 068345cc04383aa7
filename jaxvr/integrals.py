"""Integral functions, summed-area and summed-volume tables, and box integrals (paper §3, §4.1).

For a piecewise-constant TF with `R_1 x ... x R_F` bins, the integral functions `T` and `K`
(paper Eq. 13-14; in 1-D the `T(s)`, `K(s)` of Eq. 4 and 6) are tabulated on the bin *corners*:
an array `(R_1 + 1) x ... x (R_F + 1) x 4` (channel 0: `T`, channels 1-3: `K`), zero on the low
faces. Multilinear interpolation of these corners is the exact integral of the piecewise-constant
TF, for any box.

All coordinates below are *bin coordinates* `u_f = (s_f - lo_f) / (hi_f - lo_f) * R_f`, so a bin
has unit width and a table value integrated over one whole bin is the bin's value.

Precision. The paper's "iteratively summing left and lower neighbours" in float32 accumulates
rounding error linearly in the table size. Here every prefix sum is a tree sum of depth
`ceil(log2 R)` (`prefix_sum`), whose error grows with `log2(R)`; `experiments/sat_precision.py`
measures both against float64 (numbers in docs/numerics.md).

Degenerate boxes. `box_mean` never divides a difference of large corner values by a small box
width: each axis of a box is split into a partial first bin, whole middle bins and a partial last
bin, the partial bins are read directly from the table, and only the whole middle bins come from
prefix sums (for which the width is >= 1). For this `IntegralTable` keeps, besides the full
summed-area table, the tables prefix-summed along every subset of the axes (`2^F` in all, the
empty subset being the TF table itself). The mean over a box of zero width is the point value,
exactly; the cost is `4^F` lookups per box, the same as multilinear interpolation of `2^F` corners.
"""

import itertools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from . import _checks
from .tf._base import AbstractTF, TFTable
from .tf.surfaceness import Surfaceness

LOOKUPS = ("linear", "nearest")
# `prefix_tables` caps extinctions at this fraction of the dtype's largest number, divided by
# the table's corners: room for the sums of every bin and for lengths up to 2^20 world units
EXTINCTION_CAP = 2.0**-20


def prefix_sum(x: Float[Array, "..."], axis: int) -> Float[Array, "..."]:
    """Inclusive tree-summed prefix sum of `x` along `axis` with a zero prepended.

    Shape: `x.shape` with `axis` one longer, e.g. `(R, C)` -> `(R + 1, C)` for `axis=0`.
    Recursive doubling (Hillis-Steele): step `k` adds the partial sums `2^k` entries before, so
    each prefix is a balanced tree of depth `ceil(log2 R)`, and the rounding error is `O(log2 R)`
    ulps of the total instead of the `O(R)` of a running sum. `ceil(log2 R)` shifted adds, which
    XLA fuses: a smaller program than `lax.associative_scan`'s up and down sweeps
    (docs/compile-time.md).
    """
    n = x.shape[axis]
    shift = 1
    while shift < n:
        before = jax.lax.slice_in_dim(x, 0, n - shift, axis=axis)
        pad = [(0, 0)] * x.ndim
        pad[axis] = (shift, 0)
        x = x + jnp.pad(before, pad)
        shift *= 2
    pad = [(0, 0)] * x.ndim
    pad[axis] = (1, 0)
    return jnp.pad(x, pad)


def summed_area_table(values: Float[Array, "*bins C"]) -> Float[Array, "*corners C"]:
    """Summed-area (F = 2) / summed-volume (F = 3) table / integral function (F = 1) over the bin
    corners: `values` `(R_1, ..., R_F, C)` -> `(R_1 + 1, ..., R_F + 1, C)`, zero on the low faces.
    Entry `[i_1, ..., i_F]` is the sum of all bins `< (i_1, ..., i_F)` (paper Eq. 13-14)."""
    out = values
    for axis in range(values.ndim - 1):
        out = prefix_sum(out, axis)
    return out


class IntegralTable(eqx.Module):
    """The integral tables of one TF: `prefix[m]` is the 4-channel table `(tau, tau*c)` summed
    along the axes in bitmask `m` (axis f is bit f): shape `R_f + 1` on summed axes and `R_f` on
    the others, channel last. `prefix[0]` is the TF table itself, `prefix[2^F - 1]` the full
    summed-area table. `tau_scale` is the table's largest `tau` (1 where the table is all zero),
    the scale that `eps` is relative to. `domain` and `shape` are static.

    `constant_color` (static): every bin with `tau > 0` has the same colour, so `tau*c = tau *
    color()` and the renderer looks up the extinction channel alone (a quarter of the table
    reads). `integral_table` sets it from concrete values only, never under a trace: a TF whose
    parameters are traced (`grad`, `jit` over the TF, fitting) keeps the general path.
    """

    prefix: tuple[Float[Array, "..."], ...]
    tau_scale: Float[Array, ""]
    domain: tuple[tuple[float, float], ...] = eqx.field(static=True)
    shape: tuple[int, ...] = eqx.field(static=True)
    constant_color: bool = eqx.field(static=True, default=False, kw_only=True)

    def color(self) -> Float[Array, "3"]:
        """The colour `(3,)` of the bin with the largest `tau` (`tau*c / tau` there; 0 for an
        all-zero table): the TF's colour when `constant_color` is set."""
        flat = self.table.reshape(-1, 4)
        row = flat[jnp.argmax(flat[:, 0])]
        tau = row[0]
        return jnp.where(tau > 0, row[1:] / jnp.where(tau > 0, tau, jnp.ones_like(tau)), 0.0)

    @property
    def ndim(self) -> int:
        """Number of TF dimensions F."""
        return len(self.shape)

    @property
    def table(self) -> Float[Array, "*bins 4"]:
        """The TF table `(R_1, ..., R_F, 4)`: channel 0 `tau`, channels 1-3 `tau*c`."""
        return self.prefix[0]

    @property
    def sat(self) -> Float[Array, "*corners 4"]:
        """The full summed-area table `(R_1 + 1, ..., R_F + 1, 4)`."""
        return self.prefix[-1]

    def to_bins(self, s: Float[Array, "*b F"]) -> Float[Array, "*b F"]:
        """Bin coordinates `u_f = (s_f - lo_f) / (hi_f - lo_f) * R_f` of values `s` `(..., F)`."""
        lo = _per_field([d[0] for d in self.domain], s)
        scale = _per_field(
            [r / (d[1] - d[0]) for d, r in zip(self.domain, self.shape, strict=True)], s
        )
        return (s - lo) * scale

    def to_bin_planes(self, s: Float[Array, "*b F"]) -> list[Float[Array, "*b"]]:
        """`to_bins` as a list of F arrays `(...)`, one per field (the renderer's form)."""
        u = self.to_bins(s)
        return [u[..., a] for a in range(self.ndim)]

    @property
    def lookup_channels(self) -> int:
        """The table channels a lookup needs: 1 (the extinction) with `constant_color`, else 4."""
        return 1 if self.constant_color else 4


def _per_field(values, like: Array) -> Array:
    """Per-field constants `(F,)` shaped `(1, ..., 1, F)` to broadcast against `like` `(..., F)`."""
    return jnp.asarray(values, dtype=like.dtype).reshape((1,) * (like.ndim - 1) + (-1,))


def integral_table(tf: AbstractTF | TFTable) -> IntegralTable:
    """Build the `IntegralTable` of a TF or a `TFTable` (bins `(R_1, ..., R_F)`): all `2^F`
    prefix tables, from the TF table `(R_1, ..., R_F, 4)` to the summed-area table
    `(R_1 + 1, ..., R_F + 1, 4)`."""
    t = tf.table() if isinstance(tf, AbstractTF) else tf
    if not isinstance(t, TFTable):
        raise ValueError(f"tf must be a transfer function or a TFTable, got {type(tf).__name__}")
    prefix, scale = prefix_tables(t.tau, t.tau_c)
    return IntegralTable(prefix, scale, t.domain, t.shape,
                         constant_color=_has_constant_color(t.tau, t.tau_c))


@jax.jit
def prefix_tables(tau, tau_c):
    """The `2^F` prefix tables of `(tau, tau*c)` and the extinction scale `max(tau)` (1 where
    all zero). Jitted: called eagerly (a TF handed to `render` outside `jit`), the pairwise
    prefix sums dispatched op by op took 1.7 ms for a 64-bin 1-D table and 8 ms for 64^2 bins,
    a quarter of a 256^2 shear-warp render (ad hoc).

    Extinctions above `EXTINCTION_CAP` of the dtype's largest number (per table corner) are
    lowered to it, their `tau*c` with them: the summed tables and the optical depths then stay
    finite, where a tau near the float32 maximum overflowed them to Inf and the renders to NaN.
    Such a bin is opaque over any length above 1e-20 world units either way; below the cap the
    tables are unchanged, bit for bit."""
    cap = jnp.finfo(tau.dtype).max * EXTINCTION_CAP / math.prod(r + 1 for r in tau.shape)
    over = tau > cap
    tau_c = tau_c * jnp.where(over, cap / jnp.where(over, tau, 1.0), 1.0)[..., None]
    tau = jnp.where(over, cap, tau)
    values = jnp.concatenate([tau[..., None], tau_c], axis=-1)
    f = tau.ndim
    prefix = []
    for mask in range(2**f):
        out = values
        for axis in range(f):
            if mask >> axis & 1:
                out = prefix_sum(out, axis)
        prefix.append(out)
    tmax = jax.lax.stop_gradient(jnp.max(tau))
    return tuple(prefix), jnp.where(tmax > 0, tmax, jnp.ones_like(tmax))


def _has_constant_color(tau, tau_c, rtol: float = 1e-6) -> bool:
    """Whether concrete `tau` `(*bins)` and `tau_c` `(*bins, 3)` have one colour wherever
    `tau > 0`: `|tau*c - tau * c_0| <= rtol * max(tau*c)` with `c_0` the colour of the densest
    bin. False for traced values (the answer must be known at trace time)."""
    if _checks.is_tracer(tau) or _checks.is_tracer(tau_c):
        return False
    tau, tau_c = np.asarray(tau, np.float64), np.asarray(tau_c, np.float64)
    if not np.any(tau > 0):
        return True
    i = np.unravel_index(np.argmax(tau), tau.shape)
    c0 = tau_c[i] / tau[i]
    err = np.max(np.abs(tau_c - tau[..., None] * c0))
    return bool(err <= rtol * max(float(np.max(np.abs(tau_c))), 1e-300))


def as_integral_table(tf) -> IntegralTable:
    """`tf` (a TF module, a `TFTable` or an `IntegralTable`) as an `IntegralTable`; a
    `ValueError` naming `tf` for anything else."""
    if isinstance(tf, IntegralTable):
        return tf
    if isinstance(tf, (AbstractTF, TFTable)):
        return integral_table(tf)
    raise ValueError(f"tf must be a transfer function, TFTable or IntegralTable, got "
                     f"{type(tf).__name__}")


def check_fields(volume, table, surfaceness) -> None:
    """`ValueError` unless the integral table (or TF) and `surfaceness` (a `Surfaceness` or
    None) have as many fields as `volume` (the one rule for `render`, `render_reference` and
    `fit`)."""
    if table.ndim != volume.n_fields:
        raise ValueError(f"tf has {table.ndim} dimensions but the volume has "
                         f"{volume.n_fields} fields")
    if surfaceness is None:
        return
    if not isinstance(surfaceness, Surfaceness):
        raise ValueError(f"surfaceness must be a jaxvr.Surfaceness or None, got "
                         f"{type(surfaceness).__name__}")
    if surfaceness.ndim != volume.n_fields:
        raise ValueError(f"surfaceness has {surfaceness.ndim} fields, the volume "
                         f"{volume.n_fields}")


def _gather(arr: Array, idx: list) -> Array:
    """`arr[idx_1, ..., idx_F, :]` for integer index arrays of one broadcast shape."""
    return arr[tuple(idx)]


def gather_planes(arr: Array, idx: list) -> tuple[Array, ...]:
    """The channels of `arr[idx_1, ..., idx_F, :]` as separate arrays, one scalar gather per
    channel: the renderer keeps channels apart, since XLA on CPU computes with a channel-last
    `(..., 4)` array and its broadcasts several times slower than with four separate planes; and
    XLA on CPU fuses scalar gathers into the loop that consumes them, while a gather of whole
    rows becomes a kernel of its own whose result goes through memory (2-D frustum 1.75x faster
    view-aligned, 2.2x object-aligned in Table 1, images bit-equal; docs/per-sample.md).

    Derivatives take the other layout (`_gather_planes_rows`): the tangent reads whole rows, so
    that reverse mode, the tangent's transpose, scatter-adds one row per read instead of one
    scalar per channel (a 2-D TF's gradient in 0.83-0.85x the time, docs/per-sample.md)."""
    return _gather_planes_rows(arr, tuple(idx))


def scalar_reads(arr: Array, idx: tuple) -> tuple[Array, ...]:
    """`arr[idx_1, ..., idx_F, c]` for each channel `c`: `C` arrays `(...)`, one scalar gather
    each (differentiated as such when called directly)."""
    return tuple(arr[..., c][idx] for c in range(arr.shape[-1]))


_gather_planes_rows = jax.custom_jvp(scalar_reads)


@_gather_planes_rows.defjvp
def _gather_planes_rows_jvp(primals, tangents):
    arr, idx = primals
    rows = tangents[0][idx]  # (..., C): one row gather, transposed to one row scatter-add
    return scalar_reads(arr, idx), tuple(rows[..., c] for c in range(arr.shape[-1]))


def _axpy(out, w, planes):
    """`out + w * planes`, channel by channel (`out` may be 0.0)."""
    if isinstance(out, float):
        return tuple(w * p for p in planes)
    return tuple(o + w * p for o, p in zip(out, planes, strict=True))


def _multilinear(sat: Array, u: Float[Array, "*b F"]) -> Float[Array, "*b C"]:
    """Multilinear interpolation of corner table `sat` at corner coordinates `u` (clamped to
    `[0, R_f]`): `2^F` corner reads."""
    f = u.shape[-1]
    i0, t = [], []
    for a in range(f):
        r = sat.shape[a] - 1
        ua = jnp.clip(u[..., a], 0, r)
        fl = jnp.clip(jnp.floor(ua), 0, r - 1)
        i0.append(fl.astype(jnp.int32))
        t.append(ua - fl)
    out = 0.0
    for corner in itertools.product((0, 1), repeat=f):
        w = 1.0
        for a, c in enumerate(corner):
            w = w * (t[a] if c else 1.0 - t[a])
        out = out + w[..., None] * _gather(sat, [i0[a] + c for a, c in enumerate(corner)])
    return out


def _inclusion_exclusion(corner_value, lo, hi, f: int):
    """Paper Fig. 1: the box sum is the signed sum of a corner function over the `2^F` corners
    (sign `(-1)^(number of low coordinates)`)."""
    out = 0.0
    for corner in itertools.product((0, 1), repeat=f):
        sign = (-1) ** (f - sum(corner))
        v = corner_value([hi[a] if c else lo[a] for a, c in enumerate(corner)])
        out = _axpy(out, float(sign), v) if isinstance(v, tuple) else out + sign * v
    return out


@eqx.filter_jit
def box_integral(
    tf, s_lo: Float[Array, "*b F"], s_hi: Float[Array, "*b F"], *, lookup: str = "linear"
) -> Float[Array, "*b 4"]:
    """Integral of `(tau, tau*c)` over the box `[s_lo, s_hi]` in *bin units* (one whole bin
    contributes its value), by inclusion-exclusion over the `2^F` corners of the summed-area table
    (paper Fig. 1, Eq. 11-12 numerators and denominators).

    `s_lo`, `s_hi`: `(..., F)` TF-domain values, clipped to the domain. `lookup="linear"`
    interpolates the corner table multilinearly (exact for the piecewise-constant TF);
    `"nearest"` rounds each corner to the nearest table corner, as the paper's GPU did.
    Returns `(..., 4)`: `Delta T` then `Delta K`.
    """
    table, ulo, uhi = _box_in_bins(tf, s_lo, s_hi, lookup)
    if lookup == "nearest":
        ulo = [_snap(x, r) for x, r in zip(ulo, table.shape, strict=True)]
        uhi = [_snap(x, r) for x, r in zip(uhi, table.shape, strict=True)]

    def corner(c):
        return _multilinear(table.sat, jnp.stack(c, axis=-1))

    return _inclusion_exclusion(corner, ulo, uhi, table.ndim)


def _box_in_bins(tf, s_lo, s_hi, lookup: str):
    """The integral table of `tf` and the box corners in bin coordinates (lists of F arrays
    `(...)`), after `check_box` (shared by the box functions)."""
    table = as_integral_table(tf)
    check_box(table, s_lo, s_hi, lookup)
    return table, table.to_bin_planes(s_lo), table.to_bin_planes(s_hi)


def check_box(table: IntegralTable, s_lo, s_hi, lookup: str, names=("s_lo", "s_hi")) -> None:
    """Raise `ValueError` unless both box corners `(..., F)` have the table's F fields in their
    last axis and `lookup` is one of `LOOKUPS`."""
    _check_points(table, s_lo, names[0])
    _check_points(table, s_hi, names[1])
    try:
        np.broadcast_shapes(s_lo.shape, s_hi.shape)
    except ValueError:
        raise ValueError(f"{names[0]} {s_lo.shape} and {names[1]} {s_hi.shape} do not "
                         "broadcast to one shape") from None
    if lookup not in LOOKUPS:
        raise ValueError(f"lookup must be one of {LOOKUPS}, got {lookup!r}")


def _snap(u, r: int):
    """Bin coordinate `u` of one axis rounded to the nearest of the `r + 1` table corners."""
    return jnp.round(jnp.clip(u, 0, r))


def _check_points(table: IntegralTable, s, name: str):
    if s.ndim < 1 or s.shape[-1] != table.ndim:
        raise ValueError(
            f"{name} must have the {table.ndim} TF fields in its last axis, got shape {s.shape}"
        )


@eqx.filter_jit
def box_mean(
    tf,
    s_lo: Float[Array, "*b F"],
    s_hi: Float[Array, "*b F"],
    *,
    lookup: str = "linear",
    min_texel: bool = True,
) -> Float[Array, "*b 4"]:
    """Mean of `(tau, tau*c)` over the box `[s_lo, s_hi]` (`Delta T / V` and `Delta K / V` of
    paper Eq. 11-12), `(..., F)` values -> `(..., 4)`.

    `lookup="linear"`: exact for the piecewise-constant TF, values outside the domain are clamped
    (the TF is extended by its boundary bins), and a box of zero width on any axis gives the point
    value on that axis exactly (see the module notes: no large differences are divided by small
    widths). `lookup="nearest"`: the paper's GPU path (§4.1): box corners are rounded to table
    corners, and with `min_texel=True` the upper corner is kept at least one texel above the lower
    one ("adding the missing distance"); `min_texel=False` reproduces the failure the paper
    guards against (a box narrower than a texel averages to 0 or to twice the value).
    `s_lo <= s_hi` is not required: each axis is sorted first.
    """
    table, u1, u2 = _box_in_bins(tf, s_lo, s_hi, lookup)
    return jnp.stack(box_mean_planes(table, u1, u2, lookup=lookup, min_texel=min_texel), axis=-1)


def box_mean_planes(table: IntegralTable, u1: list, u2: list, *, lookup: str = "linear",
                    min_texel: bool = True, channels: int = 4) -> tuple[Array, ...]:
    """`box_mean` on bin coordinates, one array per field in and per channel out: box corners
    `u1`, `u2` (lists of F arrays `(...)`, in either order per axis) -> `(mean tau, mean tau*c_r,
    mean tau*c_g, mean tau*c_b)`, four arrays `(...)`, or the first `channels` of them (1: the
    extinction alone). The renderer's form (no channel axis)."""
    ulo = [jnp.minimum(a, b) for a, b in zip(u1, u2, strict=True)]
    uhi = [jnp.maximum(a, b) for a, b in zip(u1, u2, strict=True)]
    if lookup == "nearest":
        return _box_mean_nearest(table, ulo, uhi, min_texel, channels)
    return _box_mean_linear(table, ulo, uhi, channels)


def _box_mean_nearest(table: IntegralTable, ulo: list, uhi: list, min_texel: bool,
                      channels: int = 4):
    """The box mean read at the nearest table corners (paper §4.1, the GPU path): `ulo`, `uhi`
    the box's low/high corners in bin units, `F` arrays `(...)`, each rounded to a corner; with
    `min_texel` the box is widened to at least one texel per axis (the paper's minimum width),
    else it keeps its true widths, and a zero-width box has mean 0. Returns `channels` arrays
    `(...)`."""
    f = table.ndim
    lo = [_snap(x, r) for x, r in zip(ulo, table.shape, strict=True)]
    hi = [_snap(x, r) for x, r in zip(uhi, table.shape, strict=True)]
    if min_texel:
        lo = [jnp.minimum(x, r - 1) for x, r in zip(lo, table.shape, strict=True)]
        hi = [jnp.maximum(h, x + 1) for h, x in zip(hi, lo, strict=True)]
        widths = [h - x for h, x in zip(hi, lo, strict=True)]
    else:
        widths = [jnp.clip(h, 0, r) - jnp.clip(x, 0, r)
                  for x, h, r in zip(ulo, uhi, table.shape, strict=True)]
    vol = widths[0]
    for w in widths[1:]:
        vol = vol * w

    def corner(c):
        return gather_planes(table.sat[..., :channels], [x.astype(jnp.int32) for x in c])

    total = _inclusion_exclusion(corner, lo, hi, f)
    zero = vol == 0
    inv = jnp.where(zero, jnp.zeros_like(vol), 1.0 / jnp.where(zero, jnp.ones_like(vol), vol))
    return tuple(t * inv for t in total)


def _axis_pieces(ulo, uhi, r: int):
    """Split `[ulo, uhi]` (bin units, one axis) into a first partial bin `i0`, whole bins
    `[i0 + 1, i1)` and a last partial bin `i1`, with weights that sum to 1 (mean weights).

    Out-of-domain parts belong to the boundary bins. Within one bin the weights are (1, 0, 0)
    whatever the width, which is what makes a zero-width box exact.
    """
    dt = ulo.dtype
    i0 = jnp.clip(jnp.floor(ulo), 0, r - 1)
    i1 = jnp.clip(jnp.floor(uhi), 0, r - 1)
    same = i0 == i1
    w_first = i0 + 1 - ulo
    w_last = uhi - i1
    n_mid = i1 - i0 - 1
    width = w_first + n_mid + w_last
    inv = 1.0 / jnp.where(same, jnp.ones_like(width), width)  # one division, 3 weights
    one, zero = jnp.ones_like(ulo), jnp.zeros_like(ulo)
    m_first = jnp.where(same, one, w_first * inv)
    m_mid = jnp.where(same, zero, inv)
    m_last = jnp.where(same, zero, w_last * inv)
    ints = (i0.astype(jnp.int32), i1.astype(jnp.int32))
    del dt
    return ints, (m_first, m_mid, m_last)


def _box_mean_linear(table: IntegralTable, ulo: list, uhi: list, channels: int = 4):
    f = table.ndim
    idx, weights = [], []
    for a in range(f):
        ints, ws = _axis_pieces(ulo[a], uhi[a], table.shape[a])
        idx.append(ints)
        weights.append(ws)
    out = 0.0
    for pieces in itertools.product((0, 1, 2), repeat=f):
        mask = sum(1 << a for a, p in enumerate(pieces) if p == 1)
        arr = table.prefix[mask][..., :channels]
        w = 1.0
        for a, p in enumerate(pieces):
            w = w * weights[a][p]
        span_axes = [a for a, p in enumerate(pieces) if p == 1]
        val = 0.0
        # Inclusion-exclusion over the span axes: sum of bins [i0 + 1, i1) = P[i1] - P[i0 + 1].
        for signs in itertools.product((0, 1), repeat=len(span_axes)):
            ix, sign = [], 1
            for a, p in enumerate(pieces):
                i0, i1 = idx[a]
                if p == 0:
                    ix.append(i0)
                elif p == 2:
                    ix.append(i1)
                else:
                    hi = signs[span_axes.index(a)]
                    ix.append(i1 if hi else i0 + 1)
                    sign = sign if hi else -sign
            val = _axpy(val, float(sign), gather_planes(arr, ix))
        out = _axpy(out, w, val)
    return out


def point_value(
    tf, s: Float[Array, "*b F"], *, interpolation: str = "nearest"
) -> Float[Array, "*b 4"]:
    """`(tau, tau*c)` of the TF at values `s` `(..., F)` -> `(..., 4)`: the bin's value
    (`"nearest"`, the piecewise-constant TF itself) or multilinear interpolation between bin
    centres (`"linear"`, post-classification with a filtered lookup table). Clamped outside the
    domain."""
    table = as_integral_table(tf)
    _check_points(table, s, "s")
    if interpolation not in ("nearest", "linear"):
        raise ValueError(f"interpolation must be 'nearest' or 'linear', got {interpolation!r}")
    return jnp.stack(point_value_planes(table, table.to_bin_planes(s),
                                        interpolation=interpolation), axis=-1)


def point_value_planes(table: IntegralTable, u: list, *, interpolation: str = "nearest",
                       channels: int = 4) -> tuple[Array, ...]:
    """`point_value` on bin coordinates `u` (a list of F arrays `(...)`), one array `(...)` per
    channel: `(tau, tau*c_r, tau*c_g, tau*c_b)`, or only the first `channels` of them (1: the
    extinction alone). The renderer's form (no channel axis)."""
    if interpolation == "nearest":
        idx = [jnp.clip(jnp.floor(x), 0, r - 1).astype(jnp.int32)
               for x, r in zip(u, table.shape, strict=True)]
        return gather_planes(table.table[..., :channels], idx)
    # bin centres sit at u = i + 1/2: interpolate the bin table at u - 1/2 (clamped at the ends)
    f = table.ndim
    i0, t = [], []
    for a, r in enumerate(table.shape):
        ua = jnp.clip(u[a] - 0.5, 0, r - 1)
        fl = jnp.clip(jnp.floor(ua), 0, max(r - 2, 0))
        i0.append(fl.astype(jnp.int32))
        t.append(ua - fl)
    out = 0.0
    for corner in itertools.product((0, 1), repeat=f):
        w = 1.0
        idx = []
        for a, c in enumerate(corner):
            w = w * (t[a] if c else 1.0 - t[a])
            idx.append(jnp.minimum(i0[a] + c, table.shape[a] - 1))
        out = _axpy(out, w, gather_planes(table.table[..., :channels], idx))
    return out
