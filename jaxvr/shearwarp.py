"""Object-aligned slicing (shear-warp factorisation, Lacroute & Levoy 1994) for orthographic
cameras: `render(..., slicing="object")`.

The view-aligned renderer (`jaxvr.render`, the default) samples every slice at arbitrary
world points: 8 gathers per trilinear sample. Here the slices are the volume's own voxel slices
along the *principal axis* (the axis most parallel to the view direction, in voxel units), and
the rays are those of an *intermediate image* aligned with the slices and sheared with them: in
slice `k` the ray of intermediate pixel `(U, V)` passes through voxel coordinates
`(U + k s_i, V + k s_j)`, `s_i = v_i / v_k`, `s_j = v_j / v_k` (`v`: the view direction in voxel
units). Every sample of a slice therefore has the *same* interpolation weights: a slice is
sampled by placing it in a buffer at an integer offset and blending 4 shifted windows with 4
scalar weights (and 2 slices with 2 weights between voxel slices) -- no gathers. The composited
intermediate image is then warped to the output pixels by one bilinear lookup per pixel (the
only gather besides the TF lookups).

Methods, formulas, lookups and TFs are those of the view-aligned renderer (`_classify.classify`);
a slab of intermediate pixel `(U, V)` between slices `k0` and `k1` has the exact length of its
ray inside the box of voxel centres, `(min(k1, kb) - max(k0, ka))^+ / |v_k|` world units. The
frustum of an intermediate pixel has its 8 corners at `(U +- 1/2m, V +- 1/2m)` on the two
slices. `oversample = m` sets the intermediate image's resolution to `m` pixels per voxel
(VolPack's is 1): its samples fall into `m^2` phases, each with constant weights.

What differs from view-aligned slicing: the sampling rate along a ray is one per slice along the
principal axis (the world step `1 / |v_k|` grows to sqrt(3) voxels at 45 degrees on two axes), and
the output is a resampling of the intermediate image, so the error has an image-space part that
falls with `oversample`. Perspective cameras (whose shear-warp needs a per-slice scale) and
surfaceness/shading (which need eye-space gradients) are not supported here: `render` raises a
`ValueError` naming them.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental.layout import Layout, with_layout_constraint

from . import _checks
from ._classify import Integration, classify
from ._march import march_chunk
from ._numerics import select_clip, select_max, select_min
from ._skipping import BRICK, nonempty_bricks
from ._slicing import in_chunks
from ._tiling import Schedule
from .camera import Camera
from .preintegrate import absolute_eps
from .volume import Volume

# slice axis (world x=0, y=1, z=2) -> the two in-slice world axes (i, j)
_INPLANE = {0: (2, 1), 1: (2, 0), 2: (1, 0)}


def plan(volume: Volume, camera: Camera, *, n_slices, slice_distance, oversample: int):
    """Static layout per principal axis: a tuple of `(axis, n_slices, NU, NV, m, smax_i,
    smax_j)`, one entry per axis some camera of (batched) `camera` looks along (all 3 when the
    camera is traced). The intermediate image `(NU, NV)` is sized for the largest shears
    `smax_i`, `smax_j` (in-slice voxels per slice) of those cameras."""
    shape_xyz = volume.shape[::-1]
    sp = np.asarray(volume.spacing, np.float64)
    m = int(oversample)
    concrete = not _checks.is_tracer(camera.forward)
    if concrete:
        fwd = np.asarray(camera.forward, np.float64).reshape(-1, 3)
        v = fwd / sp[None]
        axes = np.argmax(np.abs(v), axis=1)
    out = []
    for a in range(3):
        if concrete and not np.any(axes == a):
            continue
        i, j = _INPLANE[a]
        nk, ni, nj = shape_xyz[a], shape_xyz[i], shape_xyz[j]
        if concrete:
            va = v[axes == a]
            smax_i = float(np.max(np.abs(va[:, i] / va[:, a])))
            smax_j = float(np.max(np.abs(va[:, j] / va[:, a])))
            # round up (to 1/16) so that nearby views share one compiled layout
            smax_i, smax_j = (min(1.0, math.ceil(s * 16 + 1e-9) / 16) for s in (smax_i, smax_j))
        else:
            smax_i = smax_j = 1.0
        if n_slices is not None:
            s = int(n_slices)
        elif slice_distance is not None:
            s = int(math.ceil((nk - 1) * sp[a] / float(slice_distance) - 1e-9)) + 1
        else:
            s = nk
        s = max(s, 2)
        nu = _round_up(math.ceil(m * (ni - 1 + (nk - 1) * smax_i)) + 3 * m, m)
        nv = _round_up(math.ceil(m * (nj - 1 + (nk - 1) * smax_j)) + 3 * m, m)
        out.append((a, s, nu, nv, m, smax_i, smax_j))
    return tuple(out)


def axis_chunk(nk: int, n_s: int, chunk: int) -> int:
    """The slice steps per chunk along an axis of `nk` voxel slices sampled by `n_s` slices:
    `chunk`, but a chunk spans at most ~16 voxel slices (its window and slab buffer grow with
    the span, docs/tuning.md), and at least 2 steps."""
    step = (nk - 1) / (n_s - 1)
    return max(2, min(int(chunk), int(round(16 / step))))


def _round_up(n, m):
    return -(-n // m) * m


def _padded_slices(fields, axes, pad_lo, pad_hi):
    """The volume `fields` `(F, nz, ny, nx)` transposed to `axes` (slice axis, then the two
    in-slice axes: `(F, nk, ni, nj)`) and padded in the slice plane by one voxel of edge values
    and then by zeros (`pad_lo` before, `pad_hi` after, per in-slice axis):
    `(F, nk, ni + 2 + pad_lo + pad_hi, ...)`. Voxel `x` of a slice sits at buffer index
    `x + 1 + pad_lo`. Points up to one voxel outside the slice thus get the edge values, farther
    ones 0 (the rays there have no length in the box).

    Built once per render: one transpose, one zero pad and 4 in-place edge strips. The
    transpose is pinned to a row-major result, or XLA on CPU keeps it as a layout change and
    reads the volume with strides in the pad (the Marschner-Lobb 128^3 buffer of a 256^2 view:
    6.1 ms against 2.0 ms, ad hoc); an edge-mode `jnp.pad` costs 3.6 ms against 2.5 ms, and
    the padded slab per chunk this replaced 9 ms of that render's 27 ms. Memory: the buffer is
    the volume padded by the chunk's shear on both in-slice axes (2.0x the 128^3 volume at that
    view; more for small volumes at 45 degrees), and so is its cotangent under `grad`."""
    vol_t = jnp.transpose(fields, axes)
    vol_t = with_layout_constraint(vol_t, Layout(tuple(range(vol_t.ndim))))
    f, nk, ni, nj = vol_t.shape
    i0, j0 = pad_lo  # buffer index of the edge row / column before voxel 0
    buf = jax.lax.pad(vol_t, jnp.zeros((), vol_t.dtype),
                      ((0, 0, 0), (0, 0, 0), (i0 + 1, pad_hi[0] + 1, 0),
                       (j0 + 1, pad_hi[1] + 1, 0)))
    dus = jax.lax.dynamic_update_slice
    buf = dus(buf, vol_t[:, :, :1], (0, 0, i0, j0 + 1))  # edge rows
    buf = dus(buf, vol_t[:, :, ni - 1:], (0, 0, i0 + ni + 1, j0 + 1))
    for jj, c in ((j0, vol_t[:, :, :, :1]), (j0 + nj + 1, vol_t[:, :, :, nj - 1:])):
        col = jnp.concatenate([c[:, :, :1], c, c[:, :, ni - 1:]], axis=2)  # with the corners
        buf = dus(buf, col, (0, 0, i0, jj))
    return buf


def _sample_window(buf, k_local, c_i, c_j, n_i, n_j, m, off):
    """Values `(n_i, n_j, F)` at the points `(k_local, c_i + u / m, c_j + w / m)` (`k_local`:
    slice position in the buffer `buf` of `_padded_slices`, fractional; `c_i`, `c_j`: voxel
    coordinates; `u < n_i`, `w < n_j`, both multiples of `m`): linear between the two voxel
    slices around `k_local`, bilinear in the slice with one pair of weights per phase
    `(u mod m, w mod m)` -- every sample of a phase has the same weights, so a phase is one
    dynamic window of `buf` blended with scalar weights: no gathers. `off` `(2,)`: the buffer
    index of voxel 0 per in-slice axis."""
    f, n_k = buf.shape[:2]
    k0 = jnp.clip(jnp.floor(k_local), 0, n_k - 2)
    t = k_local - k0
    k0 = k0.astype(jnp.int32)
    pi, pj = n_i // m, n_j // m
    zero = jnp.zeros((), jnp.int32)
    rows = []
    for p in range(m):
        x = c_i + p / m
        wi, xi = x - jnp.floor(x), (jnp.floor(x) + off[0]).astype(jnp.int32)
        row = []
        for q in range(m):
            y = c_j + q / m
            wj, yj = y - jnp.floor(y), (jnp.floor(y) + off[1]).astype(jnp.int32)
            # 8 dynamic windows with scalar weights: XLA fuses each into the sum (a window
            # blended through static sub-slices of a larger one is far slower, docs/tuning.md)
            val = 0.0
            for dk, wk in ((0, 1 - t), (1, t)):
                for di, wa in ((0, 1 - wi), (1, wi)):
                    for dj, wb in ((0, 1 - wj), (1, wj)):
                        win = jax.lax.dynamic_slice(buf, (zero, k0 + dk, xi + di, yj + dj),
                                                    (f, 1, pi, pj))[:, 0]
                        val = val + (wk * wa * wb) * win
            row.append(val)
        rows.append(jnp.stack(row))
    ph = jnp.stack(rows)  # (m, m, F, pi, pj)
    return ph.transpose(3, 0, 4, 1, 2).reshape(pi * m, pj * m, f)


def _inside_interval(start, slope, n):
    """Interval `[k_lo, k_hi]` of `k` with `0 <= start + k slope <= n - 1` (elementwise)."""
    moving = slope != 0
    sl = jnp.where(moving, slope, jnp.ones_like(slope))
    k0, k1 = (0 - start) / sl, (n - 1 - start) / sl
    inside = (start >= 0) & (start <= n - 1)
    big = jnp.full_like(start, jnp.inf)
    lo = jnp.where(moving, select_min(k0, k1), jnp.where(inside, -big, big))
    hi = jnp.where(moving, select_max(k0, k1), jnp.where(inside, big, -big))
    return lo, hi


def _render_axis(volume, table, camera, layout, nonempty_k, *, method,
                 integration: Integration, schedule: Schedule):
    """One orthographic camera looking along principal axis `layout[0]` (the shear-warp of
    Lacroute & Levoy 1994, module docstring): RGBA `(H, W, 4)`.
    `nonempty_k` `(B, 2)`: slice-coordinate ranges of the non-empty bricks along that axis
    (rows of `+inf, -inf` for empty ones).

    The slices run in chunks of `chunk` steps; a chunk touches only the window of the
    intermediate image that its slices project to (the slice's size plus the chunk's shear, not
    the whole sheared image: at 45 degrees half the pixels), samples from a zero-padded buffer
    of the volume's slices (built once), and composites into that window. `schedule` is
    resolved (`Schedule.resolved`); its tile and band sizes do not apply here."""
    chunk, skip_empty = schedule.chunk, schedule.skip_empty
    early_termination = schedule.early_termination
    a, n_s, nu, nv, m, smax_i, smax_j = layout
    i_ax, j_ax = _INPLANE[a]
    dt = volume.dtype
    axes = (0, 3 - a, 3 - i_ax, 3 - j_ax)
    nf, nk, ni, nj = (volume.fields.shape[x] for x in axes)
    sp = jnp.asarray(volume.spacing, dt)
    org = jnp.asarray(volume.origin, dt)
    v = camera.forward.astype(dt) / sp  # voxel units per world unit along the ray
    va = v[a]
    s_i, s_j = v[i_ax] / va, v[j_ax] / va
    unit = 1.0 / jnp.abs(va)  # world length of one slice step along a ray
    forward = va > 0
    step = (nk - 1) / (n_s - 1)
    chunk = axis_chunk(nk, n_s, chunk)
    ts = jnp.arange(n_s, dtype=dt)
    kpos = jnp.where(forward, ts * step, (nk - 1) - ts * step)  # front to back
    u0 = jnp.minimum(0.0, -(nk - 1) * s_i) - 1.0  # intermediate coordinate of pixel 0
    w0 = jnp.minimum(0.0, -(nk - 1) * s_j) - 1.0
    corners = method == "frustum"
    half = 0.5 / m if corners else 0.0
    e = 1 if corners else 0  # a corner grid has one more point per axis

    # the part of each centre ray inside the box of voxel centres, in slice coordinates
    uc = u0 + jnp.arange(nu, dtype=dt) / m
    wc = w0 + jnp.arange(nv, dtype=dt) / m
    lo_i, hi_i = _inside_interval(uc, s_i, ni)
    lo_j, hi_j = _inside_interval(wc, s_j, nj)
    ka = select_max(select_max(lo_i[:, None], lo_j[None, :]), 0.0)
    kb = select_min(select_min(hi_i[:, None], hi_j[None, :]), nk - 1.0)
    hit = kb > ka
    ka, kb = jnp.where(hit, ka, 0.0), jnp.where(hit, kb, 0.0)

    # slabs [k0, k1] (ascending) per step, sampled at kpos (post: the slab's centre)
    if method == "post":
        k_lo = select_clip(kpos - 0.5 * step, 0, nk - 1)
        k_hi = select_clip(kpos + 0.5 * step, 0, nk - 1)
        zs, fronts = kpos, kpos
    else:
        k_lo, k_hi = select_min(kpos[:-1], kpos[1:]), select_max(kpos[:-1], kpos[1:])
        zs, fronts = kpos[1:], kpos[:-1]
    # padded steps: empty slabs at the last sample
    zs_c, lo_c, hi_c, fr_c, zn_c = in_chunks(chunk, zs[-1:], zs, k_lo, k_hi, fronts)
    n_chunks = zs_c.shape[0]
    if skip_empty:
        c_lo, c_hi = jnp.min(lo_c, 1) - 1.0, jnp.max(hi_c, 1) + 1.0
        active = jnp.any((nonempty_k[None, :, 1] >= c_lo[:, None])
                         & (nonempty_k[None, :, 0] <= c_hi[:, None]), axis=1)
    else:
        active = jnp.ones((n_chunks,), bool)
    eps_abs = absolute_eps(integration.eps, table, dt)

    # Static window and slab-buffer sizes. A chunk's samples lie between its first front and its
    # last `z_next`, (chunk + 1) steps apart; the window is the slices' footprint [-1, n] voxels
    # over that span of shear plus margins for rounding, in whole voxels of m pixels.
    span = (chunk + 2) * step
    win_i = min(nu, m * int(math.ceil(ni + 8 + span * smax_i)))
    win_j = min(nv, m * int(math.ceil(nj + 8 + span * smax_j)))
    pad_lo = (int(math.ceil(span * smax_i)) + 6, int(math.ceil(span * smax_j)) + 6)
    pad_hi = (win_i // m - ni + 6, win_j // m - nj + 6)
    if win_i == nu:  # the window is the whole image: samples reach its far end
        pad_lo = (int(math.ceil((nk - 1) * smax_i)) + 6, pad_lo[1])
    if win_j == nv:
        pad_lo = (pad_lo[0], int(math.ceil((nk - 1) * smax_j)) + 6)
    off = (1 + pad_lo[0], 1 + pad_lo[1])
    buf = _padded_slices(volume.fields, axes, pad_lo, pad_hi)

    # per chunk: the window's first pixel (a multiple of m)
    allk = jnp.concatenate([zs_c, zn_c, lo_c, hi_c, fr_c], axis=1)
    kmin, kmax = jnp.min(allk, 1), jnp.max(allk, 1)

    def first_pixel(s_x, x0, win, n):
        lowest = -1.0 - x0 - jnp.maximum(kmin * s_x, kmax * s_x) - half  # voxel units
        p = m * (jnp.floor(lowest) - 2.0)
        return jnp.clip(p, 0, n - win).astype(jnp.int32)

    p_i, p_j = first_pixel(s_i, u0, win_i, nu), first_pixel(s_j, w0, win_j, nv)

    def chunk_body(acc, x):
        z, z_next, k0s, k1s, front, act, pi_, pj_ = x
        ci0 = u0 + pi_.astype(dt) / m - half
        cj0 = w0 + pj_.astype(dt) / m - half

        def sample(k):
            return _sample_window(buf, k, ci0 + k * s_i, cj0 + k * s_j, win_i + m * e,
                                  win_j + m * e, m, off)[: win_i + e, : win_j + e]

        def window(x2):
            return jax.lax.dynamic_slice(x2, (pi_, pj_), (win_i, win_j))

        ka_w, kb_w, hit_w = window(ka), window(kb), window(hit)

        def colour(prev, cur, k0, k1):
            d = select_max(select_min(k1, kb_w) - select_max(k0, ka_w), 0.0) * unit
            return classify(table, prev, cur, d, None, method=method, integration=integration,
                            eps_abs=eps_abs)

        prev0 = sample(front[0]) if method != "post" else jnp.zeros((1, 1, nf), dt)
        carry = (tuple(window(p) for p in acc), prev0, sample(z[0]))
        out = march_chunk(sample, colour, carry, (z, z_next, k0s, k1s, act), method=method,
                           skip_empty=skip_empty, early_termination=early_termination,
                           counted=hit_w, keep_samples=False)[0]
        acc = tuple(jax.lax.dynamic_update_slice(p, o, (pi_, pj_))
                    for p, o in zip(acc, out, strict=True))
        return acc, None

    acc0 = tuple(jnp.zeros((nu, nv), dt) for _ in range(4))
    planes = jax.lax.scan(jax.checkpoint(chunk_body), acc0,
                          (zs_c, zn_c, lo_c, hi_c, fr_c, active, p_i, p_j))[0]
    inter = jnp.stack(planes, axis=-1)

    # warp: each output pixel's ray meets slice k = 0 at intermediate coordinates (U, V)
    o, _ = camera.rays(corners=False)
    q = (o.astype(dt) - org[None, None]) / sp[None, None]  # (H, W, 3) voxel coords (x, y, z)
    uu = (q[..., i_ax] - q[..., a] * s_i - u0) * m
    ww = (q[..., j_ax] - q[..., a] * s_j - w0) * m
    return _bilinear_zero(inter, uu, ww)


def _bilinear_zero(img, u, w):
    """Bilinear lookup of `img` `(NU, NV, C)` at fractional pixel indices `u`, `w` `(H, W)`;
    zero outside."""
    nu, nv = img.shape[:2]
    u0, w0 = jnp.floor(u), jnp.floor(w)
    fu, fw = (u - u0)[..., None], (w - w0)[..., None]
    out = 0.0
    for du, wu in ((0, 1 - fu), (1, fu)):
        for dw, ww in ((0, 1 - fw), (1, fw)):
            iu, iw = u0 + du, w0 + dw
            ok = (iu >= 0) & (iu <= nu - 1) & (iw >= 0) & (iw <= nv - 1)
            val = img[jnp.clip(iu, 0, nu - 1).astype(jnp.int32),
                      jnp.clip(iw, 0, nv - 1).astype(jnp.int32)]
            out = out + wu * ww * jnp.where(ok[..., None], val, 0.0)
    return out


def nonempty_slices(volume: Volume, table, dtype, tolerance: float = 0.0):
    """Slice-coordinate ranges `(B, 2)` of the bricks whose TF mass is not zero (empty bricks
    get `(+inf, -inf)`) along each world axis: a dict axis -> ranges. The bricks are classified
    once (`_skipping.nonempty_bricks`, with its `tolerance`), for every axis, in bricks of
    `_skipping.BRICK` (8^3) voxels: object-aligned slicing skips whole chunks of slices, not tiles,
    and finer bricks only cost more to classify (Table 1's post m2 0.339 against 0.324 s with
    4^3, docs/per-sample.md)."""
    nonempty, box_lo, box_hi = nonempty_bricks(volume, table, dtype, tolerance, BRICK)
    out = {}
    for axis in range(3):
        o, s = volume.origin[axis], volume.spacing[axis]
        lo = (jnp.asarray(box_lo[:, axis], dtype) - o) / s
        hi = (jnp.asarray(box_hi[:, axis], dtype) - o) / s
        out[axis] = jnp.stack([jnp.where(nonempty, lo, jnp.inf),
                               jnp.where(nonempty, hi, -jnp.inf)], -1)
    return out


def render_object(volume, table, camera, layouts, *, method, integration: Integration,
                  schedule: Schedule):
    """Object-aligned rendering of one orthographic camera: RGBA `(H, W, 4)`. With several
    principal-axis `layouts` the axis is chosen at run time (`lax.switch`). `integration` has
    no surfaceness or shading (there are no eye-space gradients); `schedule` is resolved."""
    dt = volume.dtype
    ranges = nonempty_slices(volume, table, dt, schedule.empty_tolerance) \
        if schedule.skip_empty else {a: jnp.zeros((1, 2), dt) for a in range(3)}
    branches = [
        (lambda cam, lay=lay: _render_axis(volume, table, cam, lay, ranges[lay[0]],
                                           method=method, integration=integration,
                                           schedule=schedule))
        for lay in layouts
    ]
    if len(branches) == 1:
        return branches[0](camera)
    v = jnp.abs(camera.forward.astype(dt) / jnp.asarray(volume.spacing, dt))
    axis = jnp.argmax(v)
    present = jnp.asarray([lay[0] for lay in layouts])
    index = jnp.argmax(present == axis)
    return jax.lax.switch(index, branches, camera)
