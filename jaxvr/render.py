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

from . import _checks
from ._numerics import select_clip, select_max, select_min
from .camera import Camera, camera_at
from .integrals import (
    LOOKUPS,
    IntegralTable,
    _prefix_tables,
    box_mean,
    integral_table,
    point_value_planes,
)
from .preintegrate import (
    DEFAULT_EPS,
    _check_eps,
    _exact_segment,
    absolute_eps,
    colour_means,
    colour_planes,
    preintegrate_box_planes,
)
from .shearwarp import plan as shearwarp_plan
from .shearwarp import render_object
from .tf._base import AbstractTF, TFTable
from .tf.surfaceness import Surfaceness
from .volume import Volume

METHODS = ("post", "segment", "frustum")
SLICINGS = ("view", "object")
# `render`'s default slices per chunk, by slicing: view-aligned skipping in 8-slice chunks took
# 0.88-0.96x the time of 16-slice ones at 512^2 (post, segment, frustum on Table 1's scene and
# the CT head /4, 16-px tiles; one tile without skipping 1.02x, within noise), object-aligned
# renders 1.02-1.03x (Table 1's scene, m = 2; Marschner-Lobb 128^3, m = 1, equal); medians of
# alternated runs, ad hoc, docs/perf.md
DEFAULT_CHUNK = {"view": 8, "object": 16}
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

    def __check_init__(self):
        for name in ("ambient", "diffuse", "specular", "shininess"):
            value = getattr(self, name)
            if _checks.is_tracer(value):
                continue
            v = np.asarray(value)
            if not np.all(np.isfinite(v)) or np.any(v < 0):
                raise ValueError(f"Phong {name} must be finite and >= 0, got {value!r}")
        _checks.count(self.field, "Phong field", minimum=0)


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
        near, far = select_min(t0, t1), select_max(t0, t1)
        inside = (o >= lo[a]) & (o <= hi[a])
        big = jnp.full_like(o, jnp.inf)
        near = jnp.where(moving, near, jnp.where(inside, -big, big))
        far = jnp.where(moving, far, jnp.where(inside, big, -big))
        t_in, t_out = select_max(t_in, near), select_min(t_out, far)
    return t_in, t_out


def _as_integral_table(tf) -> IntegralTable:
    if isinstance(tf, IntegralTable):
        return tf
    if isinstance(tf, (AbstractTF, TFTable)):
        return integral_table(tf)
    raise ValueError(f"tf must be a transfer function, TFTable or IntegralTable, got "
                     f"{type(tf).__name__}")


def _check_fields(volume: Volume, table: IntegralTable | AbstractTF, surfaceness) -> None:
    """`ValueError` unless the integral table (or TF) and `surfaceness` (a `Surfaceness` or
    None) have as many fields as `volume` (shared by `render`, `render_reference` and `fit`)."""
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


# voxels per brick edge for empty-space skipping: FINE_BRICK where the volume has at most
# MAX_FINE_BRICKS such bricks, else BRICK. Finer bricks skip more, but classifying them costs
# more: with 4^3 bricks the CT head /2 (14336 of them) renders 1.08-1.17x faster at 512^2
# (Table 1's three methods), Marschner-Lobb 128^3 (32768) 0.85x (docs/per-sample.md)
BRICK = 8
FINE_BRICK = 4
MAX_FINE_BRICKS = 16384


def brick_edge(shape) -> int:
    """The brick edge (voxels) that skipping uses for a volume of `shape` `(nz, ny, nx)`."""
    fine = math.prod(max(1, -(-(int(n) - 1) // FINE_BRICK)) for n in shape)
    return FINE_BRICK if fine <= MAX_FINE_BRICKS else BRICK


def _brick_ranges(volume: Volume, brick: int | None = None):
    """Per-brick value ranges `(F, nbz, nby, nbx)` (min, max) over blocks of `brick + 1` voxels
    (bricks overlap by one voxel, so every trilinear sample inside a brick's box lies in its
    range), and the bricks' world boxes `(B, 3)` (lower, upper; `B = nbz nby nbx`, z-major).
    `brick`: the edge, default `brick_edge(volume.shape)`."""
    f = jax.lax.stop_gradient(volume.fields)
    nz, ny, nx = volume.shape
    edge = brick_edge(volume.shape) if brick is None else int(brick)
    nb = [max(1, -(-(n - 1) // edge)) for n in (nz, ny, nx)]

    def blocks(x, reduce, combine):
        # separable over the 3 axes: per axis, brick b's voxels [e b, min(e b + e, n - 1)]
        # (e = edge) are the block [e b, e b + e - 1] (a reshape of that axis in place; a last
        # partial block reduced apart) combined with the next block's first voxel (the last
        # voxel past the end). No edge-padded copy of the volume: 1.1-1.3 ms for 128^3 against
        # 3.8-4.5 ms with one, 11 against 70 ms for 256^3 (8^3 bricks, jitted alone, ad hoc;
        # XLA's reduce_window over 9^3 windows took 10 ms for 128^3).
        for axis, b in zip((1, 2, 3), nb, strict=True):
            n = x.shape[axis]
            head = (slice(None),) * axis
            full = n // edge
            parts = []
            if full:
                body = x[(*head, slice(0, full * edge))]
                body = body.reshape(x.shape[:axis] + (full, edge) + x.shape[axis + 1:])
                parts.append(reduce(body, axis=axis + 1))
            if n % edge:
                parts.append(reduce(x[(*head, slice(full * edge, None))], axis=axis,
                                    keepdims=True))
            own = jnp.concatenate(parts, axis=axis) if len(parts) > 1 else parts[0]
            own = own[(*head, slice(0, b))]
            nxt = x[(*head, slice(edge, None, edge))]
            if nxt.shape[axis] < b:
                nxt = jnp.concatenate([nxt, x[(*head, slice(n - 1, n))]], axis=axis)
            x = combine(own, nxt[(*head, slice(0, b))])
        return x

    hi = blocks(f, jnp.max, jnp.maximum)
    lo = blocks(f, jnp.min, jnp.minimum)
    lows, highs = [], []
    for n, b, o, sp in zip((nx, ny, nz), (nb[2], nb[1], nb[0]), volume.origin, volume.spacing,
                           strict=True):
        i = np.arange(b)
        lows.append(o + sp * i * edge)
        highs.append(o + sp * np.minimum(i * edge + edge, n - 1))
    gz, gy, gx = np.meshgrid(np.arange(nb[0]), np.arange(nb[1]), np.arange(nb[2]), indexing="ij")
    box_lo = np.stack([lows[0][gx], lows[1][gy], lows[2][gz]], -1)
    box_hi = np.stack([highs[0][gx], highs[1][gy], highs[2][gz]], -1)
    return lo, hi, box_lo.reshape(-1, 3), box_hi.reshape(-1, 3)


def _nonempty_bricks(volume, table, dt, tolerance=0.0, brick=None):
    """Which bricks can hold TF mass: `(B,)` bool, with their world boxes `(B, 3)` (lower,
    upper). A brick is empty when the TF's mean extinction over its value range, widened by one
    bin on each side (for linear and nearest lookups), is exactly 0 (`box_mean`); with
    `tolerance = t > 0` when no bin of that range has an extinction above `t / L` (`L =
    volume.diagonal`, of the box of voxel centres: the longest a ray runs inside the volume),
    so that the skipped samples of any ray add up to an optical depth of at most `t`.
    `brick`: the edge (default `brick_edge`)."""
    lo, hi, box_lo, box_hi = _brick_ranges(volume, brick)
    nf = volume.n_fields
    widen = jnp.asarray([(d[1] - d[0]) / r for d, r in zip(table.domain, table.shape,
                                                          strict=True)], dt)
    vlo = lo.reshape(nf, -1).T - widen[None]
    vhi = hi.reshape(nf, -1).T + widen[None]
    if tolerance > 0:  # the diagonal is > 0: every grid dimension >= 2, spacings > 0
        table = _significant_bins(table, float(tolerance) / volume.diagonal)
    return box_mean(table, vlo, vhi)[:, 0] > 0, box_lo, box_hi


def _significant_bins(table: IntegralTable, tau_min: float) -> IntegralTable:
    """The one-channel integral table of the indicator `tau > tau_min` of `table`'s bins (its
    box mean is > 0 exactly where some bin of the box has such an extinction)."""
    tau = jax.lax.stop_gradient(table.table[..., 0])
    ind = (tau > tau_min).astype(tau.dtype)
    prefix, _ = _prefix_tables(ind, jnp.zeros(ind.shape + (0,), ind.dtype))
    return IntegralTable(prefix, jnp.ones((), ind.dtype), table.domain, table.shape)


def _active_chunks(volume, table, camera, ts, n_ty, n_tx, chunk_lo, chunk_hi, dt,
                   tolerance=0.0):
    """Which `(tile, chunk)` pairs can see a non-empty brick: `(T, C)` bool.

    A brick is empty when the TF's mean extinction over its value range, widened by one bin on
    each side (for linear and nearest lookups), is exactly 0 (`box_mean` from the integral
    table). A pair is active when a non-empty brick's screen footprint (plus a 2-pixel margin)
    meets the tile and its depth range meets the chunk's slab. `tolerance`: see
    `_nonempty_bricks`."""
    nonempty, box_lo, box_hi = _nonempty_bricks(volume, table, dt, tolerance)
    corners = np.stack([np.where(np.array(c)[None, :] > 0, box_hi, box_lo)
                        for c in np.ndindex(2, 2, 2)], axis=1)  # (B, 8, 3)
    rel = jnp.asarray(corners, dt) - camera.eye.astype(dt)[None, None]
    depth = rel @ camera.forward.astype(dt)
    u = rel @ camera.right.astype(dt)
    v = rel @ camera.up.astype(dt)
    h, w = camera.image_size
    p = camera.pixel_size.astype(dt)
    if camera.projection == "perspective":
        near = 1e-6 * (1.0 + jnp.max(jnp.abs(depth)))
        behind = jnp.any(depth <= near, axis=1)
        dsafe = jnp.where(depth > near, depth, jnp.ones_like(depth))
        u, v = u / dsafe, v / dsafe
    else:
        behind = jnp.zeros(depth.shape[0], bool)
    col, row = u / p + w / 2, h / 2 - v / p
    margin = 2.0
    cmin, cmax = jnp.min(col, 1) - margin, jnp.max(col, 1) + margin
    rmin, rmax = jnp.min(row, 1) - margin, jnp.max(row, 1) + margin
    ty, tx = np.meshgrid(np.arange(n_ty), np.arange(n_tx), indexing="ij")
    r0, c0 = jnp.asarray(ty.reshape(-1) * ts, dt), jnp.asarray(tx.reshape(-1) * ts, dt)
    screen = (cmax[None] >= c0[:, None]) & (cmin[None] <= c0[:, None] + ts) & \
        (rmax[None] >= r0[:, None]) & (rmin[None] <= r0[:, None] + ts)
    screen = screen | behind[None]
    dlo, dhi = jnp.min(depth, 1), jnp.max(depth, 1)
    slack = 1e-4 * (dhi - dlo + 1.0)
    in_depth = (dhi[None] + slack[None] >= chunk_lo[:, None]) & \
        (dlo[None] - slack[None] <= chunk_hi[:, None])  # (C, B)
    hits = (screen & nonempty[None]).astype(dt) @ (in_depth & nonempty[None]).astype(dt).T
    return hits > 0


# about the pixels of a band of rows, by method (read by `render` at each call): an image
# rendered as one tile that has more runs in bands, one after another, so that the residuals a
# gradient recomputes per chunk scale with the band, not the image (memory figures in `render`'s
# docstring; the carries kept per chunk still scale with the image). Post's bands are 4x
# larger: a post sample costs more in smaller pieces (Table 1's scene, 512^2, 300 slices,
# skipping off: 31-32 ns in 4 bands or a 128 x 512 image, 27-28 ns in one piece; the forward in
# 4 bands 1.08x one piece at 100 slices, 1.16x at 300), while its residuals are small. Segment
# and frustum showed no such loss (frustum 0.85x, docs/perf.md; docs/per-sample.md).
BAND_PIXELS = {"post": 1 << 18, "segment": 1 << 16, "frustum": 1 << 16}


def _tiles(x, th, tw, n_ty, n_tx, corners):
    """Split a padded image array `(n_ty th [+1], n_tx tw [+1], ...)` into tiles
    `(T, th [+1], tw [+1], ...)`; corner arrays give overlapping tiles sharing their edges.
    Tiles as wide as the array (bands of rows) take its rows only."""
    e = 1 if corners else 0
    ri = (np.arange(n_ty)[:, None] * th + np.arange(th + e)[None])  # (n_ty, th+e)
    if n_tx == 1 and tw + e == x.shape[1]:
        return x[ri]
    ci = (np.arange(n_tx)[:, None] * tw + np.arange(tw + e)[None])
    t = x[ri[:, None, :, None], ci[None, :, None, :]]  # (n_ty, n_tx, th+e, tw+e, ...)
    return t.reshape(n_ty * n_tx, th + e, tw + e, *x.shape[2:])


def _chunked_slabs(depths, method: str, chunk: int):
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
    n_steps = zs.shape[0]
    n_chunks = -(-n_steps // chunk)
    pad = n_chunks * chunk - n_steps
    if pad:
        tail = jnp.broadcast_to(z1s[-1:], (pad,))
        zs, z0s, z1s = (jnp.concatenate([x, tail]) for x in (zs, z0s, z1s))
    zs_c, z0_c, z1_c = (x.reshape(n_chunks, chunk) for x in (zs, z0s, z1s))
    zn_c = jnp.concatenate([zs[1:], zs[-1:]]).reshape(n_chunks, chunk)
    return zs_c, zn_c, z0_c, z1_c


def _render_single(
    volume: Volume, table: IntegralTable, camera: Camera, depths, *, method, formula, eps,
    lookup, min_texel, surfaceness, shading, chunk, tile, skip_empty, early_termination,
    band_pixels, empty_tolerance,
):
    """One camera's view-aligned render (paper §4.2-4.3), premultiplied RGBA `(H, W, 4)`: the
    rays (pixel centres, and for `frustum` the pixel corners `(H + 1, W + 1)`), their slabs
    between consecutive `depths`, each slice sampled once and kept in the march's buffers (slice
    buffering), `_classify` per slab (frustum: eye-space gradients from the 8 corner samples),
    in one piece, in bands of rows, or in tiles through `_scheduled_tiles` when skipping."""
    dt = volume.dtype
    corners = method == "frustum"
    h, w = camera.image_size
    # tiles serve skipping only: without it one tile (a tiled render without skipping ran
    # one tile after another, 16 px tiles 1.8x the time of one, docs/perf.md)
    use_tiles = tile and (skip_empty or early_termination > 0)
    ts = min(int(tile), max(h, w)) if use_tiles else max(h, w)  # never pad past one image
    n_ty, n_tx = -(-h // ts), -(-w // ts)
    single = n_ty * n_tx == 1  # one tile: the image itself, not padded to a square
    # one tile of more than `band_pixels` (BAND_PIXELS) runs in bands of whole rows, one after
    # another
    n_b = 1 if not single else max(1, min(h, -(-h * w // band_pixels)))
    bh = -(-h // n_b)
    n_b = -(-h // bh)
    hp, wp = (n_b * bh, w) if single else (n_ty * ts, n_tx * ts)
    org, drc = (x.astype(dt) for x in camera.rays(corners=corners, size=(hp, wp)))
    oc, dc = (x.astype(dt) for x in camera.rays(corners=False, size=(hp, wp)))
    lo, hi = volume.bounds
    t_in, t_out = _ray_box(oc, dc, lo, hi)
    # rays that miss get an empty interval at 0 (their bounds may be +-inf)
    hit = t_out > t_in
    t_in = jnp.where(hit, t_in, jnp.zeros_like(t_in))
    t_out = jnp.where(hit, t_out, jnp.zeros_like(t_out))
    ray_len = jnp.sqrt(jnp.sum(dc * dc, axis=-1))  # world length per unit depth
    depths = depths.astype(dt)
    eps_abs = absolute_eps(eps, table, dt)
    pixel = camera.pixel_size.astype(dt)

    zs_c, zn_c, z0_c, z1_c = _chunked_slabs(depths, method, chunk)
    n_chunks = zs_c.shape[0]
    n_tiles = n_ty * n_tx
    if skip_empty:
        active = _active_chunks(volume, table, camera, ts, n_ty, n_tx, jnp.min(z0_c, 1),
                                jnp.max(z1_c, 1), dt, empty_tolerance)
    else:
        active = jnp.ones((n_tiles, n_chunks), bool)

    def tile_functions(t_org, t_drc, t_in_, t_out_, t_len):
        """`sample(z)` and `colour(prev, cur, z0, z1)` of one tile's rays."""
        size = t_in_.shape

        def sample(z):
            return volume.sample(t_org + z * t_drc)

        def inside_length(z0, z1):
            a = select_clip(z0, t_in_, t_out_)
            b = select_clip(z1, t_in_, t_out_)
            return select_max(b - a, 0.0) * t_len

        def pixel_size_at(z):
            p = pixel if camera.projection == "orthographic" else pixel * z
            return jnp.broadcast_to(p, size)

        def colour(prev, cur, z0, z1):
            d = inside_length(z0, z1)
            grad = None
            if method == "frustum" and (surfaceness is not None or shading is not None):
                dz = jnp.broadcast_to(select_max(z1 - z0, 1e-30 * jnp.ones_like(z1)), size)
                grad = _eye_gradient_frustum(prev, cur, pixel_size_at(z0),
                                             pixel_size_at(z1), dz)
            return _classify(table, prev, cur, d, grad, method=method, formula=formula,
                             eps=eps, eps_abs=eps_abs, lookup=lookup, min_texel=min_texel,
                             surfaceness=surfaceness, shading=shading)

        return sample, colour

    def render_tile(args):
        t_org, t_drc, t_in_, t_out_, t_len, t_active = args
        size = t_in_.shape
        sample, colour = tile_functions(t_org, t_drc, t_in_, t_out_, t_len)
        acc0 = jnp.zeros((*size, 4), dt)
        prev0 = sample(depths[0]) if method != "post" else jnp.zeros(
            (1, 1, volume.n_fields), dt)

        def scan_all(_):
            return _march(sample, colour, acc0, prev0, (zs_c, zn_c, z0_c, z1_c, t_active),
                          method=method, skip_empty=skip_empty,
                          early_termination=early_termination)

        if skip_empty:
            return jax.lax.cond(jnp.any(t_active), scan_all, lambda _: acc0, None)
        return scan_all(None)

    def split(th, tw, n_y, n_x):  # the rays' arrays in tiles `(n_y n_x, th [+1], tw [+1], ...)`
        return tuple(_tiles(a, th, tw, n_y, n_x, c) for a, c in
                     ((org, corners), (drc, corners), (t_in, False), (t_out, False),
                      (ray_len, False)))

    if single and n_b == 1:
        return render_tile((org, drc, t_in, t_out, ray_len, active[0]))
    if single:  # bands: the image's chunk test for each
        banded = (*split(bh, w, n_b, 1), jnp.broadcast_to(active, (n_b, n_chunks)))
        return jax.lax.map(render_tile, banded).reshape(hp, w, 4)[:h]
    # several tiles only with skipping or early termination (`use_tiles`)
    tiled = (*split(ts, ts, n_ty, n_tx), active)
    out = _scheduled_tiles(tile_functions, tiled, (zs_c, zn_c, z0_c, z1_c), method=method,
                           early_termination=early_termination, n_fields=volume.n_fields, dt=dt)
    img = out.reshape(n_ty, n_tx, ts, ts, 4).transpose(0, 2, 1, 3, 4).reshape(hp, wp, 4)
    return img[:h, :w]


def auto_tile(image_size) -> int:
    """`render`'s default tile edge (`tile="auto"`) for an `(H, W)` image: `max(H, W) / 32`
    pixels, at least 16. A brick's footprint grows with the image, and so does the tile that
    skips best (8-slice chunks, 300 slices, Table 1's scene, docs/perf.md; medians of alternated
    runs, ad hoc): 16 px at 256^2 (bone 3.3x, 32 px 2.7x) and at 512^2 (against 32 px: post
    1.01-1.10x -- the bone TF, Table 1's 2-D TF, the CT head /4 of the matched-error run with
    empty_tolerance 1e-3 --, segment 1.03x, frustum 1.10x faster), 32 px at 1024^2 (post
    1.83 s against 2.00 s with 16 px and 2.31 s with 64; frustum 6.98 / 7.23 / 7.60 s)."""
    return max(16, round(max(int(n) for n in image_size) / 32))


def resolve_tile(tile, image_size) -> int | None:
    """`render`'s `tile` argument checked, with `"auto"` resolved for an `(H, W)` image: an int
    >= 1 or None; a `ValueError` naming `tile` otherwise."""
    if isinstance(tile, str):
        if tile != "auto":
            raise ValueError(f"tile must be an int >= 1, 'auto' or None, got {tile!r}")
        return auto_tile(image_size)
    return None if tile is None else _checks.count(tile, "tile")


# pixels per batch of tiles in `_scheduled_tiles`: XLA on CPU runs each kernel at a fixed cost,
# so a batch of small tiles shares one launch. Post runs full batches of BIG_BATCHES x
# BATCH_PIXELS first, then full ones of BATCH_PIXELS, then the rest in batches of BATCH_PIXELS
# / 8: its samples are cheap, so the fixed cost weighs (the CT head at 512^2 with every pair
# active: 1.65x the one-piece time in 16384-px batches, 1.27x in 65536-px ones; 65536-px
# batches alone made Table 1's post 1.19x slower, where few tiles are active). Segment and
# frustum gained 0-4% and lost up to 6% with them (docs/per-sample.md), and keep one size.
BATCH_PIXELS = 16384
BIG_BATCHES = {"post": 4, "segment": 1, "frustum": 1}
# the rest runs in eighths of a batch only in images of at least this many tiles (128^2 px in
# 16-px tiles), else in full batches: each batch size is one more copy of the march to compile,
# and a small image's time is its compile (at 64^2 about 35-45% less compiling,
# docs/per-sample.md)
EIGHTHS_MIN_TILES = 64


def _scheduled_tiles(tile_functions, tiled, xs, *, method, early_termination, n_fields, dt):
    """Render the tiles of `tiled` (`(org, drc, t_in, t_out, ray_len)`, each `(T, ...)`, and
    `active` `(T, C)`) chunk by chunk, each chunk only on its active tiles, a batch of them at
    once: premultiplied RGBA `(T, ts, ts, 4)`.

    The tiles' accumulators (and sample buffers) are the state of a scan over the `C` chunks.
    In chunk `c` the tiles with `active[:, c]` (and, with `early_termination = t`, not yet of
    opacity >= 1 - t everywhere) are moved to the front of a tile order and run in full
    batches of `BIG_BATCHES[method] kb` tiles, then full ones of `kb = BATCH_PIXELS / ts^2` tiles
    (`vmap`), then the rest in batches of `kb / 8` (in full ones in images of fewer than
    `EIGHTHS_MIN_TILES` tiles; XLA on CPU runs each kernel at a fixed cost, so that small
    batches throughout cost as much as one size of large ones leaves empty), each batch under
    a `cond` that passes the state
    through when it holds no active tile, and writes its tiles back in place (the batches of a
    chunk hold disjoint tiles). A tile's sample buffers go stale in the chunks it skips and are
    sampled afresh (2 slices; post 1) in the next chunk it runs. So a skipped
    (tile, chunk) pair costs nothing, and a small tile no kernel launches of its own: the
    per-tile loop this replaces (one tile's chunks after another, a `cond` per pair) paid XLA's
    fixed cost per kernel per tile, so that tiles below 64 px cost more than they skipped
    (docs/perf.md). `xs = (z, z_next, z0, z1)` `(C, K)` as in `_march`.

    Reverse mode: each chunk runs under `jax.checkpoint` (one state per chunk is kept) and so
    does each batch inside it (its steps' residuals are held for one batch at a time): 76 /
    89 MB of XLA temp for a 128^2, 96-slice gradient with 64 / 16 px tiles, against 308 / 499
    MB without the chunk checkpoint, and no slower (ad hoc, frustum, in batches of one size; a
    post batch of `BIG_BATCHES["post"] kb` tiles holds that many times the residuals)."""
    org, drc, t_in, t_out, t_len, active = tiled
    n_t, ts = t_in.shape[0], t_in.shape[1]
    kb = max(1, min(n_t, BATCH_PIXELS // (ts * ts)))
    # batch sizes in tiles, largest first: full batches of each but the last, which takes the
    # rest
    sizes = {min(n_t, BIG_BATCHES[method] * kb), kb}
    if n_t >= EIGHTHS_MIN_TILES:
        sizes.add(max(1, kb // 8))
    sizes = sorted(sizes, reverse=True)
    post = method == "post"
    corner = org.shape[1]
    buf_shape = (n_t, 1, 1, n_fields) if post else (n_t, corner, corner, n_fields)

    def batch_run(rays, acc_b, prev_b, cur_b, fresh_b, x):
        """Chunk `x` on a batch of `size` tiles (their rays, accumulators and sample buffers,
        each `(size, ...)`; `fresh_b`: whose buffers are current): the new accumulators and
        buffers."""
        z, z_next, z0, z1 = x

        def sample_all(zz):
            return jax.vmap(lambda *r: tile_functions(*r)[0](zz))(*rays)

        def resample(_):  # stale buffers: the tile skipped the chunk before
            keep = fresh_b[:, None, None, None]
            cur_n = jnp.where(keep, cur_b, sample_all(z[0]))
            prev_n = prev_b if post else jnp.where(keep, prev_b, sample_all(z0[0]))
            return prev_n, cur_n

        prev_b, cur_b = jax.lax.cond(jnp.all(fresh_b), lambda _: (prev_b, cur_b), resample,
                                     None)

        def run_one(r, acc_t, prev_t, cur_t):
            sample, colour = tile_functions(*r)
            return _march_chunk(sample, colour, (acc_t, prev_t, cur_t),
                                (z, z_next, z0, z1, True), method=method, skip_empty=False,
                                early_termination=0.0)

        return jax.vmap(run_one)(rays, acc_b, prev_b, cur_b)

    def chunk_step(state, x):
        acc, prev, cur, fresh = state
        xc, act = x[:4], x[4]
        go = act
        if early_termination > 0:
            opaque = jnp.min(acc[3].reshape(n_t, -1), axis=1) >= 1.0 - early_termination
            go = go & ~opaque
        n = jnp.sum(go, dtype=jnp.int32)
        # active tiles first, those with stale sample buffers first among them: only their
        # batches resample
        key = jnp.where(go, 0, 2) + fresh.astype(jnp.int32)
        order = jnp.argsort(key, stable=True).astype(jnp.int32)
        # padded so that no batch's slice runs past the end (a dynamic slice would be shifted)
        order = jnp.concatenate([order, jnp.full((2 * sizes[0],), n_t - 1, jnp.int32)])
        valid = jnp.arange(order.shape[0], dtype=jnp.int32) < n

        def one_batch(st, start, size, go_b):
            # the batches of a chunk hold disjoint tiles: each reads the chunk's state and
            # writes its own tiles in place; a batch without an active tile passes through
            ids = jax.lax.dynamic_slice(order, (start,), (size,))
            vb = jax.lax.dynamic_slice(valid, (start,), (size,))

            def run(st):
                acc_s, prev_s, cur_s = st
                rays = tuple(a[ids] for a in (org, drc, t_in, t_out, t_len))
                acc_b, prev_b, cur_b = jax.checkpoint(batch_run)(
                    rays, tuple(a[ids] for a in acc_s), prev_s[ids], cur_s[ids],
                    fresh[ids] | ~vb, xc)
                dest = jnp.where(vb, ids, n_t)  # padded slots: out of range, dropped
                acc_s = tuple(a.at[dest].set(v, mode="drop")
                              for a, v in zip(acc_s, acc_b, strict=True))
                if not post:
                    prev_s = prev_s.at[dest].set(prev_b, mode="drop")
                return acc_s, prev_s, cur_s.at[dest].set(cur_b, mode="drop")

            return jax.lax.cond(go_b, run, lambda st: st, st)

        # full batches of each size, the rest in the smallest: a kernel costs XLA on CPU a
        # fixed time, so small batches throughout cost as much as the slots that one size of
        # large batches leaves empty
        st, pos = (acc, prev, cur), jnp.zeros((), jnp.int32)
        for level, size in enumerate(sizes):
            last = level == len(sizes) - 1
            n_here = -(-(n - pos) // size) if last else (n - pos) // size
            slots = -(-(n_t if level == 0 else sizes[level - 1]) // size)

            def body(st, j, pos=pos, size=size, n_here=n_here):
                return one_batch(st, pos + j * size, size, j < n_here), None

            st = jax.lax.scan(body, st, jnp.arange(slots, dtype=jnp.int32))[0]
            pos = pos + n_here * size
        acc, prev, cur = st
        return (acc, prev, cur, go), None

    acc0 = tuple(jnp.zeros(t_in.shape, dt) for _ in range(4))
    state = (acc0, jnp.zeros(buf_shape, dt), jnp.zeros((n_t, corner, corner, n_fields), dt),
             jnp.zeros((n_t,), bool))
    acc = jax.lax.scan(jax.checkpoint(chunk_step), state, (*xs, active.T))[0][0]
    return jnp.stack(acc, axis=-1)


def _march(sample, colour, acc0, prev0, xs, *, method, skip_empty, early_termination,
           counted=None):
    """Front-to-back compositing over chunks of slices, shared by both slicings; returns the
    accumulated premultiplied RGBA, the shape of `acc0` `(..., 4)`.

    `xs = (z, z_next, z0, z1, active)`, each `(C, K)` (chunks x steps) but `active` `(C,)`:
    step `(c, k)` samples at `z`, composites the slab `[z0, z1]` by `colour(prev, cur, z0, z1)
    -> ((r, g, b), alpha)`, and takes the next step's samples at `z_next`. The next samples are
    carried (a loop carry is materialised once; a sample used directly is an elementwise
    producer that XLA fuses into -- and recomputes in -- each of its consumers: 8x for post).
    The accumulator is carried as 4 separate planes and `colour` returns planes `((r, g, b),
    alpha)`: XLA on CPU composites a channel-last `(..., 4)` array 4x slower (docs/perf.md).
    Each chunk runs under `jax.checkpoint`; with `skip_empty` a chunk whose `active` is False
    only keeps the sample buffers current, and with `early_termination = t` a chunk is skipped
    once every pixel (of `counted`, a bool mask like `acc0[..., 0]`; default all) has opacity
    >= 1 - t. `prev0` is the first slab's front sample (post: a placeholder)."""
    def chunk_body(carry, x):
        return _march_chunk(sample, colour, carry, x, method=method, skip_empty=skip_empty,
                            early_termination=early_termination, counted=counted), None

    first = sample(xs[0][0, 0])
    planes = tuple(acc0[..., c] for c in range(4))
    out = jax.lax.scan(jax.checkpoint(chunk_body), (planes, prev0, first), xs)[0][0]
    return jnp.stack(out, axis=-1)


def _march_chunk(sample, colour, carry, x, *, method, skip_empty, early_termination,
                 counted=None, keep_samples=True):
    """One chunk of `_march`: `carry = (acc, prev, cur)` (acc: 4 planes; prev, cur: the
    samples), `x = (z, z_next, z0, z1, active)` with `(K,)` steps and a scalar `active`. A
    skipped chunk keeps the sample buffers current (`keep_samples`; not needed by a caller that
    samples afresh for the next chunk)."""
    def step(carry, x):
        acc, prev, cur = carry
        z_next, z0, z1 = x
        rgb, alpha = colour(prev, cur, z0, z1)
        t = 1.0 - acc[3]
        acc = tuple(a + t * c for a, c in zip(acc, (*rgb, alpha), strict=True))
        keep = prev if method == "post" else cur  # post needs no previous sample
        return (acc, keep, sample(z_next)), None

    z, z_next, z0, z1, act = x

    def run(c):
        return jax.lax.scan(step, c, (z_next, z0, z1))[0]

    def skip(c):  # keep the sample buffers current for the next chunk
        if not keep_samples:
            return c
        acc, prev, _ = c
        return acc, (prev if method == "post" else sample(z[-1])), sample(z_next[-1])

    if not (skip_empty or early_termination > 0):
        return run(carry)
    go = act
    if early_termination > 0:
        opacity = carry[0][3]
        if counted is not None:
            opacity = jnp.where(counted, opacity, 1.0)
        go = go & (jnp.min(opacity) < 1.0 - early_termination)
    return jax.lax.cond(go, run, skip, carry)


def _box_of(samples):
    """Per-field `(min, max)` of a list of equal-shape sample arrays, by selections
    (`_numerics.select_max`): `jnp.min`'s derivative, which compares each sample with the
    result, is 0/0 = NaN where XLA recomputes a fused sample with other rounding (seen with
    object slicing)."""
    lo = hi = samples[0]
    for x in samples[1:]:
        lo, hi = select_min(x, lo), select_max(x, hi)
    return lo, hi


def _classify(table, prev, cur, d, grad, *, method, formula, eps, eps_abs, lookup, min_texel,
              surfaceness, shading):
    """Premultiplied colour `(r, g, b)` and `alpha`, arrays `(H, W)`, of one slab from its
    samples: `post` classifies `cur` `(H, W, F)`; `segment` pre-integrates the pair `prev`, `cur`
    `(H, W, F)`; `frustum` the box of the 8 corner samples `prev`, `cur` `(H + 1, W + 1, F)`,
    with the eye-space gradient `grad` `(H, W, F, 3)` (or None) for surfaceness and shading.
    `d` `(H, W)`: the slab's length along each pixel's ray. Shared by both slicings."""
    if method == "post":
        mean = point_value_planes(table, table.to_bin_planes(cur),
                                  interpolation="nearest" if lookup == "nearest" else "linear",
                                  channels=table.lookup_channels)
        return colour_planes(mean[0], colour_means(table, mean), d, formula="kraus",
                             eps_abs=eps_abs)
    if method == "segment" and formula == "exact":
        rgb, alpha = _exact_segment(table, prev, cur, d)
        return tuple(rgb[..., c] for c in range(3)), alpha
    if method == "segment":
        s_min, s_max = _box_of([prev, cur])
    else:
        s_min, s_max = _box_of([*_quad(prev), *_quad(cur)])
    rgb, alpha = preintegrate_box_planes(
        table, s_min, s_max, d, formula=formula, eps_abs=eps_abs, lookup=lookup,
        min_texel=min_texel, surfaceness=surfaceness,
        gradient=None if surfaceness is None else _safe_norm(grad),
    )
    if shading is not None:
        shaded = _shade(jnp.stack(rgb, axis=-1), alpha, grad, shading)
        rgb = tuple(shaded[..., c] for c in range(3))
    return rgb, alpha


def _quad(s):
    """The 4 corner samples of each pixel, 4 arrays `(H, W, F)`, from a corner grid
    `(H+1, W+1, F)` (a list, not a stacked array: the min/max fuse with the slices)."""
    return [s[:-1, :-1], s[:-1, 1:], s[1:, :-1], s[1:, 1:]]


@eqx.filter_jit
def _render_impl(volume, table, camera, depths, background, **static):
    _TRACES["render"] += 1
    layouts = static.pop("layouts")
    if layouts is not None:  # object-aligned slices (jaxvr.shearwarp)
        for key in ("surfaceness", "shading", "tile", "band_pixels"):
            static.pop(key)
        one = lambda cam: render_object(volume, table, cam, layouts, **static)  # noqa: E731
        img = jax.lax.map(one, camera) if camera.eye.ndim == 2 else one(camera)
    elif camera.eye.ndim == 2:
        one = lambda args: _render_single(volume, table, *args, **static)  # noqa: E731
        if static["skip_empty"] or static["early_termination"] > 0:
            # one camera after another, so that the skipping conds stay conds (under vmap a
            # cond evaluates both branches)
            img = jax.lax.map(one, (camera, depths))
        else:
            img = jax.vmap(one)((camera, depths))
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
    chunk: int | None = None,
    tile: int | str | None = "auto",
    skip_empty: bool = True,
    empty_tolerance: float = 0.0,
    early_termination: float = 0.0,
    slicing: str = "view",
    oversample: int = 1,
) -> Float[Array, "*n H W 4"]:
    """Render `volume` through `tf` seen by `camera`: premultiplied linear RGBA `(H, W, 4)`
    (`(N, H, W, 4)` for a batched camera from `orbit`/`stack_cameras`), in the volume's dtype
    (float32 or float64): the TF's tables are cast to it, and a gradient w.r.t. the TF comes
    back in the TF's own dtype.

    `method`: `"post"`, `"segment"` or `"frustum"` (see the module notes); `formula`: `"kraus"`,
    `"engel"`, or `"exact"` (segment only). Slices: `n_slices`, or `slice_distance` (world units),
    or explicit `depths` `(S,)` along the view direction; default one slice per smallest voxel
    spacing. `lookup`: `"linear"` (exact integral tables; linear post-classification) or
    `"nearest"` (the paper's GPU lookups, `min_texel` as in `box_mean`). `surfaceness` (paper
    Eq. 10) and `shading` need the frustum's gradients (`method="frustum"`). `background`:
    an RGB colour composited behind (alpha becomes 1); default transparent black. `chunk`: slices
    per `jax.checkpoint` chunk (memory of reverse mode ~ slices / chunk carries), also the depth
    granularity of skipping; default 8 with view-aligned slices (`DEFAULT_CHUNK`), 16 with
    object-aligned ones. Rendered as one
    tile, an image of more than `BAND_PIXELS[method]` pixels (65536; post 262144) runs in bands
    of whole rows (about that many pixels each) one after another, so that the residuals a
    gradient recomputes per chunk scale with the band; the carries kept per chunk still scale
    with the image (300 slices, 16 per chunk: frustum 0.39 GB of XLA temp at 512^2, 0.73 GB at
    1024^2, against 1.12 and 4.49 GB in one piece, forward and gradient as fast on CPU; post,
    whose samples cost more in smaller pieces, one piece at 512^2, 0.79 GB at 1024^2 against
    2.01 GB in one piece). With `early_termination` and `tile=None` the test is then per band.

    Skipping (each exact or bounded): the image is rendered in `tile` x `tile` pixel tiles
    (`None`, or neither `skip_empty` nor `early_termination`: one tile; frustum tiles share
    their edge samples, so a tile size `t` samples `(1 + 1/t)^2` times the corner grid). With
    `skip_empty` a chunk of slices is skipped in a tile when no non-empty brick of 4^3 voxels
    (8^3 in a volume of more than 16384 such bricks, `brick_edge`; always 8^3 with
    `slicing="object"`)
    (mean TF extinction over its value range exactly 0, from the integral table) projects into
    the tile within the chunk's depth range: the image is unchanged. A TF that is nowhere exactly
    0 (a Gaussian mixture, a fitted TF) leaves no brick empty; `empty_tolerance=t > 0` counts a
    brick as empty when no TF bin of its value range has an extinction above `t / L` (`L` the
    diagonal of the box of voxel centres): the samples skipped on any ray then add up to an
    optical depth of at most `t`, so each pixel's alpha changes by at most `1 - e^-t` and each
    colour channel by at most `t c + (e^t - 1) C` (`c` the largest colour channel a sample can
    take: the TF's, times `ambient + diffuse` plus `specular` with `shading`; `C` the pixel's
    value), about `2 t` for colours <= 1 (not with `surfaceness`, which rescales the
    extinction). Like `early_termination` it is a static float, and it applies only with
    `skip_empty`. `early_termination=t > 0`
    skips a tile's remaining chunks once every pixel's opacity is >= 1 - t: each pixel then
    changes by at most t. Each chunk runs on its active tiles only, a batch of tiles at a time
    (`_scheduled_tiles`), so small tiles skip finely at no extra cost per tile; `"auto"` (the
    default) is `auto_tile(camera.image_size)`, 16 px up to 512^2 (3.3x on the CT head's bone at
    256^2, docs/perf.md), 32 px at 1024^2.
    Batched cameras render one after another when skipping is on (a cond under vmap runs both
    branches), in parallel otherwise; under a `jax.vmap` of your own (over TFs, say) the conds
    run both branches too, so there `skip_empty=False` is faster (64^2 frustum, 2 TFs: 16 ms
    against 64 ms with skipping, ad hoc). Derivatives: a skipped chunk contributes nothing, also to
    the derivative w.r.t. the TF entries that are zero over its bricks' value ranges (nonzero
    without skipping); `jaxvr.fit` renders with `skip_empty=False`.

    `slicing`: `"view"` (view-aligned slices, every sample a trilinear gather) or `"object"`
    (orthographic cameras only: the volume's own slices along the principal axis, sampled
    without gathers, composited into an intermediate image of `oversample` pixels per voxel
    and warped to the output -- shear-warp, `jaxvr.shearwarp`). With `"object"`, `n_slices` /
    `slice_distance` count slices along the principal axis (default: one per voxel slice),
    `depths`, `tile`, `surfaceness` and `shading` do not apply, batched cameras render one
    after another, and a chunk spans at most ~16 voxel slices (fewer slices per chunk when the
    slices are far apart).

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
    if shading is not None and not isinstance(shading, Phong):
        raise ValueError(f"shading must be a jaxvr.Phong or None, got {type(shading).__name__}")
    if (surfaceness is not None or shading is not None) and method != "frustum":
        raise ValueError("surfaceness and shading need the frustum's gradients: "
                         "use method='frustum'")
    if lookup not in LOOKUPS:
        raise ValueError(f"lookup must be one of {LOOKUPS}, got {lookup!r}")
    _check_eps(eps)
    if not isinstance(volume, Volume):
        raise ValueError(f"volume must be a jaxvr.Volume, got {type(volume).__name__}")
    if volume.dtype not in (jnp.float32, jnp.float64):
        raise ValueError(f"render needs a float32 or float64 volume, got {volume.dtype} (build "
                         "the Volume from float32 fields)")
    if not isinstance(camera, Camera):
        raise ValueError(f"camera must be a jaxvr.Camera, got {type(camera).__name__}")
    table = _as_integral_table(tf)
    _check_fields(volume, table, surfaceness)
    if table.tau_scale.dtype != volume.dtype:  # e.g. a float64 TF (x64) on a float32 volume
        table = jax.tree_util.tree_map(lambda a: a.astype(volume.dtype), table)
    if shading is not None and shading.field >= volume.n_fields:
        raise ValueError(f"shading.field = {shading.field}, but the volume has "
                         f"{volume.n_fields} field(s)")
    if slicing not in SLICINGS:
        raise ValueError(f"slicing must be one of {SLICINGS}, got {slicing!r}")
    if chunk is None:
        chunk = DEFAULT_CHUNK[slicing]
    chunk = _checks.count(chunk, "chunk")
    layouts = None
    if slicing == "object":
        if camera.projection != "orthographic":
            raise ValueError("slicing='object' (shear-warp) supports orthographic cameras only; "
                             "use slicing='view' for a perspective camera")
        if surfaceness is not None or shading is not None:
            raise ValueError("slicing='object' has no eye-space gradients: surfaceness and "
                             "shading need slicing='view' with method='frustum'")
        if depths is not None:
            raise ValueError("slicing='object' slices the volume along its principal axis: give "
                             "n_slices or slice_distance, not depths")
        if n_slices is not None and slice_distance is not None:
            raise ValueError("give n_slices or slice_distance, not both")
        if n_slices is not None:
            n_slices = _checks.count(n_slices, "n_slices", minimum=2)
        if slice_distance is not None:
            slice_distance = _checks.real(slice_distance, "slice_distance", lo=0, lo_open=True)
        oversample = _checks.count(oversample, "oversample", maximum=8)
        layouts = shearwarp_plan(volume, camera, n_slices=n_slices,
                                 slice_distance=slice_distance, oversample=int(oversample))
        n_steps = min(lay[1] for lay in layouts) - (0 if method == "post" else 1)
        depths = jnp.zeros((2,), volume.dtype)  # unused
        if camera.eye.ndim == 2:
            depths = jnp.broadcast_to(depths, (camera.eye.shape[0], 2))
        if not 0.0 <= float(early_termination) < 1.0:
            raise ValueError(f"early_termination must be in [0, 1), got {early_termination}")
    else:
        depths = resolve_depths(volume, camera, n_slices=n_slices,
                                slice_distance=slice_distance, depths=depths)
    if background is not None:
        bg = np.asarray(background, np.float64) if not isinstance(background, jax.Array) \
            else background
        if bg.shape != (3,):
            raise ValueError(f"background must be an RGB triple, got shape {bg.shape}")
        _checks.finite(bg, "background")
        background = tuple(float(x) for x in bg) if isinstance(bg, np.ndarray) else bg
    tile = resolve_tile(tile, camera.image_size)
    if not 0.0 <= float(early_termination) < 1.0:
        raise ValueError(f"early_termination must be in [0, 1), got {early_termination}")
    if not 0.0 <= float(empty_tolerance) < 1.0:
        raise ValueError(f"empty_tolerance must be in [0, 1), got {empty_tolerance}")
    if float(empty_tolerance) > 0 and surfaceness is not None:
        raise ValueError("empty_tolerance bounds the skipped optical depth by the TF's extinction, "
                         "which surfaceness (Eq. 10) rescales: use empty_tolerance=0 with it")
    if layouts is None:
        n_steps = depths.shape[-1] - (0 if method == "post" else 1)
    chunk = max(1, min(int(chunk), n_steps))
    return _render_impl(volume, table, camera, depths, background, method=method,
                        formula=formula, eps=eps, lookup=lookup, min_texel=min_texel,
                        surfaceness=surfaceness, shading=shading, chunk=chunk,
                        tile=tile, skip_empty=bool(skip_empty),
                        empty_tolerance=float(empty_tolerance) if skip_empty else 0.0,
                        early_termination=float(early_termination), layouts=layouts,
                        band_pixels=int(BAND_PIXELS[method]))


__all__ = ["METHODS", "SLICINGS", "Phong", "auto_tile", "bounding_sphere", "camera_at", "render",
           "slice_depths"]
