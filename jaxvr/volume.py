"""The volume: `F` scalar fields (F = 1, 2 or 3) on one regular grid (DESIGN §1).

Arrays are `(nz, ny, nx)`; the world position of voxel `(k, j, i)` is
`origin + (i·sx, j·sy, k·sz)`. Values between voxel centres are trilinear. The renderable domain
is the box spanned by the voxel centres, `[origin, origin + ((nx-1)·sx, (ny-1)·sy, (nz-1)·sz)]`.

Dtypes: floating fields keep the caller's dtype (float32 stays float32, float64 stays float64);
integer and boolean fields are converted to float32. Nothing in this module upcasts.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float

from . import _checks

__all__ = ["Volume"]

_MAX_FIELDS = 3


def _float_dtype(x) -> jnp.dtype:
    """The dtype a field is stored in: its own floating dtype, else float32."""
    dt = np.dtype(x.dtype)
    if np.issubdtype(dt, np.complexfloating):
        raise ValueError(f"fields: complex dtype {dt} is not supported; pass real values")
    if np.issubdtype(dt, np.floating):
        return dt
    if np.issubdtype(dt, np.integer) or np.issubdtype(dt, np.bool_):
        return np.dtype(np.float32)
    raise ValueError(f"fields: dtype {dt} is not numeric")


def _as_field_array(x, dtype=None):
    """`x` in `dtype` (default: its own float dtype, or float32 for integers).

    NumPy input stays NumPy (converted once, later); JAX input stays JAX.
    """
    if not hasattr(x, "dtype"):
        x = np.asarray(x)
    target = _float_dtype(x) if dtype is None else np.dtype(dtype)
    if isinstance(x, np.ndarray):
        return x.astype(target, copy=False)
    return x if np.dtype(x.dtype) == target else x.astype(target)


@jax.jit
def _count_non_finite(x: Array) -> Array:
    return jnp.sum(~jnp.isfinite(x))


def _triple(value, name: str, *, positive: bool) -> tuple[float, float, float]:
    try:
        vals = tuple(float(v) for v in value)
    except TypeError as e:
        raise ValueError(f"{name} must be a sequence of 3 numbers (x, y, z); got {value!r}") from e
    if len(vals) != 3:
        raise ValueError(f"{name} must have 3 entries (x, y, z); got {len(vals)}: {value!r}")
    if not all(math.isfinite(v) for v in vals):
        raise ValueError(f"{name} must be finite; got {vals}")
    if positive and not all(v > 0 for v in vals):
        raise ValueError(f"{name} must be > 0 on every axis; got {vals}")
    return vals


def _stack_fields(fields) -> Array:
    """One `(F, nz, ny, nx)` array from an array or a sequence of equal-shape 3-D arrays."""
    if isinstance(fields, (list, tuple)):
        if not 1 <= len(fields) <= _MAX_FIELDS:
            raise ValueError(
                f"fields: expected 1 to {_MAX_FIELDS} arrays, got a sequence of {len(fields)}"
            )
        arrays = [f if hasattr(f, "dtype") else np.asarray(f) for f in fields]
        for idx, a in enumerate(arrays):
            if a.ndim != 3:
                raise ValueError(
                    f"fields[{idx}] must be a 3-D array (nz, ny, nx); got shape {tuple(a.shape)}"
                )
            if a.shape != arrays[0].shape:
                raise ValueError(
                    f"fields[{idx}] has shape {tuple(a.shape)} but fields[0] has shape "
                    f"{tuple(arrays[0].shape)}; all fields must share one grid"
                )
        dtype = _float_dtype(arrays[0])
        converted = [_as_field_array(a, dtype) for a in arrays]
        if all(isinstance(a, np.ndarray) for a in converted):
            return np.stack(converted)
        return jnp.stack([jnp.asarray(a) for a in converted])
    if not hasattr(fields, "dtype"):
        fields = np.asarray(fields)
    if fields.ndim == 3:
        return _as_field_array(fields)[None]
    if fields.ndim == 4:
        if not 1 <= fields.shape[0] <= _MAX_FIELDS:
            raise ValueError(
                f"fields: a stacked array must be (F, nz, ny, nx) with F in 1..{_MAX_FIELDS}; "
                f"got shape {tuple(fields.shape)}"
            )
        return _as_field_array(fields)
    raise ValueError(
        "fields must be (nz, ny, nx), (F, nz, ny, nx) or a sequence of (nz, ny, nx) arrays; "
        f"got shape {tuple(fields.shape)}"
    )


def _safe_norm3(a: Array, b: Array, c: Array) -> Array:
    """`sqrt(a² + b² + c²)` with a finite (zero) derivative where the norm is 0, scaled by the
    largest component so that the squares neither overflow (components above ~1e19 in float32)
    nor underflow."""
    # the scale is held constant under differentiation: the norm is homogeneous of degree 1 in
    # it, so the derivative is exact, and no ms**-2 (infinite for ms < ~1e-19 in float32) forms
    m = jax.lax.stop_gradient(jnp.maximum(jnp.maximum(jnp.abs(a), jnp.abs(b)), jnp.abs(c)))
    positive = m > 0
    ms = jnp.where(positive, m, 1)
    a, b, c = a / ms, b / ms, c / ms
    s = jnp.where(positive, a * a + b * b + c * c, 1)  # sqrt's derivative is infinite at 0
    return jnp.where(positive, ms * jnp.sqrt(s), 0)


def _derivative(f: Array, axis: int, h: float) -> Array:
    """df/dx along `axis` of a 3-D array: central differences inside, one-sided at the faces."""
    n = f.shape[axis]

    def sl(start, stop):
        idx = [slice(None)] * f.ndim
        idx[axis] = slice(start, stop)
        return f[tuple(idx)]

    first = (sl(1, 2) - sl(0, 1)) / h
    last = (sl(n - 1, n) - sl(n - 2, n - 1)) / h
    inner = (sl(2, n) - sl(0, n - 2)) / (2 * h)
    return jnp.concatenate([first, inner, last], axis=axis)


@functools.partial(jax.jit, static_argnames=("spacing",))
def _gradient_magnitude(f: Array, spacing: tuple[float, float, float]) -> Array:
    sx, sy, sz = spacing
    return _safe_norm3(_derivative(f, 2, sx), _derivative(f, 1, sy), _derivative(f, 0, sz))


@functools.partial(jax.jit, static_argnames=("origin", "spacing"))
def trilinear(
    fields: Array,
    p: Array,
    origin: tuple[float, float, float],
    spacing: tuple[float, float, float],
) -> Array:
    """Trilinear gather of `fields` `(F, nz, ny, nx)` at world points `(..., 3)` -> `(..., F)`."""
    nz, ny, nx = fields.shape[1:]
    lower, weights = [], []
    for axis, n in ((0, nx), (1, ny), (2, nz)):
        u = jnp.clip((p[..., axis] - origin[axis]) / spacing[axis], 0, n - 1)
        i0 = jnp.clip(jnp.floor(u).astype(jnp.int32), 0, n - 2)
        lower.append(i0)
        weights.append((u - i0.astype(u.dtype))[..., None])
    i0, j0, k0 = lower
    i1, j1, k1 = i0 + 1, j0 + 1, k0 + 1
    tx, ty, tz = weights

    def at(k, j, i):
        return jnp.moveaxis(fields[:, k, j, i], 0, -1)

    def lerp(a, b, t):
        return (1 - t) * a + t * b

    c00 = lerp(at(k0, j0, i0), at(k0, j0, i1), tx)
    c01 = lerp(at(k0, j1, i0), at(k0, j1, i1), tx)
    c10 = lerp(at(k1, j0, i0), at(k1, j0, i1), tx)
    c11 = lerp(at(k1, j1, i0), at(k1, j1, i1), tx)
    return lerp(lerp(c00, c01, ty), lerp(c10, c11, ty), tz)


class Volume(eqx.Module):
    """`F` scalar fields (F = 1, 2 or 3) on one regular grid.

    Attributes:
        fields: `Float[Array, "F nz ny nx"]`, the field values at the voxel centres.
        spacing: static `(sx, sy, sz)`, world distance between neighbouring voxel centres.
        origin: static `(x, y, z)`, world position of voxel `(0, 0, 0)`.
        names: static, one name per field.

    Construct with `Volume(fields, *, spacing=(1, 1, 1), origin=(0, 0, 0), names=None)`, where
    `fields` is one `(nz, ny, nx)` array, a stacked `(F, nz, ny, nx)` array, or a sequence of
    equal-shape `(nz, ny, nx)` arrays (NumPy or JAX). Floating values keep their dtype (in a
    sequence, every field is cast to the dtype of the first); integer values become float32.
    Every grid dimension must be >= 2. Concrete values must be finite (the check is skipped for
    tracers, i.e. when a `Volume` is built inside `jit`/`vmap`). Default names are
    `("field0", "field1", ...)`.

    Invalid input raises `ValueError` naming the argument and the offending shape or value.
    """

    fields: Float[Array, "F nz ny nx"]
    spacing: tuple[float, float, float] = eqx.field(static=True)
    origin: tuple[float, float, float] = eqx.field(static=True)
    names: tuple[str, ...] = eqx.field(static=True)

    def __init__(
        self,
        fields: ArrayLike | Sequence[ArrayLike],
        *,
        spacing: Sequence[float] = (1.0, 1.0, 1.0),
        origin: Sequence[float] = (0.0, 0.0, 0.0),
        names: Sequence[str] | None = None,
    ):
        arr = _stack_fields(fields)
        if any(n < 2 for n in arr.shape[1:]):
            raise ValueError(
                "fields: every grid dimension (nz, ny, nx) must be >= 2; "
                f"got {tuple(arr.shape[1:])}"
            )
        if isinstance(arr, np.ndarray):
            bad = int(np.sum(~np.isfinite(arr)))
        elif _checks.is_tracer(arr):
            bad = 0  # values exist only at run time: not checked
        else:
            bad = int(_count_non_finite(arr))
        if bad:
            raise ValueError(f"fields contain {bad} non-finite values (NaN or Inf)")
        arr = jnp.asarray(arr)
        n_fields = int(arr.shape[0])
        if names is None:
            names = tuple(f"field{i}" for i in range(n_fields))
        else:
            if isinstance(names, str):
                names = (names,)
            names = tuple(names)
            if len(names) != n_fields or not all(isinstance(n, str) for n in names):
                raise ValueError(f"names must be {n_fields} strings, one per field; got {names!r}")
            if len(set(names)) != len(names):
                raise ValueError(f"names must be distinct; got {names!r}")
        self.fields = arr
        self.spacing = _triple(spacing, "spacing", positive=True)
        self.origin = _triple(origin, "origin", positive=False)
        self.names = names

    # ----------------------------------------------------------------------------------------
    # Geometry

    @property
    def n_fields(self) -> int:
        """Number of fields `F`."""
        return int(self.fields.shape[0])

    @property
    def shape(self) -> tuple[int, int, int]:
        """Grid shape `(nz, ny, nx)`."""
        return tuple(int(n) for n in self.fields.shape[1:])

    @property
    def dtype(self) -> jnp.dtype:
        """Floating dtype of the fields (and of everything computed from them)."""
        return self.fields.dtype

    @property
    def bounds(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """`(lower, upper)`: world `(x, y, z)` corners of the box spanned by the voxel centres.

        Python floats (weakly typed, so they mix with arrays of any float dtype).
        """
        nz, ny, nx = self.shape
        sx, sy, sz = self.spacing
        ox, oy, oz = self.origin
        return (ox, oy, oz), (ox + (nx - 1) * sx, oy + (ny - 1) * sy, oz + (nz - 1) * sz)

    @property
    def extent(self) -> tuple[float, float, float]:
        """World size `(x, y, z)` of the box spanned by the voxel centres."""
        lo, hi = self.bounds
        return tuple(h - l for l, h in zip(lo, hi, strict=True))

    @property
    def center(self) -> tuple[float, float, float]:
        """World `(x, y, z)` centre of the box spanned by the voxel centres."""
        lo, hi = self.bounds
        return tuple(0.5 * (l + h) for l, h in zip(lo, hi, strict=True))

    @property
    def diagonal(self) -> float:
        """Length of the box's diagonal in world units (a natural scale for cameras)."""
        return math.sqrt(sum(e * e for e in self.extent))

    # ----------------------------------------------------------------------------------------
    # Fields

    def field_index(self, field: int | str) -> int:
        """Index in `0..F-1` of a field given by index (negative allowed) or by name."""
        if isinstance(field, str):
            if field not in self.names:
                raise ValueError(f"field {field!r} is not one of {self.names}")
            return self.names.index(field)
        if isinstance(field, bool) or not isinstance(field, (int, np.integer)):
            raise ValueError(f"field must be an int index or a name; got {field!r}")
        f = int(field)
        if not -self.n_fields <= f < self.n_fields:
            raise ValueError(f"field index {f} out of range for {self.n_fields} field(s)")
        return f % self.n_fields

    def value_range(self, *, field: int | str = 0) -> tuple[float, float]:
        """`(min, max)` of one field as Python floats (needs concrete values, not tracers)."""
        f = self.fields[self.field_index(field)]
        return float(jnp.min(f)), float(jnp.max(f))

    def gradient_magnitude(self, *, field: int | str = 0) -> Float[Array, "nz ny nx"]:
        """`|∇f|` of one field in world units, `(nz, ny, nx)`.

        Central differences inside, one-sided differences on the faces, each axis divided by its
        own spacing. Differentiable w.r.t. the fields (zero derivative where `|∇f| = 0`).
        """
        return _gradient_magnitude(self.fields[self.field_index(field)], self.spacing)

    def with_field(self, array: ArrayLike, *, name: str) -> Volume:
        """A new `Volume` with `array` `(nz, ny, nx)` appended as the last field.

        `array` is cast to this volume's dtype. At most 3 fields in all.
        """
        if self.n_fields >= _MAX_FIELDS:
            raise ValueError(
                f"array: a Volume holds at most {_MAX_FIELDS} fields; this one has {self.n_fields}"
            )
        if not hasattr(array, "dtype"):
            array = np.asarray(array)
        if tuple(array.shape) != self.shape:
            raise ValueError(
                f"array has shape {tuple(array.shape)} but the volume's grid is {self.shape}"
            )
        new = _as_field_array(array, self.dtype)[None]
        return Volume(
            jnp.concatenate([self.fields, new]),
            spacing=self.spacing,
            origin=self.origin,
            names=(*self.names, name),
        )

    def with_gradient_magnitude(self, *, field: int | str = 0, name: str | None = None) -> Volume:
        """A new `Volume` with `gradient_magnitude(field)` appended.

        The default name is `"|grad NAME|"` with NAME the source field's name.
        """
        idx = self.field_index(field)
        if name is None:
            name = f"|grad {self.names[idx]}|"
        grad = self.gradient_magnitude(field=idx)
        if not _checks.is_tracer(grad) and int(_count_non_finite(grad)):
            lo, hi = self.value_range(field=idx)
            raise ValueError(
                f"field {self.names[idx]!r}: its gradient magnitude overflows {self.dtype} "
                f"(values {lo:.3g} .. {hi:.3g} at spacing {self.spacing}); rescale the field "
                "(Volume.normalized) or use float64")
        return self.with_field(grad, name=name)

    def normalized(self, field: int | str, lo: float, hi: float) -> Volume:
        """A new `Volume` with one field rescaled by `(f - lo) / (hi - lo)`.

        This maps a TF domain `[lo, hi]` (DESIGN §1) onto `[0, 1]`; values outside `[lo, hi]`
        land outside `[0, 1]` (they are not clamped here: the TF lookup clamps). For a min-max
        rescale use `vol.normalized(field, *vol.value_range(field=field))`.
        """
        idx = self.field_index(field)
        lo, hi = float(lo), float(hi)
        if not (math.isfinite(lo) and math.isfinite(hi)) or not lo < hi:
            raise ValueError(f"lo and hi must be finite with lo < hi; got lo={lo}, hi={hi}")
        scaled = (self.fields[idx] - lo) / (hi - lo)
        return Volume(
            self.fields.at[idx].set(scaled),
            spacing=self.spacing,
            origin=self.origin,
            names=self.names,
        )

    def downsampled(self, factor: int) -> Volume:
        """A new `Volume` averaged over `factor³` blocks (block mean, a box pre-filter).

        Each axis is cropped to a multiple of `factor` (the trailing voxels are dropped); the
        spacing is multiplied by `factor` and the origin moves to the centre of the first block,
        so the world box shrinks by at most `factor` voxels per axis. `factor=1` returns `self`.
        """
        if isinstance(factor, bool) or not isinstance(factor, (int, np.integer)) or factor < 1:
            raise ValueError(f"downsample factor must be an integer >= 1; got {factor!r}")
        factor = int(factor)
        if factor == 1:
            return self
        nz, ny, nx = (n // factor for n in self.shape)
        if min(nz, ny, nx) < 2:
            raise ValueError(
                f"downsample factor {factor} leaves grid {(nz, ny, nx)} from {self.shape}; every "
                "dimension must stay >= 2"
            )
        f = self.fields[:, : nz * factor, : ny * factor, : nx * factor]
        f = f.reshape(self.n_fields, nz, factor, ny, factor, nx, factor).mean(axis=(2, 4, 6))
        half = 0.5 * (factor - 1)
        return Volume(
            f,
            spacing=tuple(s * factor for s in self.spacing),
            origin=tuple(o + half * s for o, s in zip(self.origin, self.spacing, strict=True)),
            names=self.names,
        )

    # ----------------------------------------------------------------------------------------
    # Sampling (the reference sampler: gathers, differentiable, jit/vmap friendly)

    def _check_points(self, points) -> Array:
        if not hasattr(points, "dtype"):
            points = np.asarray(points)
        if points.ndim < 1 or points.shape[-1] != 3:
            raise ValueError(f"points must have shape (..., 3) (world x, y, z); got {points.shape}")
        if not _checks.is_tracer(points) and not np.all(np.isfinite(np.asarray(points))):
            raise ValueError("points contains NaN or Inf")
        return jnp.asarray(_as_field_array(points, self.dtype))

    def sample(self, points: ArrayLike) -> Float[Array, "*batch F"]:
        """Trilinear values of every field at world points `(..., 3)` (x, y, z) -> `(..., F)`.

        Coordinates are clamped to the box of voxel centres first, so a point outside gets the
        value at the nearest point of the box (use `inside` to mask). Computed in the volume's
        dtype (points are cast to it). Differentiable w.r.t. `fields` and `points`.
        """
        return trilinear(self.fields, self._check_points(points), self.origin, self.spacing)

    def inside(self, points: ArrayLike) -> Bool[Array, "*batch"]:
        """Mask `(...)` of world points `(..., 3)` inside the box of voxel centres (inclusive)."""
        p = self._check_points(points)
        lo, hi = self.bounds
        mask = (p[..., 0] >= lo[0]) & (p[..., 0] <= hi[0])
        for axis in (1, 2):
            mask = mask & (p[..., axis] >= lo[axis]) & (p[..., axis] <= hi[axis])
        return mask
