"""The float64 ground-truth renderer (DESIGN §4).

Each pixel is the average of `S x S` sub-pixel rays (area-averaged ground truth; `S = 1` gives
the point-sampled one). Each ray is clipped exactly to the box of voxel centres, cut into steps
no longer than `step`, and on each step the TF is integrated *exactly* (paper Eq. 1-2 in closed
form for the piecewise-constant TF, `exact_segment`) between the trilinear samples at its ends,
composited front to back. The only approximations are the linear interpolation of the data along
each fine step (error O(step^2)) and the finite number of sub-pixel rays. Measured on a 17^3
Marschner-Lobb test (tests/test_render.py): halving the step from h/32 to h/64 changes the image
by 4e-5 (max abs); doubling S changes it by RMS 1.5e-2 (S 2 -> 4), 2.9e-3 (4 -> 8), 7e-4
(8 -> 16): sub-pixel convergence is second order in RMS but only first order at silhouettes
(max abs 4.5e-3 at S 8 -> 16), so an area-averaged reference is accurate to ~1e-3, not 1e-4.
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import _checks
from .camera import Camera
from .integrals import IntegralTable
from .preintegrate import _exact_segment
from .render import _as_integral_table, _check_fields, _ray_box, bounding_sphere
from .tf.surfaceness import Surfaceness
from .volume import Volume


def _subpixel_rays(camera: Camera, s: int, dt):
    """Rays through `S x S` sub-pixel centres: origin, direction `(H, W, S*S, 3)`."""
    h, w = camera.image_size
    off = (jnp.arange(s, dtype=dt) + 0.5) / s
    cols = (jnp.arange(w, dtype=dt)[:, None] + off[None, :] - w / 2).reshape(-1)  # (W*S,)
    rows = (h / 2 - jnp.arange(h, dtype=dt)[:, None] - off[None, :]).reshape(-1)  # (H*S,)
    p = camera.pixel_size.astype(dt)
    u = jnp.broadcast_to(cols[None, :] * p, (h * s, w * s))
    v = jnp.broadcast_to(rows[:, None] * p, (h * s, w * s))
    right, up, fwd, eye = (x.astype(dt) for x in (camera.right, camera.up, camera.forward,
                                                   camera.eye))
    offset = u[..., None] * right[None, None] + v[..., None] * up[None, None]
    if camera.projection == "orthographic":
        origin = eye[None, None] + offset
        direction = jnp.broadcast_to(fwd[None, None], offset.shape)
    else:
        origin = jnp.broadcast_to(eye[None, None], offset.shape)
        direction = fwd[None, None] + offset
    return origin, direction


@eqx.filter_jit
def _reference_impl(volume: Volume, table: IntegralTable, camera: Camera, n_steps: int, s: int,
                    surfaceness, grad_volume, max_cuts):
    dt = jnp.float64
    origin, direction = _subpixel_rays(camera, s, dt)
    lo, hi = volume.bounds
    t_in, t_out = _ray_box(origin, direction, lo, hi)
    if camera.projection == "perspective":
        t_in = jnp.maximum(t_in, 0.0)
    hit = t_out > t_in
    t0 = jnp.where(hit, t_in, 0.0)
    h = jnp.where(hit, (t_out - t_in) / n_steps, 0.0)
    ray_len = jnp.sqrt(jnp.sum(direction * direction, axis=-1))
    seg_len = h * ray_len

    def sample(t):
        return volume.sample(origin + t[..., None] * direction)

    def step(carry, k):
        acc, prev = carry
        t = t0 + (k + 1.0) * h
        cur = sample(t)
        if surfaceness is None:
            d = seg_len
        else:
            t_mid = t - 0.5 * h
            gmag = grad_volume.sample(origin + t_mid[..., None] * direction)
            d = seg_len * surfaceness.extinction_scale(0.5 * (prev + cur), gmag)
        rgb, alpha = _exact_segment(table, prev, cur, d, max_cuts=max_cuts)
        seg = jnp.concatenate([rgb, alpha[..., None]], axis=-1)
        return (acc + (1.0 - acc[..., 3:]) * seg, cur), None

    acc0 = jnp.zeros((*origin.shape[:-1], 4), dt)
    (acc, _), _ = jax.lax.scan(step, (acc0, sample(t0)), jnp.arange(n_steps, dtype=dt))
    hh, ww = camera.image_size
    return acc.reshape(hh, s, ww, s, 4).mean(axis=(1, 3))


def _max_cuts(volume: Volume, table: IntegralTable, step: float) -> int:
    """A bound on the bin boundaries one step can cross on any TF axis.

    Along a ray the trilinear interpolant changes by at most `step * sum_a max|d f / d x_a|`,
    and the largest partial derivative of a trilinear interpolant is the largest difference of
    neighbouring voxels over the spacing; in bin units times `R_f / (hi_f - lo_f)`.
    """
    f = np.asarray(volume.fields, np.float64)
    worst = 0
    for k, ((lo, hi), r) in enumerate(zip(table.domain, table.shape, strict=True)):
        slope = sum(float(np.max(np.abs(np.diff(f[k], axis=ax)), initial=0.0)) / sp
                    for ax, sp in zip((2, 1, 0), volume.spacing, strict=True))
        worst = max(worst, int(math.ceil(step * slope * r / (hi - lo))) + 1)
    return worst


def render_reference(
    volume: Volume,
    tf,
    camera: Camera,
    *,
    subpixels: int = 2,
    step: float | None = None,
    surfaceness: Surfaceness | None = None,
) -> np.ndarray:
    """Float64 ground-truth render, a numpy array `(H, W, 4)` (premultiplied linear RGBA), of
    `volume` through `tf` seen by one `camera`.

    `subpixels` S: S x S rays per pixel, averaged. `step`: the longest step along a ray in world
    units (default 1/16 of the smallest voxel spacing, where halving it changed the
    Marschner-Lobb test image by < 1e-4). `surfaceness` applies paper Eq. 10
    with the gradient magnitude of each field (central differences, world units) at the middle of
    each step. Runs with float64 enabled for its duration, whatever the global setting; `tf` and
    `volume` are converted to float64.
    """
    if not isinstance(volume, Volume):
        raise ValueError(f"volume must be a jaxvr.Volume, got {type(volume).__name__}")
    if not isinstance(camera, Camera) or camera.eye.ndim != 1:
        raise ValueError("camera must be a single (unbatched) jaxvr.Camera")
    s = _checks.count(subpixels, "subpixels")
    if step is None:
        step = float(min(volume.spacing)) / 16
    step = _checks.real(step, "step", lo=0, lo_open=True)
    table0 = _as_integral_table(tf)
    _check_fields(volume, table0, surfaceness)
    _, radius = bounding_sphere(volume)
    n_steps = max(1, int(math.ceil(2 * radius / step)))
    max_cuts = _max_cuts(volume, table0, step)
    with jax.enable_x64(True):
        to64 = lambda x: x.astype(jnp.float64) if eqx.is_inexact_array(x) else x  # noqa: E731
        vol64 = jax.tree_util.tree_map(to64, volume)
        table = jax.tree_util.tree_map(to64, _as_integral_table(tf))
        cam64 = jax.tree_util.tree_map(to64, camera)
        surf64 = None if surfaceness is None else jax.tree_util.tree_map(to64, surfaceness)
        grad_volume = None
        if surfaceness is not None:
            grads = [np.asarray(vol64.gradient_magnitude(field=f)) for f in range(vol64.n_fields)]
            grad_volume = Volume(np.stack(grads), spacing=vol64.spacing, origin=vol64.origin)
        return np.asarray(_reference_impl(vol64, table, cam64, n_steps, s, surf64, grad_volume,
                                          max_cuts))


__all__ = ["render_reference"]
