"""Ray geometry and slice depths of the view-aligned renderer: the bounding sphere the slices
cover, their depths along the view direction, the rays' interval inside the box of voxel centres
(slab test), and the slabs of every march step in chunks."""

import math

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from . import _checks
from ._numerics import select_max, select_min
from .camera import Camera
from .volume import Volume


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
    if not isinstance(camera, Camera) or camera.eye.ndim != 1:
        raise ValueError("slice_depths takes one camera (for a batch: jax.vmap over it, or "
                         "resolve_depths)")
    centre, radius = bounding_sphere(volume)
    if (n_slices is None) == (slice_distance is None):
        raise ValueError("give exactly one of n_slices and slice_distance")
    if slice_distance is not None:
        step = _checks.real(slice_distance, "slice_distance", lo=0, lo_open=True)
        n = int(math.ceil(2 * radius / step - 1e-9)) + 1
    else:
        n = _checks.count(n_slices, "n_slices", minimum=2)
        step = 2 * radius / (n - 1)
    dt = camera.eye.dtype
    # the depths, their four chunked copies (`chunked_slabs`) and the tiles' chunk flags: at
    # least 8 numbers per slice before the first sample
    _checks.fits_in_memory(8.0 * n * np.dtype(dt).itemsize, f"{n} slices",
                           "slice_distance" if slice_distance is not None else "n_slices")
    zc = jnp.dot(jnp.asarray(centre, dt) - camera.eye, camera.forward)
    k = jnp.arange(n, dtype=dt)
    depths = zc - 0.5 * step * (n - 1) + step * k
    if camera.projection == "perspective":
        depths = select_max(depths, 1e-4 * radius)
    return depths


def resolve_depths(volume: Volume, camera: Camera, *, n_slices=None, slice_distance=None,
                   depths=None) -> Float[Array, "*n S"]:
    """The view-aligned slice depths `render` uses: `(S,)` for one camera, `(N, S)` for a
    batched one. From `n_slices` or `slice_distance` (`slice_depths`; neither given: one slice
    per smallest voxel spacing), or explicit `depths` `(S,)`, S >= 2 (shared by every view).
    Raises `ValueError` when both kinds are given or `depths` has the wrong shape."""
    batched = camera.eye.ndim == 2
    if depths is None:
        if n_slices is None and slice_distance is None:
            slice_distance = float(min(volume.spacing))
        one = lambda c: slice_depths(volume, c, n_slices=n_slices,  # noqa: E731
                                     slice_distance=slice_distance)
        return jax.vmap(one)(camera) if batched else one(camera)
    if n_slices is not None or slice_distance is not None:
        raise ValueError("give depths or n_slices/slice_distance, not both")
    depths = jnp.asarray(depths)
    if depths.ndim != 1 or depths.shape[0] < 2:
        raise ValueError(f"depths must have shape (S,) with S >= 2, got {depths.shape}")
    if not jnp.issubdtype(depths.dtype, jnp.floating):
        depths = depths.astype(camera.eye.dtype)
    _checks.finite(depths, "depths")
    if not _checks.is_tracer(depths) and not np.all(np.diff(np.asarray(depths)) > 0):
        raise ValueError(f"depths must be strictly increasing (front to back), got {depths}")
    if batched:
        depths = jnp.broadcast_to(depths, (camera.eye.shape[0], depths.shape[0]))
    return depths


def ray_box(origin, direction, lo, hi):
    """Slab test: depth interval `[t_in, t_out]` `(h, w)` of rays `origin + t direction` inside
    the axis-aligned box `[lo, hi]` (`t_in >= t_out` where the ray misses)."""
    t_in = jnp.full(origin.shape[:-1], -jnp.inf, origin.dtype)
    t_out = jnp.full(origin.shape[:-1], jnp.inf, origin.dtype)
    for a in range(3):
        o, d = origin[..., a], direction[..., a]
        moving = d != 0
        d_safe = jnp.where(moving, d, jnp.ones_like(d))
        t0, t1 = (lo[a] - o) / d_safe, (hi[a] - o) / d_safe
        near, far = select_min(t0, t1), select_max(t0, t1)
        inside = (o >= lo[a]) & (o <= hi[a])
        big = jnp.full_like(o, jnp.inf)
        near = jnp.where(moving, near, jnp.where(inside, -big, big))
        far = jnp.where(moving, far, jnp.where(inside, big, -big))
        t_in, t_out = select_max(t_in, near), select_min(t_out, far)
    return t_in, t_out


def chunked_slabs(depths, method: str, chunk: int):
    """The slabs of every step in chunks, each `(C, K)`: sample depth `z` (the back end; post:
    the slab's centre), the next step's `z_next`, and the slab `[z0, z1]`, from slice depths
    `(S,)`. Padded steps are empty slabs `[z_last, z_last]`."""
    if method == "post":
        mids = 0.5 * (depths[1:] + depths[:-1])
        first = depths[:1] - 0.5 * (depths[1:2] - depths[:1])
        last = depths[-1:] + 0.5 * (depths[-1:] - depths[-2:-1])
        z0s, z1s, zs = jnp.concatenate([first, mids]), jnp.concatenate([mids, last]), depths
    else:
        z0s, z1s, zs = depths[:-1], depths[1:], depths[1:]
    zs_c, z0_c, z1_c, zn_c = in_chunks(chunk, z1s[-1:], zs, z0s, z1s)
    return zs_c, zn_c, z0_c, z1_c


def in_chunks(chunk: int, fill, *steps):
    """Per-step arrays `(n,)` in chunks of `chunk` steps, each `(C, K)` (`C = ceil(n / K)`):
    padded with `fill` `(1,)` to whole chunks (padded steps are empty), then the first array's
    next-step values (shifted by one, its last repeated). Shared by both slicings."""
    n = steps[0].shape[0]
    n_chunks = -(-n // chunk)
    pad = n_chunks * chunk - n
    if pad:
        tail = jnp.broadcast_to(fill, (pad,))
        steps = tuple(jnp.concatenate([x, tail]) for x in steps)
    z = steps[0]
    return tuple(x.reshape(n_chunks, chunk)
                 for x in (*steps, jnp.concatenate([z[1:], z[-1:]])))


__all__ = ["bounding_sphere", "chunked_slabs", "in_chunks", "ray_box", "resolve_depths",
           "slice_depths"]
