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
import dataclasses
import difflib
import inspect
import typing

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from . import _checks
from ._classify import Integration, Phong, classify, eye_gradient_frustum
from ._march import march
from ._memory import check_render_memory, differentiation
from ._numerics import select_clip, select_max
from ._skipping import active_chunks
from ._slicing import chunked_slabs, ray_box, resolve_depths
from ._tiling import Schedule, image_layout, scheduled_tiles, split_tiles
from .camera import Camera
from .integrals import IntegralTable, as_integral_table, check_fields
from .preintegrate import absolute_eps
from .shearwarp import plan as shearwarp_plan
from .shearwarp import render_object
from .volume import Volume

METHODS = ("post", "segment", "frustum")
SLICINGS = ("view", "object")
TRACES: collections.Counter = collections.Counter()  # trace counts, for the retracing guard


def method_formula_conflict(method: str, formula: str) -> str | None:
    """Why `render` refuses `method` with `formula` (both valid names), or None: the one rule
    that the config schema's combinations and the CLI derive from."""
    if formula == "exact" and method != "segment":
        return "formula='exact' integrates along the ray: use method='segment'"
    if formula != "kraus" and method == "post":
        return ("method='post' classifies single samples; formula does not apply (leave it at "
                "'kraus')")
    return None


def _render_single(volume: Volume, table: IntegralTable, camera: Camera, depths, *, method,
                   integration: Integration, schedule: Schedule):
    """One camera's view-aligned render (paper §4.2-4.3), premultiplied RGBA `(H, W, 4)`: the
    rays (pixel centres, and for `frustum` the pixel corners `(H + 1, W + 1)`), their slabs
    between consecutive `depths`, each slice sampled once and kept in the march's buffers (slice
    buffering), `classify` per slab (frustum: eye-space gradients from the 8 corner samples),
    in one piece, in bands of rows, or in tiles through `scheduled_tiles` when skipping.
    `schedule` is resolved (`Schedule.resolved`)."""
    chunk = schedule.chunk
    skip_empty, early_termination = schedule.skip_empty, schedule.early_termination
    dt = volume.dtype
    corners = method == "frustum"
    h, w = camera.image_size
    layout = image_layout(camera.image_size, schedule)
    ts, n_ty, n_tx, n_b, bh = (layout.tile, layout.n_ty, layout.n_tx, layout.n_bands,
                               layout.band_rows)
    single = not layout.tiled  # one tile: the image itself, not padded to a square
    hp, wp = layout.padded
    org, drc = (x.astype(dt) for x in camera.rays(corners=corners, size=(hp, wp)))
    oc, dc = (x.astype(dt) for x in camera.rays(corners=False, size=(hp, wp)))
    lo, hi = volume.bounds
    t_in, t_out = ray_box(oc, dc, lo, hi)
    # rays that miss get an empty interval at 0 (their bounds may be +-inf)
    hit = t_out > t_in
    t_in = jnp.where(hit, t_in, jnp.zeros_like(t_in))
    t_out = jnp.where(hit, t_out, jnp.zeros_like(t_out))
    ray_len = jnp.sqrt(jnp.sum(dc * dc, axis=-1))  # world length per unit depth
    depths = depths.astype(dt)
    eps_abs = absolute_eps(integration.eps, table, dt)
    pixel = camera.pixel_size.astype(dt)

    zs_c, zn_c, z0_c, z1_c = chunked_slabs(depths, method, chunk)
    n_chunks = zs_c.shape[0]
    n_tiles = n_ty * n_tx
    if skip_empty:
        active = active_chunks(volume, table, camera, ts, n_ty, n_tx, jnp.min(z0_c, 1),
                                jnp.max(z1_c, 1), dt, schedule.empty_tolerance)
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
            if method == "frustum" and integration.needs_gradient:
                dz = jnp.broadcast_to(select_max(z1 - z0, 1e-30 * jnp.ones_like(z1)), size)
                grad = eye_gradient_frustum(prev, cur, pixel_size_at(z0),
                                             pixel_size_at(z1), dz)
            return classify(table, prev, cur, d, grad, method=method, integration=integration,
                            eps_abs=eps_abs)

        return sample, colour

    def render_tile(args):
        t_org, t_drc, t_in_, t_out_, t_len, t_active = args
        size = t_in_.shape
        sample, colour = tile_functions(t_org, t_drc, t_in_, t_out_, t_len)
        acc0 = jnp.zeros((*size, 4), dt)
        prev0 = sample(depths[0]) if method != "post" else jnp.zeros(
            (1, 1, volume.n_fields), dt)

        def scan_all(_):
            return march(sample, colour, acc0, prev0, (zs_c, zn_c, z0_c, z1_c, t_active),
                          method=method, skip_empty=skip_empty,
                          early_termination=early_termination)

        if skip_empty:
            return jax.lax.cond(jnp.any(t_active), scan_all, lambda _: acc0, None)
        return scan_all(None)

    def split(th, tw, n_y, n_x):  # the rays' arrays in tiles `(n_y n_x, th [+1], tw [+1], ...)`
        return tuple(split_tiles(a, th, tw, n_y, n_x, c) for a, c in
                     ((org, corners), (drc, corners), (t_in, False), (t_out, False),
                      (ray_len, False)))

    if single and n_b == 1:
        return render_tile((org, drc, t_in, t_out, ray_len, active[0]))
    if single:  # bands: the image's chunk test for each
        banded = (*split(bh, w, n_b, 1), jnp.broadcast_to(active, (n_b, n_chunks)))
        return jax.lax.map(render_tile, banded).reshape(hp, w, 4)[:h]
    # several tiles only with skipping or early termination (`use_tiles`)
    tiled = (*split(ts, ts, n_ty, n_tx), active)
    out = scheduled_tiles(tile_functions, tiled, (zs_c, zn_c, z0_c, z1_c), method=method,
                          schedule=schedule, n_fields=volume.n_fields, dt=dt)
    img = out.reshape(n_ty, n_tx, ts, ts, 4).transpose(0, 2, 1, 3, 4).reshape(hp, wp, 4)
    return img[:h, :w]


@eqx.filter_jit
def _render_impl(volume, table, camera, depths, background, *, method, integration, schedule,
                 layouts):
    TRACES["render"] += 1
    if layouts is not None:  # object-aligned slices (jaxvr.shearwarp)
        one = lambda cam: render_object(volume, table, cam, layouts, method=method,  # noqa: E731
                                        integration=integration, schedule=schedule)
        img = jax.lax.map(one, camera) if camera.eye.ndim == 2 else one(camera)
    elif camera.eye.ndim == 2:
        one = lambda args: _render_single(volume, table, *args, method=method,  # noqa: E731
                                          integration=integration, schedule=schedule)
        if schedule.cameras_in_turn:
            img = jax.lax.map(one, (camera, depths))
        else:
            img = jax.vmap(one)((camera, depths))
    else:
        img = _render_single(volume, table, camera, depths, method=method,
                             integration=integration, schedule=schedule)
    if background is not None:
        bg = jnp.asarray(background, img.dtype)
        bg = bg.reshape((1,) * (img.ndim - 1) + (3,))
        rgb = img[..., :3] + (1.0 - img[..., 3:]) * bg
        img = jnp.concatenate([rgb, jnp.ones_like(img[..., 3:])], axis=-1)
    return img


# `render`'s keyword options: the fields of the two values, each routed to its own
INTEGRATION_OPTIONS = tuple(f.name for f in dataclasses.fields(Integration))
SCHEDULE_OPTIONS = tuple(f.name for f in dataclasses.fields(Schedule))


def render_values(integration: Integration | None = None, schedule: Schedule | None = None,
                  **options) -> tuple[Integration, Schedule]:
    """The `(Integration, Schedule)` of a call to `render`: the given values (default ones where
    None) with each keyword option replacing its field (`formula="engel"`, `skip_empty=False`,
    ...). A `TypeError` names an option that is neither's field; a `ValueError` an invalid
    value (the values check themselves)."""
    if integration is None:
        integration = Integration()
    elif not isinstance(integration, Integration):
        raise ValueError(f"integration must be a jaxvr.Integration or None, got "
                         f"{type(integration).__name__}")
    if schedule is None:
        schedule = Schedule()
    elif not isinstance(schedule, Schedule):
        raise ValueError(f"schedule must be a jaxvr.Schedule or None, got "
                         f"{type(schedule).__name__}")
    unknown = [k for k in options if k not in INTEGRATION_OPTIONS + SCHEDULE_OPTIONS]
    if unknown:
        near = difflib.get_close_matches(unknown[0], INTEGRATION_OPTIONS + SCHEDULE_OPTIONS, 1)
        hint = f" (did you mean {near[0]!r}?)" if near else ""
        raise TypeError(f"render got an unexpected keyword argument {unknown[0]!r}{hint}; its "
                        f"options are {INTEGRATION_OPTIONS + SCHEDULE_OPTIONS}")
    mine = {k: v for k, v in options.items() if k in INTEGRATION_OPTIONS}
    if mine:
        integration = dataclasses.replace(integration, **mine)
    mine = {k: v for k, v in options.items() if k in SCHEDULE_OPTIONS}
    if mine:
        schedule = dataclasses.replace(schedule, **mine)
    return integration, schedule


def render(
    volume: Volume,
    tf,
    camera: Camera,
    *,
    method: str = "frustum",
    n_slices: int | None = None,
    slice_distance: float | None = None,
    depths: Float[Array, " S"] | None = None,
    background=None,
    slicing: str = "view",
    oversample: int = 1,
    integration: Integration | None = None,
    schedule: Schedule | None = None,
    **options,
) -> Float[Array, "*n H W 4"]:
    """Render `volume` through `tf` seen by `camera`: premultiplied linear RGBA `(H, W, 4)`
    (`(N, H, W, 4)` for a batched camera from `orbit`/`stack_cameras`), in the volume's dtype
    (float32 or float64): the TF's tables are cast to it, and a gradient w.r.t. the TF comes
    back in the TF's own dtype.

    Options come as two values, `integration` (a `jaxvr.Integration`: formula, eps, lookup,
    min_texel, surfaceness, shading) and `schedule` (a `jaxvr.Schedule`: chunk, tile,
    skip_empty, empty_tolerance, early_termination, and the band and batch sizes), or as keyword
    `options` named like their fields (`formula="engel"`, `skip_empty=False`), which replace
    those fields of the given values (`render_values`). Each value checks itself when built.

    `method`: `"post"`, `"segment"` or `"frustum"` (see the module notes); `formula`: `"kraus"`,
    `"engel"`, or `"exact"` (segment only). Slices: `n_slices`, or `slice_distance` (world units),
    or explicit `depths` `(S,)` along the view direction; default one slice per smallest voxel
    spacing. `lookup`: `"linear"` (exact integral tables; linear post-classification) or
    `"nearest"` (the paper's GPU lookups, `min_texel` as in `box_mean`). `surfaceness` (paper
    Eq. 10) and `shading` need the frustum's gradients (`method="frustum"`). `background`:
    an RGB colour composited behind (alpha becomes 1); default transparent black. `chunk`:
    slices per `jax.checkpoint` chunk (memory of reverse mode ~ slices / chunk carries), also
    the depth granularity of skipping; default 8 with view-aligned slices (`DEFAULT_CHUNK`), 16
    with object-aligned ones. Rendered as one tile, an image of more than
    `_tiling.BAND_PIXELS[method]` pixels (65536; post 262144) runs in bands of whole rows (about
    that many pixels each) one after another, so that the residuals a gradient recomputes per
    chunk scale with the band; the carries kept per chunk still scale with the image (300
    slices, 16 per chunk: frustum 0.39 GB of XLA temp at 512^2, 0.73 GB at 1024^2, against 1.12
    and 4.49 GB in one piece, forward and gradient as fast on CPU; post, whose samples cost more
    in smaller pieces, one piece at 512^2, 0.79 GB at 1024^2 against 2.01 GB in one piece). With
    `early_termination` and `tile=None` the test is then per band.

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
    (`scheduled_tiles`), so small tiles skip finely at no extra cost per tile; `"auto"` (the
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
    p = _prepare(volume, tf, camera, method=method, n_slices=n_slices,
                 slice_distance=slice_distance, depths=depths, background=background,
                 slicing=slicing, oversample=oversample, integration=integration,
                 schedule=schedule, options=options)
    _check_memory(p, camera, mode="inferred", check=True)
    return _render_impl(p.volume, p.table, camera, p.depths, p.background, method=method,
                        integration=p.integration, schedule=p.schedule, layouts=p.layouts)


class _Prepared(typing.NamedTuple):
    """A call to `render` checked and resolved (`_prepare`): what its program takes."""

    volume: Volume
    table: IntegralTable
    depths: Array
    background: object
    slicing: str
    integration: Integration
    schedule: Schedule
    layouts: object
    n_steps: int
    method: str


def _prepare(volume, tf, camera, *, method, n_slices, slice_distance, depths, background,
             slicing, oversample, integration, schedule, options) -> _Prepared:
    """`render`'s arguments checked (a `ValueError` naming the argument) and resolved: the
    integral table in the volume's dtype, the slice depths or object-aligned layouts, the
    background, the resolved schedule."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    integration, schedule = render_values(integration, schedule, **options)
    why = method_formula_conflict(method, integration.formula)
    if why:
        raise ValueError(why)
    if integration.needs_gradient and method != "frustum":
        raise ValueError("surfaceness and shading need the frustum's gradients: "
                         "use method='frustum'")
    if not isinstance(volume, Volume):
        raise ValueError(f"volume must be a jaxvr.Volume, got {type(volume).__name__}")
    if volume.dtype not in (jnp.float32, jnp.float64):
        raise ValueError(f"render needs a float32 or float64 volume, got {volume.dtype} (build "
                         "the Volume from float32 fields)")
    if not isinstance(camera, Camera):
        raise ValueError(f"camera must be a jaxvr.Camera, got {type(camera).__name__}")
    table = as_integral_table(tf)
    check_fields(volume, table, integration.surfaceness)
    if table.tau_scale.dtype != volume.dtype:  # e.g. a float64 TF (x64) on a float32 volume
        table = jax.tree_util.tree_map(lambda a: a.astype(volume.dtype), table)
    shading = integration.shading
    if shading is not None and shading.field >= volume.n_fields:
        raise ValueError(f"shading.field = {shading.field}, but the volume has "
                         f"{volume.n_fields} field(s)")
    if slicing not in SLICINGS:
        raise ValueError(f"slicing must be one of {SLICINGS}, got {slicing!r}")
    layouts = None
    if slicing == "object":
        if camera.projection != "orthographic":
            raise ValueError("slicing='object' (shear-warp) supports orthographic cameras only; "
                             "use slicing='view' for a perspective camera")
        if integration.needs_gradient:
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
    else:
        depths = resolve_depths(volume, camera, n_slices=n_slices,
                                slice_distance=slice_distance, depths=depths)
        n_steps = depths.shape[-1] - (0 if method == "post" else 1)
    if background is not None:
        bg = np.asarray(background, np.float64) if not isinstance(background, jax.Array) \
            else background
        if bg.shape != (3,):
            raise ValueError(f"background must be an RGB triple, got shape {bg.shape}")
        _checks.finite(bg, "background")
        background = tuple(float(x) for x in bg) if isinstance(bg, np.ndarray) else bg
    if schedule.empty_tolerance > 0 and integration.surfaceness is not None:
        raise ValueError("empty_tolerance bounds the skipped optical depth by the TF's extinction, "
                         "which surfaceness (Eq. 10) rescales: use empty_tolerance=0 with it")
    schedule = schedule.resolved(method=method, slicing=slicing, image_size=camera.image_size,
                                 n_steps=n_steps)
    return _Prepared(volume, table, depths, background, slicing, integration, schedule, layouts,
                     n_steps, method)


def _check_memory(p: _Prepared, camera: Camera, *, mode: str | None, check: bool) -> int:
    """`check_render_memory` of a prepared render (`mode`: `"reverse"`, `"forward"` or None;
    `"inferred"`: how its inputs are being differentiated here): the estimated bytes, after a
    `ValueError` (with `check`) when they exceed what the volume's device has."""
    inputs = jax.tree_util.tree_leaves((p.volume, p.table))
    if mode == "inferred":
        mode = differentiation(inputs + jax.tree_util.tree_leaves(camera))
    arrays = [x for x in inputs if isinstance(x, jax.Array) and not _checks.is_tracer(x)]
    device = next(iter(arrays[0].devices())) if arrays else jax.devices()[0]
    return check_render_memory(
        method=p.method, slicing=p.slicing, image_size=camera.image_size,
        n_cameras=1 if camera.eye.ndim == 1 else int(camera.eye.shape[0]), n_steps=p.n_steps,
        schedule=p.schedule, layouts=p.layouts, volume_shape=p.volume.shape,
        n_fields=p.volume.n_fields,
        dtype=p.volume.dtype, mode=mode, device=device, check=check,
        input_bytes=sum(int(np.prod(np.shape(x))) * np.dtype(x.dtype).itemsize
                        for x in inputs if hasattr(x, "dtype")))


def render_memory(volume: Volume, tf, camera: Camera, *, gradient: bool = False,
                  **render_arguments) -> int:
    """The bytes `render(volume, tf, camera, **render_arguments)` is estimated to need
    (`gradient`: together with its reverse mode, as under `jax.grad`), from the image size,
    cameras, slices, chunking, the band or tile batch marched at once and the dtype, plus the
    volume and the integral table. `render` compares what it adds to the volume and table with
    the memory available on the volume's device before it starts, and raises a `ValueError`
    naming `camera.image_size` when it does not fit (the weights and their check against XLA's
    allocation within 2x: docs/memory.md). This function only estimates: it raises `render`'s
    errors for invalid arguments, never the memory one."""
    bound = inspect.signature(render).bind(volume, tf, camera, **render_arguments)
    bound.apply_defaults()
    args = dict(bound.arguments)
    for name in ("volume", "tf", "camera"):
        del args[name]
    p = _prepare(volume, tf, camera, **args)
    return _check_memory(p, camera, mode="reverse" if gradient else None, check=False)

__all__ = ["INTEGRATION_OPTIONS", "METHODS", "SCHEDULE_OPTIONS", "SLICINGS", "TRACES",
           "Integration", "Phong", "Schedule", "method_formula_conflict", "render",
           "render_memory", "render_values"]
