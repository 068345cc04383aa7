"""The slice renderer (paper §4.2-4.3): view-aligned slices, the three sampling methods, and
front-to-back compositing in a `lax.scan` that takes every volume sample exactly once.

Per slice `k` at depth `z_k` the volume is sampled on a grid of rays: pixel centres `(H, W)` for
`post` and `segment`, pixel corners `(H + 1, W + 1)` for `frustum`. The scan carries the previous
slice's samples (the paper's three-buffer scheme, Fig. 4), so each sample is taken once and
reused by every segment or frustum that touches it.

- `post`: one sample per pixel per slice, classified by a table lookup (`tau(s)`, `c(s)`), over a
  slab of one slice distance: `alpha = 1 - exp(-tau d)`, `C = alpha c`.
- `segment`: the front and back samples of each pixel's ray, pre-integrated (paper "front and
  back"): a box of two points for `kraus`/`engel`, the line for `exact`.
- `frustum`: the 8 samples of each pixel frustum (4 corners on the front slice, 4 on the back),
  per-field min and max -> box -> Eq. 11-12; eye-space gradients from the 8 x F values feed
  surfaceness (Eq. 9-10) and optional Blinn-Phong shading.

The medium is empty outside the box of voxel centres: each pixel's segment length is the part of
`[z_k, z_{k+1}]` inside the box along the pixel-centre ray (so partial segments at the boundary
count by their true length). Front-to-back compositing: `C <- C + (1 - A) C_seg`,
`A <- A + (1 - A) alpha_seg`. The scan runs over chunks of slices, each chunk under
`jax.checkpoint`, so reverse mode stores one carry per chunk instead of one per slice.
"""

import collections
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .camera import Camera, camera_at
from .integrals import IntegralTable, integral_table, point_value
from .preintegrate import DEFAULT_EPS, colour_from_means, exact_segment, preintegrate_box
from .tf._base import AbstractTF, TFTable
from .tf.surfaceness import Surfaceness
from .volume import Volume

METHODS = ("post", "segment", "frustum")
_TRACES: collections.Counter = collections.Counter()  # trace counts, for the retracing guard


class Phong(eqx.Module):
    """Blinn-Phong shading with a headlight, from the frustum's eye-space gradient `(H, W, 3)`
    of field `field`: `C <- C (ambient + diffuse |n.l|) + specular |n.l|^shininess alpha`
    (white highlight, premultiplied), `n = -grad s / |grad s|`. All arguments keyword-only."""

    ambient: float = eqx.field(default=0.3, kw_only=True)
    diffuse: float = eqx.field(default=0.7, kw_only=True)
    specular: float = eqx.field(default=0.2, kw_only=True)
    shininess: float = eqx.field(default=32.0, kw_only=True)
    field: int = eqx.field(static=True, default=0, kw_only=True)


def bounding_sphere(volume: Volume) -> tuple[np.ndarray, float]:
    """Centre `(3,)` and radius of the sphere around the box of voxel centres."""
    lo, hi = (np.asarray(b, np.float64) for b in volume.bounds)
    return 0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo))


def slice_depths(
    volume: Volume, camera: Camera, *, n_slices: int | None = None,
    slice_distance: float | None = None,
) -> Float[Array, " S"]:
    """Depths `(S,)` of view-aligned slices that cover the volume's bounding sphere, evenly
    spaced: `n_slices` of them, or as many as `slice_distance` (world units along the view
    direction) needs. The count is static (it depends only on the volume's size), so the camera
    may be traced. Perspective depths are kept in front of the eye."""
    centre, radius = bounding_sphere(volume)
    if (n_slices is None) == (slice_distance is None):
        raise ValueError("give exactly one of n_slices and slice_distance")
    if slice_distance is not None:
        if not slice_distance > 0:
            raise ValueError(f"slice_distance must be > 0, got {slice_distance}")
        n = int(math.ceil(2 * radius / slice_distance - 1e-9)) + 1
        step = float(slice_distance)
    else:
        n = int(n_slices)
        if n < 2:
            raise ValueError(f"n_slices must be >= 2, got {n_slices}")
        step = 2 * radius / (n - 1)
    dt = camera.eye.dtype
    zc = jnp.dot(jnp.asarray(centre, dt) - camera.eye, camera.forward)
    k = jnp.arange(n, dtype=dt)
    depths = zc - 0.5 * step * (n - 1) + step * k
    if camera.projection == "perspective":
        depths = jnp.maximum(depths, 1e-4 * radius)
    return depths


def _ray_box(origin, direction, lo, hi):
    """Slab test: depth interval `[t_in, t_out]` `(h, w)` of rays `origin + t direction` inside
    the axis-aligned box `[lo, hi]` (`t_in >= t_out` where the ray misses)."""
    t_in = jnp.full(origin.shape[:-1], -jnp.inf, origin.dtype)
    t_out = jnp.full(origin.shape[:-1], jnp.inf, origin.dtype)
    for a in range(3):
        o, d = origin[..., a], direction[..., a]
        moving = d != 0
        d_safe = jnp.where(moving, d, jnp.ones_like(d))
        t0, t1 = (lo[a] - o) / d_safe, (hi[a] - o) / d_safe
        near, far = jnp.minimum(t0, t1), jnp.maximum(t0, t1)
        inside = (o >= lo[a]) & (o <= hi[a])
        big = jnp.full_like(o, jnp.inf)
        near = jnp.where(moving, near, jnp.where(inside, -big, big))
        far = jnp.where(moving, far, jnp.where(inside, big, -big))
        t_in, t_out = jnp.maximum(t_in, near), jnp.minimum(t_out, far)
    return t_in, t_out


def _as_integral_table(tf) -> IntegralTable:
    if isinstance(tf, IntegralTable):
        return tf
    if isinstance(tf, (AbstractTF, TFTable)):
        return integral_table(tf)
    raise ValueError(f"tf must be a transfer function, TFTable or IntegralTable, got "
                     f"{type(tf).__name__}")


def _eye_gradient_frustum(front, back, pixel_front, pixel_back, dz):
    """Eye-space gradient `(H, W, F, 3)` from corner samples `(H + 1, W + 1, F)` of two slices:
    differences along the 4 parallel edges of each direction, averaged (paper §4.2)."""
    def dx(s, p):  # along +right (columns)
        e = s[:, 1:] - s[:, :-1]
        return 0.5 * (e[1:] + e[:-1]) / p[..., None]

    def dy(s, p):  # along +up (rows go down)
        e = s[:-1] - s[1:]
        return 0.5 * (e[:, 1:] + e[:, :-1]) / p[..., None]

    gx = 0.5 * (dx(front, pixel_front) + dx(back, pixel_back))
    gy = 0.5 * (dy(front, pixel_front) + dy(back, pixel_back))
    e = back - front
    gz = 0.25 * (e[1:, 1:] + e[1:, :-1] + e[:-1, 1:] + e[:-1, :-1]) / dz[..., None]
    return jnp.stack([gx, gy, gz], axis=-1)


def _safe_norm(g):
    s = jnp.sum(g * g, axis=-1)
    pos = s > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, s, jnp.ones_like(s))), jnp.zeros_like(s))


def _shade(rgb, alpha, grad, shading: Phong):
    g = grad[..., shading.field, :]
    norm = _safe_norm(g)
    pos = norm > 0
    # headlight: l = -forward = (0, 0, -1) in eye space, n = -g/|g|, so n.l = g_z / |g|
    ndotl = jnp.abs(jnp.where(pos, g[..., 2] / jnp.where(pos, norm, jnp.ones_like(norm)), 1.0))
    lit = rgb * (shading.ambient + shading.diffuse * ndotl)[..., None]
    spec = shading.specular * ndotl**shading.shininess * alpha
    return lit + spec[..., None]


def _render_single(
    volume: Volume, table: IntegralTable, camera: Camera, depths, *, method, formula, eps,
    lookup, min_texel, surfaceness, shading, chunk,
):
    dt = volume.dtype
    corners = method == "frustum"
    org, drc = camera.rays(corners=corners)
    org, drc = org.astype(dt), drc.astype(dt)
    oc, dc = camera.rays(corners=False)
    oc, dc = oc.astype(dt), dc.astype(dt)
    lo, hi = volume.bounds
    t_in, t_out = _ray_box(oc, dc, lo, hi)
    # rays that miss get an empty interval at 0 (their bounds may be +-inf)
    hit = t_out > t_in
    t_in = jnp.where(hit, t_in, jnp.zeros_like(t_in))
    t_out = jnp.where(hit, t_out, jnp.zeros_like(t_out))
    ray_len = jnp.sqrt(jnp.sum(dc * dc, axis=-1))  # world length per unit depth
    depths = depths.astype(dt)
    s_count = depths.shape[0]

    def sample(z):
        return volume.sample(org + z * drc)

    def inside_length(z0, z1):
        a = jnp.clip(z0, t_in, t_out)
        b = jnp.clip(z1, t_in, t_out)
        return jnp.maximum(b - a, 0.0) * ray_len

    def pixel_size_at(z):
        if camera.projection == "orthographic":
            return jnp.broadcast_to(camera.pixel_size.astype(dt), (camera.height, camera.width))
        return jnp.broadcast_to((camera.pixel_size * z).astype(dt), (camera.height, camera.width))

    eps_abs = jnp.asarray(eps, dt) * table.tau_scale.astype(dt)

    def segment_colour(prev, cur, z0, z1):
        d = inside_length(z0, z1)
        if method == "segment" and formula == "exact":
            return exact_segment(table, prev, cur, d)
        if method == "segment":
            s_min, s_max = jnp.minimum(prev, cur), jnp.maximum(prev, cur)
            grad = None
        else:
            s_min = jnp.minimum(jnp.min(_quad(prev), axis=0), jnp.min(_quad(cur), axis=0))
            s_max = jnp.maximum(jnp.max(_quad(prev), axis=0), jnp.max(_quad(cur), axis=0))
            grad = None
            if surfaceness is not None or shading is not None:
                dz = jnp.broadcast_to(jnp.maximum(z1 - z0, 1e-30 * jnp.ones_like(z1)),
                                      (camera.height, camera.width))
                grad = _eye_gradient_frustum(prev, cur, pixel_size_at(z0), pixel_size_at(z1), dz)
        gmag = None if grad is None else _safe_norm(grad)
        rgb, alpha = preintegrate_box(
            table, s_min, s_max, d, formula=formula, eps=eps, lookup=lookup,
            min_texel=min_texel, surfaceness=surfaceness,
            gradient=gmag if surfaceness is not None else None,
        )
        if shading is not None:
            rgb = _shade(rgb, alpha, grad, shading)
        return rgb, alpha

    def post_colour(cur, z0, z1):
        d = inside_length(z0, z1)
        mean = point_value(table, cur, interpolation="nearest" if lookup == "nearest" else
                           "linear")
        return colour_from_means(mean, d, formula="kraus", eps_abs=eps_abs)

    # pad the slices to a whole number of chunks with empty (zero-length) slabs
    if method == "post":
        mids = 0.5 * (depths[1:] + depths[:-1])
        first = depths[:1] - 0.5 * (depths[1:2] - depths[:1])
        last = depths[-1:] + 0.5 * (depths[-1:] - depths[-2:-1])
        z0s = jnp.concatenate([first, mids])
        z1s = jnp.concatenate([mids, last])
        zs = depths
    else:
        z0s, z1s, zs = depths[:-1], depths[1:], depths[1:]
    n_steps = zs.shape[0]
    n_chunks = -(-n_steps // chunk)
    pad = n_chunks * chunk - n_steps

    def padded(x):
        return jnp.concatenate([x, jnp.broadcast_to(x[-1:], (pad,))]).reshape(n_chunks, chunk) \
            if pad else x.reshape(n_chunks, chunk)

    zs_c, z0_c = padded(zs), padded(z0s)
    z1_c = padded(z1s) if not pad else jnp.concatenate(
        [z1s, jnp.broadcast_to(z0s[-1:] * 0 + z1s[-1:], (pad,))]).reshape(n_chunks, chunk)
    # padded steps must add nothing: give them a zero-length slab [z1_last, z1_last]
    if pad:
        z0_c = jnp.concatenate([z0s, jnp.broadcast_to(z1s[-1:], (pad,))]).reshape(n_chunks, chunk)

    h, w = camera.image_size
    acc0 = jnp.zeros((h, w, 4), dt)

    def step(carry, xs):
        acc, prev = carry
        z, z0, z1 = xs
        cur = sample(z)
        if method == "post":
            rgb, alpha = post_colour(cur, z0, z1)
        else:
            rgb, alpha = segment_colour(prev, cur, z0, z1)
        transmit = 1.0 - acc[..., 3:]
        seg = jnp.concatenate([rgb, alpha[..., None]], axis=-1)
        return (acc + transmit * seg, cur), None

    @jax.checkpoint
    def chunk_body(carry, xs):
        carry, _ = jax.lax.scan(step, carry, xs)
        return carry, None

    prev0 = sample(depths[0]) if method != "post" else jnp.zeros(
        (*org.shape[:-1], volume.n_fields), dt)
    (acc, _), _ = jax.lax.scan(chunk_body, (acc0, prev0), (zs_c, z0_c, z1_c))
    del s_count
    return acc


def _quad(s):
    """The 4 corner samples of each pixel `(4, H, W, F)` from a corner grid `(H+1, W+1, F)`."""
    return jnp.stack([s[:-1, :-1], s[:-1, 1:], s[1:, :-1], s[1:, 1:]])


@eqx.filter_jit
def _render_impl(volume, table, camera, depths, background, **static):
    _TRACES["render"] += 1
    if camera.eye.ndim == 2:
        img = jax.vmap(lambda cam, dep: _render_single(volume, table, cam, dep, **static))(
            camera, depths)
    else:
        img = _render_single(volume, table, camera, depths, **static)
    if background is not None:
        bg = jnp.asarray(background, img.dtype)
        bg = bg.reshape((1,) * (img.ndim - 1) + (3,))
        rgb = img[..., :3] + (1.0 - img[..., 3:]) * bg
        img = jnp.concatenate([rgb, jnp.ones_like(img[..., 3:])], axis=-1)
    return img


def render(
    volume: Volume,
    tf,
    camera: Camera,
    *,
    method: str = "frustum",
    formula: str = "kraus",
    n_slices: int | None = None,
    slice_distance: float | None = None,
    depths: Float[Array, " S"] | None = None,
    eps: float = DEFAULT_EPS,
    lookup: str = "linear",
    min_texel: bool = True,
    surfaceness: Surfaceness | None = None,
    shading: Phong | None = None,
    background=None,
    chunk: int = 16,
) -> Float[Array, "*n H W 4"]:
    """Render `volume` through `tf` seen by `camera`: premultiplied linear RGBA `(H, W, 4)`
    (`(N, H, W, 4)` for a batched camera from `orbit`/`stack_cameras`).

    `method`: `"post"`, `"segment"` or `"frustum"` (see the module notes); `formula`: `"kraus"`,
    `"engel"`, or `"exact"` (segment only). Slices: `n_slices`, or `slice_distance` (world units),
    or explicit `depths` `(S,)` along the view direction; default one slice per smallest voxel
    spacing. `lookup`: `"linear"` (exact integral tables; linear post-classification) or
    `"nearest"` (the paper's GPU lookups, `min_texel` as in `box_mean`). `surfaceness` (paper
    Eq. 10) and `shading` need the frustum's gradients (`method="frustum"`). `background`:
    an RGB colour composited behind (alpha becomes 1); default transparent black. `chunk`: slices
    per `jax.checkpoint` chunk (memory of reverse mode ~ slices / chunk carries).

    `tf` is a TF module, a `TFTable` or an `IntegralTable` with as many dimensions as the volume
    has fields. Compiled once per static configuration; differentiable w.r.t. TF parameters and
    volume values.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if formula not in ("kraus", "engel", "exact"):
        raise ValueError(f"formula must be 'kraus', 'engel' or 'exact', got {formula!r}")
    if formula == "exact" and method != "segment":
        raise ValueError("formula='exact' integrates along the ray: use method='segment'")
    if formula != "kraus" and method == "post":
        raise ValueError("method='post' classifies single samples; formula does not apply "
                         "(leave it at 'kraus')")
    if (surfaceness is not None or shading is not None) and method != "frustum":
        raise ValueError("surfaceness and shading need the frustum's gradients: "
                         "use method='frustum'")
    if not isinstance(volume, Volume):
        raise ValueError(f"volume must be a jaxvr.Volume, got {type(volume).__name__}")
    if not isinstance(camera, Camera):
        raise ValueError(f"camera must be a jaxvr.Camera, got {type(camera).__name__}")
    table = _as_integral_table(tf)
    if table.ndim != volume.n_fields:
        raise ValueError(f"tf has {table.ndim} dimensions but the volume has "
                         f"{volume.n_fields} fields")
    if surfaceness is not None and surfaceness.ndim != volume.n_fields:
        raise ValueError(f"surfaceness has {surfaceness.ndim} fields, the volume "
                         f"{volume.n_fields}")
    if int(chunk) < 1:
        raise ValueError(f"chunk must be >= 1, got {chunk}")
    if depths is None:
        if n_slices is None and slice_distance is None:
            slice_distance = float(min(volume.spacing))
        if camera.eye.ndim == 2:
            depths = jax.vmap(lambda c: slice_depths(volume, c, n_slices=n_slices,
                                                     slice_distance=slice_distance))(camera)
        else:
            depths = slice_depths(volume, camera, n_slices=n_slices,
                                  slice_distance=slice_distance)
    else:
        if n_slices is not None or slice_distance is not None:
            raise ValueError("give depths or n_slices/slice_distance, not both")
        depths = jnp.asarray(depths)
        if depths.ndim != 1 or depths.shape[0] < 2:
            raise ValueError(f"depths must have shape (S,) with S >= 2, got {depths.shape}")
        if camera.eye.ndim == 2:
            depths = jnp.broadcast_to(depths, (camera.eye.shape[0], depths.shape[0]))
    if background is not None:
        bg = np.asarray(background, np.float64) if not isinstance(background, jax.Array) \
            else background
        if bg.shape != (3,):
            raise ValueError(f"background must be an RGB triple, got shape {bg.shape}")
        background = tuple(float(x) for x in bg) if isinstance(bg, np.ndarray) else bg
    n_steps = depths.shape[-1] - (0 if method == "post" else 1)
    chunk = max(1, min(int(chunk), n_steps))
    return _render_impl(volume, table, camera, depths, background, method=method,
                        formula=formula, eps=eps, lookup=lookup, min_texel=min_texel,
                        surfaceness=surfaceness, shading=shading, chunk=chunk)


__all__ = ["METHODS", "Phong", "bounding_sphere", "camera_at", "render", "slice_depths"]
