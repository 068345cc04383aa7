"""The fit objective: image losses against target views, TF regularisers, and the residual
vector the least-squares solvers take.

Every term is defined so that the least-squares form is *the same function*: the residual
vector `r(theta)` satisfies `sum(r**2) == loss(theta)` exactly (data residuals carry
`sqrt(weight)`; every regulariser contributes its own residuals). Least-squares solvers minimise
`0.5 * sum(r**2)`, i.e. the same optimum.

Data term, over views `v`, pixels `p` and the compared channels `c`
(`W_vp = weights_v * masks_vp`):

- `"l2"`: `sum W_vp (I_vpc - T_vpc)**2 / (C sum W_vp)` on linear premultiplied RGBA (`C = 4`):
  a weighted mean squared error, so `-10 log10(loss)` is a PSNR;
- `"l1"`: the same with `|I - T|` (minimisers only: it has no residual form);
- `"l2_over"`, `"l1_over"`: RGB after compositing render and target over `background`
  (`C = 3`): `I_rgb + (1 - I_a) background`.
"""

import os
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._render import (
    INTEGRATION_OPTIONS,
    SCHEDULE_OPTIONS,
    Integration,
    Schedule,
    render,
    render_values,
)
from ..camera import Camera, stack_cameras
from ..sharding import render_sharded
from ..tf._base import AbstractTF, TFTable
from ..volume import Volume

LOSSES = ("l2", "l1", "l2_over", "l1_over")
LEAST_SQUARES_LOSSES = ("l2", "l2_over")


# --------------------------------------------------------------------------------------------
# regularisers


class AbstractRegularizer(eqx.Module):
    """A penalty on the TF table `(tau, tau*c)` `(R..., 4)`, with a `weight`.

    `value(table)` is the unweighted penalty (a mean over bins); `residuals(table)` a flat
    vector whose sum of squares equals `value(table)`, for least-squares solvers.
    """

    weight: eqx.AbstractVar[float]

    def value(self, table: TFTable) -> Float[Array, ""]:
        """Unweighted penalty of `table` (`tau` `(R...)`, `tau_c` `(R..., 3)`): a scalar `()`."""
        r = self.residuals(table)
        return jnp.sum(r * r)

    def residuals(self, table: TFTable) -> Float[Array, " M"]:
        """Residuals `(M,)` with `sum(r**2) == value(table)` (unweighted)."""
        raise NotImplementedError


def _channels(table: TFTable) -> Array:
    """The table as the renderer integrates it: `(R..., 4)` = `(tau, tau*c)`."""
    return jnp.concatenate([table.tau[..., None], table.tau_c], axis=-1)


def _forward_differences(v: Array) -> list[Array]:
    """Per TF axis, `v[i+1] - v[i]` with a zero difference past the last bin, `(R..., 4)`."""
    out = []
    for axis in range(v.ndim - 1):
        d = jnp.diff(v, axis=axis)
        pad = [(0, 0)] * v.ndim
        pad[axis] = (0, 1)
        out.append(jnp.pad(d, pad))
    return out


class TotalVariation(AbstractRegularizer):
    """Isotropic total variation of the table, Charbonnier-smoothed:
    `mean over bins and channels of sqrt(|grad v|**2 + delta**2)`, `v = (tau, tau*c)` per bin
    `(R..., 4)`, `grad` the forward differences between neighbouring bins. `delta` (table
    units) keeps it differentiable where the table is flat; its least-squares residuals are
    `(|grad v|**2 + delta**2) ** (1/4) / sqrt(n)`. Keyword-only: `weight`, `delta`."""

    weight: float = eqx.field(kw_only=True)
    delta: float = eqx.field(default=1e-3, kw_only=True)

    def residuals(self, table: TFTable) -> Float[Array, " M"]:
        """Residuals `(R_1 ... R_F * 4,)` whose sum of squares is the penalty."""
        v = _channels(table)
        g2 = sum(d * d for d in _forward_differences(v))
        dt = v.dtype
        g = jnp.sqrt(g2 + jnp.asarray(self.delta, dt) ** 2)
        return (jnp.sqrt(g) / jnp.sqrt(jnp.asarray(g.size, dt))).ravel()


class Laplacian(AbstractRegularizer):
    """Laplacian smoothness: `mean over bins and channels of (Delta v)**2`, `v = (tau, tau*c)`
    `(R..., 4)`, `Delta` the discrete Laplacian over the TF axes with mirrored (zero-flux)
    boundaries. Keyword-only: `weight`."""

    weight: float = eqx.field(kw_only=True)

    def residuals(self, table: TFTable) -> Float[Array, " M"]:
        """Residuals `(R_1 ... R_F * 4,)`: the Laplacian per bin over `sqrt(n)`."""
        v = _channels(table)
        lap = jnp.zeros_like(v)
        for axis in range(v.ndim - 1):
            if v.shape[axis] < 2:
                continue
            pad = [(0, 0)] * v.ndim
            pad[axis] = (1, 1)
            p = jnp.pad(v, pad, mode="edge")
            n = v.shape[axis]
            lo = jax.lax.slice_in_dim(p, 0, n, axis=axis)
            hi = jax.lax.slice_in_dim(p, 2, n + 2, axis=axis)
            lap = lap + lo + hi - 2 * v
        return (lap / jnp.sqrt(jnp.asarray(lap.size, v.dtype))).ravel()


class Sparsity(AbstractRegularizer):
    """Sparsity of the extinction: `mean over bins of sqrt(tau**2 + delta**2)` (a smoothed L1
    norm of `tau` `(R...)`, which is >= 0). Keyword-only: `weight`, `delta`."""

    weight: float = eqx.field(kw_only=True)
    delta: float = eqx.field(default=1e-3, kw_only=True)

    def residuals(self, table: TFTable) -> Float[Array, " M"]:
        """Residuals `(R_1 ... R_F,)`: `(tau**2 + delta**2) ** (1/4) / sqrt(n)`."""
        t = table.tau
        dt = t.dtype
        g = jnp.sqrt(t * t + jnp.asarray(self.delta, dt) ** 2)
        return (jnp.sqrt(g) / jnp.sqrt(jnp.asarray(g.size, dt))).ravel()


REGULARIZERS = {"tv": TotalVariation, "laplacian": Laplacian, "sparsity": Sparsity}


def as_regularizers(regularizers) -> tuple[AbstractRegularizer, ...]:
    """`None`, a `{name: weight}` dict (names `"tv"`, `"laplacian"`, `"sparsity"`), or a
    sequence of `AbstractRegularizer` -> a tuple of regularisers (zero weights dropped)."""
    if regularizers is None:
        return ()
    if isinstance(regularizers, AbstractRegularizer):
        regularizers = [regularizers]
    if isinstance(regularizers, dict):
        out = []
        for name, w in regularizers.items():
            if name not in REGULARIZERS:
                raise ValueError(f"regularizers: unknown name {name!r}; known: "
                                 f"{sorted(REGULARIZERS)} (or pass regulariser objects)")
            out.append(REGULARIZERS[name](weight=w))
        regularizers = out
    out = []
    for r in regularizers:
        if not isinstance(r, AbstractRegularizer):
            raise ValueError(f"regularizers: expected a dict name -> weight or "
                             f"AbstractRegularizer objects, got {type(r).__name__}")
        w = float(r.weight)
        if not (np.isfinite(w) and w >= 0):
            raise ValueError(f"regularizers: weight of {type(r).__name__} must be finite and "
                             f">= 0, got {r.weight}")
        if w > 0:
            out.append(eqx.tree_at(lambda m: m.weight, r, w))
    return tuple(out)


# --------------------------------------------------------------------------------------------
# targets


def _is_path(x) -> bool:
    return isinstance(x, (str, os.PathLike))


def load_targets(targets, name: str = "targets") -> np.ndarray:
    """Targets as float32 NumPy `(N, H, W, 4)`: an array `(N, H, W, 4)` or `(H, W, 4)`, one EXR
    path, or a sequence of EXR paths / `(H, W, 4)` arrays."""
    from .. import io

    if _is_path(targets):
        targets = [targets]
    if isinstance(targets, (list, tuple)) and targets and any(_is_path(t) for t in targets):
        imgs = []
        for t in targets:
            imgs.append(io.read_exr(t) if _is_path(t) else np.asarray(t, np.float32))
        shapes = {i.shape for i in imgs}
        if len(shapes) != 1:
            raise ValueError(f"{name}: all images must have one shape, got {sorted(shapes)}")
        return np.stack(imgs)
    try:
        arr = np.asarray(targets)
    except Exception as err:  # ragged input
        raise ValueError(f"{name}: expected an array (N, H, W, 4) or EXR paths, got "
                         f"{type(targets).__name__}") from err
    if arr.dtype == object or not (np.issubdtype(arr.dtype, np.floating)
                                   or np.issubdtype(arr.dtype, np.integer)):
        raise ValueError(f"{name}: expected a float array (N, H, W, 4) or EXR paths, got "
                         f"dtype {arr.dtype}")
    if arr.ndim == 3:
        arr = arr[None]
    return arr.astype(np.float32, copy=False) if arr.dtype != np.float64 else arr


def as_batched_camera(cameras, name: str = "cameras") -> Camera:
    """A `Camera` with a leading view axis `(N, ...)`: batched ones pass, a single camera
    becomes a batch of one, a sequence of cameras is stacked."""
    if isinstance(cameras, Camera):
        return cameras if cameras.eye.ndim == 2 else stack_cameras([cameras])
    if isinstance(cameras, Sequence) and cameras and all(isinstance(c, Camera) for c in cameras):
        return stack_cameras(list(cameras))
    raise ValueError(f"{name}: expected a jaxvr.Camera (batched, e.g. from jaxvr.orbit) or a "
                     f"list of cameras, got {type(cameras).__name__}")


TARGET_SLACK = 1e-3
"""How far below 0 (any channel) or above 1 (opacity) a target may stray, for resampling and
float noise; beyond it `check_views` rejects the targets."""


def check_views(cameras: Camera, targets: np.ndarray, *, name: str = "targets",
                camera_name: str = "cameras") -> None:
    """Raise `ValueError` naming the argument if `targets` `(N, H, W, 4)` does not match
    `cameras` (N views of `image_size` (H, W)), holds NaN/Inf, a value below `-TARGET_SLACK`
    or an opacity above `1 + TARGET_SLACK`."""
    n = int(cameras.eye.shape[0])
    h, w = cameras.image_size
    if targets.ndim != 4 or targets.shape[-1] != 4:
        raise ValueError(f"{name}: expected shape (N, H, W, 4) = ({n}, {h}, {w}, 4) "
                         f"(premultiplied RGBA per view), got {targets.shape}")
    if targets.shape[0] != n:
        raise ValueError(f"{name}: {targets.shape[0]} target views {targets.shape} but "
                         f"{camera_name} has {n} views; give one target per camera")
    if targets.shape[1:3] != (h, w):
        raise ValueError(f"{name}: images are {targets.shape[1:3]} (H, W) but {camera_name} "
                         f"renders image_size {(h, w)}; targets shape {targets.shape}")
    bad = ~np.isfinite(targets)
    if bad.any():
        views = sorted({int(i) for i in np.nonzero(bad)[0]})
        raise ValueError(f"{name}: {int(bad.sum())} NaN/Inf values in views {views[:10]} of "
                         f"shape {targets.shape}")
    lo, alpha_hi = float(targets.min()), float(targets[..., 3].max())
    if lo < -TARGET_SLACK:
        v = int(np.unravel_index(np.argmin(targets), targets.shape)[0])
        raise ValueError(f"{name}: values down to {lo:.4g} (view {v}, shape {targets.shape}); "
                         f"premultiplied radiance and opacity are >= 0")
    if alpha_hi > 1 + TARGET_SLACK:
        v = int(np.unravel_index(np.argmax(targets[..., 3]), targets.shape[:3])[0])
        hint = ("; 8-bit values not divided by 255?" if alpha_hi > 2 else "")
        raise ValueError(f"{name}: opacity (channel 3) reaches {alpha_hi:.4g} (view {v}, shape "
                         f"{targets.shape}); it lies in [0, 1]{hint}")


def check_masks(masks, shape: tuple[int, int, int], name: str = "masks") -> np.ndarray:
    """Masks `(N, H, W)` (bool or floats in [0, 1]) as float64 NumPy; `None` -> all ones."""
    if masks is None:
        return np.ones(shape, np.float64)
    m = np.asarray(masks)
    if m.ndim == 2 and shape[0] == 1:
        m = m[None]
    if m.shape != shape:
        raise ValueError(f"{name}: expected shape (N, H, W) = {shape}, got {m.shape}")
    m = m.astype(np.float64)
    if not np.all(np.isfinite(m)) or m.min() < 0 or m.max() > 1:
        raise ValueError(f"{name}: values must be finite and in [0, 1] (shape {m.shape})")
    return m


def check_weights(weights, n: int, name: str = "weights") -> np.ndarray:
    """Per-view weights `(N,)`, finite and >= 0, as float64 NumPy; `None` -> all ones."""
    if weights is None:
        return np.ones(n, np.float64)
    w = np.asarray(weights, np.float64)
    if w.shape != (n,):
        raise ValueError(f"{name}: expected shape (N,) = ({n},), one weight per view, got "
                         f"{w.shape}")
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ValueError(f"{name}: weights must be finite and >= 0, got {w}")
    return w


def composite(img: Array, background) -> Array:
    """RGB `(..., 3)` of premultiplied RGBA `img` `(..., 4)` composited over `background`."""
    bg = jnp.asarray(background, img.dtype).reshape((1,) * (img.ndim - 1) + (3,))
    return img[..., :3] + (1 - img[..., 3:]) * bg


# --------------------------------------------------------------------------------------------
# the objective


class Objective(eqx.Module):
    """Everything a solver needs to evaluate the fit objective at raw TF parameters `params`
    (the inexact array leaves of the TF, `eqx.partition(tf, eqx.is_inexact_array)[0]`):
    the volume, the batched cameras, targets `(N, H, W, C)` and per-pixel weights `(N, H, W)`.
    Build with `Objective.build`."""

    volume: Volume
    cameras: Camera
    targets: Float[Array, "N H W C"]  # composited over the background for *_over losses
    pixel_weights: Float[Array, "N H W"]  # weights * masks / (C * sum(weights * masks))
    tf_static: AbstractTF  # the TF with its arrays removed
    # the render's `Integration`, split: its arrays (surfaceness, shading) are traced like the
    # other data, the rest (formula, eps, ...) static, as compile-time constants
    integration_arrays: Integration
    integration_static: Integration = eqx.field(static=True)
    schedule: Schedule = eqx.field(static=True)
    regularizers: tuple[AbstractRegularizer, ...]
    render_options: tuple = eqx.field(static=True)  # sorted (name, value) pairs: method, slices
    loss: str = eqx.field(static=True)
    background: tuple[float, float, float] = eqx.field(static=True)
    # sqrt(C sum W): the solvers see residuals * ls_scale and objectives * ls_scale**2, i.e.
    # weighted sums instead of means (same optimum, curvature of order one)
    ls_scale: float = eqx.field(static=True)
    # a 1-D jax.sharding.Mesh to split the renders over (jaxvr.sharding), or None: one device
    devices: object = eqx.field(static=True, default=None)

    @staticmethod
    def build(volume, cameras, targets, tf, *, masks, weights, loss, background, regularizers,
              render_options, integration=None, schedule=None, devices=None) -> "Objective":
        """Assemble from checked NumPy targets `(N, H, W, 4)`, masks `(N, H, W)`, weights
        `(N,)`. `render_options`: `render`'s keywords (method, slices, and any option of its
        values, applied over `integration` and `schedule`, `render_values`). `devices`: a 1-D
        mesh (`jaxvr.sharding.device_mesh`) to render over, or None."""
        options = {k: v for k, v in render_options.items()
                   if k in INTEGRATION_OPTIONS + SCHEDULE_OPTIONS}
        integration, schedule = render_values(integration, schedule, **options)
        render_options = {k: v for k, v in render_options.items() if k not in options}
        arrays, static_part = eqx.partition(integration, eqx.is_array)
        dt = volume.dtype
        over = loss.endswith("_over")
        tgt = np.asarray(targets, np.float64)
        if over:
            bg = np.asarray(background, np.float64)
            tgt = tgt[..., :3] + (1 - tgt[..., 3:]) * bg
        c = tgt.shape[-1]
        w = weights[:, None, None] * masks
        total = float(w.sum())
        if not total > 0:
            raise ValueError("weights * masks is zero everywhere: nothing to fit")
        _, static = eqx.partition(tf, eqx.is_inexact_array)
        return Objective(
            volume=volume, cameras=cameras, targets=jnp.asarray(tgt, dt),
            pixel_weights=jnp.asarray(w / (c * total), dt), tf_static=static,
            integration_arrays=arrays, integration_static=static_part, schedule=schedule,
            regularizers=tuple(regularizers),
            render_options=tuple(sorted(render_options.items())), loss=loss,
            background=tuple(float(x) for x in background),
            ls_scale=float(np.sqrt(c * total)), devices=devices,
        )

    def tf(self, params) -> AbstractTF:
        """The TF module at raw parameters `params` (a pytree of arrays)."""
        return eqx.combine(params, self.tf_static)

    def render(self, params, *, cameras: Camera | None = None) -> Float[Array, "N H W 4"]:
        """Renders `(N, H, W, 4)` of the TF at `params` (training cameras by default)."""
        cams = self.cameras if cameras is None else cameras
        if self.devices is not None:  # views (or tiles) split over the mesh
            return render_sharded(self.volume, self.tf(params), cams, devices=self.devices,
                                  integration=self.integration, schedule=self.schedule,
                                  **dict(self.render_options))
        return render(self.volume, self.tf(params), cams, integration=self.integration,
                      schedule=self.schedule, **dict(self.render_options))

    @property
    def integration(self) -> Integration:
        """The render's `Integration` (formula, eps, lookup, surfaceness, shading)."""
        return eqx.combine(self.integration_arrays, self.integration_static)

    def _compared(self, images):
        return composite(images, self.background) if self.loss.endswith("_over") else images

    def data_loss(self, params) -> Float[Array, ""]:
        """The image term of the loss `()`."""
        diff = self._compared(self.render(params)) - self.targets
        e = diff * diff if self.loss.startswith("l2") else jnp.abs(diff)
        return jnp.sum(self.pixel_weights[..., None] * e)

    def regularizer_losses(self, params) -> tuple[Float[Array, ""], ...]:
        """Weighted penalties `()` per regulariser."""
        if not self.regularizers:
            return ()
        table = self.tf(params).table()
        return tuple(jnp.asarray(r.weight, self.targets.dtype) * r.value(table)
                     for r in self.regularizers)

    def loss_value(self, params) -> Float[Array, ""]:
        """The objective `()`: data term plus weighted regularisers."""
        out = self.data_loss(params)
        for r in self.regularizer_losses(params):
            out = out + r
        return out

    def residuals(self, params) -> Float[Array, " M"]:
        """Residual vector `(M,)` with `sum(r**2) == loss_value(params)` (L2 losses only)."""
        if self.loss not in LEAST_SQUARES_LOSSES:
            raise ValueError(f"loss={self.loss!r} has no least-squares form")
        diff = self._compared(self.render(params)) - self.targets
        parts = [(jnp.sqrt(self.pixel_weights)[..., None] * diff).ravel()]
        if self.regularizers:
            table = self.tf(params).table()
            for r in self.regularizers:
                w = jnp.sqrt(jnp.asarray(r.weight, diff.dtype))
                parts.append(w * r.residuals(table).astype(diff.dtype))
        return jnp.concatenate(parts) if len(parts) > 1 else parts[0]
