"""Rendering over several devices: views, or image tiles of each view, split over a 1-D mesh.

`render_sharded(volume, tf, cameras, devices=...)` renders exactly what `render` renders, with
the work split over the devices of a 1-D `jax.sharding.Mesh` (axis `"devices"`) by
`jax.shard_map`. Volume, TF and every array render option are replicated (`PartitionSpec()`);
the cameras are split. Each device runs the ordinary `render` on its share, so a new sampler
or option of `render` works here unchanged. Two splits:

- **views** (`split="views"`): device `d` renders views `d k ... d k + k - 1` of the batch.
  A view count that is not a multiple of the device count is padded with copies of the last
  view (rendered and dropped). Each view's image is the same computation as on one device.
- **tiles** (`split="tiles"`): each view's image plane is cut into a `grid = (gy, gx)` of
  tiles, and every (view, tile) pair is one item of work. A tile is rendered by a *sub-camera*
  whose pixels are exactly that tile's pixels of the full camera (rows `i th ... i th + th - 1`,
  columns `j tw ... j tw + tw - 1`, `th = ceil(H / gy)`, `tw = ceil(W / gx)`; the padded edge
  past `H x W` is rendered and cropped): orthographic, the eye moves by the tile centre's
  image-plane offset `(u_c right + v_c up)`; perspective, the same offset is added to the
  (then non-unit) `forward` vector, so `direction = forward + u right + v up` is unchanged per
  pixel. Every tile uses the slice depths of its full view (computed here with
  `render.resolve_depths` and passed as `depths`), so all tiles of a view sample the same
  slices. The frustum method recomputes the corner samples on tile edges; pixels do not
  interact, so the image is the full render up to float rounding of the shifted ray origins
  (about 1 ulp of a coordinate).
  Perspective tiles render with `skip_empty=False` (the off-centre projection is not what the
  skipping's brick projection models; skipping never changes the image, only the time).
  `early_termination > 0` decides per tile, so there the tiled image is within the same bound
  `t` of the full render, not equal to it; likewise `empty_tolerance > 0`, whose near-empty
  bricks each tile skips by its own (tile, chunk) pairs (within its bound, not equal).
  Shear-warp renders (`slicing="object"`) are split by views only; inside `shard_map` their
  cameras are traced, so shear-warp sizes its intermediate image for the largest shear
  (measured: equal to one device within 2e-7 in float32).

`split="auto"` (the default) splits views when the view count is a multiple of the device
count (or when `early_termination > 0` or `slicing="object"`, padding then: shear-warp
renders are split by views only), and otherwise cuts every view into
`D / gcd(N, D)` tiles, so that the `lcm(N, D)` items divide evenly and no device idles.

Differentiation: the replicated inputs' cotangents are summed over devices by the transpose of
`shard_map` (a `psum`), so `jax.grad` of a loss over sharded renders equals the one-device
gradient up to the order of the float additions. `check_vma=False`: `render`'s scans start
from device-invariant zero carries, which the varying-manual-axes check would reject; the
unchecked transpose is the conservative one (it sums every replicated cotangent) and is tested
against one device in `tests/test_sharding.py`.

Several hosts. Start every process with the same program, call
`jax.distributed.initialize(coordinator_address="host0:1234", num_processes=P, process_id=i)`
(on managed clusters, SLURM or cloud TPU, with no arguments) *before* any other JAX call; then
`jax.devices()` lists every process's devices and `device_mesh()` spans them all. Every process
calls `render_sharded` (or `fit(..., devices=...)`) with the same arguments (same volume, TF,
cameras: host-local, uncommitted arrays or NumPy, which `jit` treats as replicated). Called
eagerly, `render_sharded` returns the images replicated on every device, so `np.asarray`
reads them on every host; inside a `jit` of your own the output is laid out by XLA, and
`jax.experimental.multihost_utils.process_allgather(images, tiled=True)` gathers it. Tested
with 2 processes x 2 CPU devices joined by `jax.distributed` (gloo collectives; the slow test
in `tests/test_sharding.py`). On one CPU host,
`XLA_FLAGS=--xla_force_host_platform_device_count=4` (set before JAX is imported) gives 4
devices to try the splits with.
"""

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import AxisType, Mesh, NamedSharding, PartitionSpec

from . import _checks
from ._render import INTEGRATION_OPTIONS, SCHEDULE_OPTIONS, render, render_values
from ._slicing import resolve_depths
from ._tiling import resolve_tile
from .camera import Camera
from .volume import Volume

AXIS = "devices"
SPLITS = ("auto", "views", "tiles")


def device_mesh(*, devices=None) -> Mesh:
    """A 1-D `jax.sharding.Mesh` with axis `"devices"` of shape `(D,)`.

    `devices`: `None` (all of `jax.devices()`, every process's under `jax.distributed`), an
    int `D` (the first `D` of them), a sequence of `jax.Device`, or a 1-D `Mesh` (its devices,
    in its order). The axis type is `Auto`, so arrays outside `shard_map` follow the usual sharding
    propagation."""
    if isinstance(devices, Mesh):
        if devices.devices.ndim != 1:
            raise ValueError(f"devices: a 1-D mesh is needed, got mesh shape "
                             f"{dict(devices.shape)}; build one with jaxvr.device_mesh()")
        if devices.axis_names == (AXIS,) and tuple(devices.axis_types) == (AxisType.Auto,):
            return devices
        devices = list(devices.devices)  # the same devices, axis renamed / made Auto
    available = jax.devices()
    if devices is None:
        devs = list(available)
    elif isinstance(devices, (int, np.integer)) and not isinstance(devices, bool):
        n = int(devices)
        if not 1 <= n <= len(available):
            raise ValueError(f"devices={n}: there are {len(available)} devices "
                             f"(jax.devices()); ask for 1 to {len(available)}")
        devs = list(available[:n])
    else:
        try:
            devs = list(devices)
        except TypeError as err:
            raise ValueError(f"devices must be None, an int, a sequence of jax devices or a "
                             f"1-D Mesh, got {type(devices).__name__}") from err
        if not devs:
            raise ValueError("devices must not be empty")
        if not all(isinstance(d, jax.Device) for d in devs):
            raise ValueError("devices: every entry must be a jax.Device (from jax.devices())")
        if len(set(devs)) != len(devs):
            raise ValueError(f"devices: {len(devs)} entries but only {len(set(devs))} "
                             f"distinct devices")
    return Mesh(np.array(devs, dtype=object), (AXIS,), axis_types=(AxisType.Auto,))


@dataclasses.dataclass(frozen=True)
class _Plan:
    """Static description of one sharded render (hashable, so `jit` specialises on it)."""

    n_views: int
    batched: bool
    split: str  # "views" or "tiles"
    grid: tuple[int, int]  # (gy, gx); (1, 1) for views
    tile_shape: tuple[int, int]  # (th, tw)
    n_items: int  # padded to a multiple of the device count
    skipping: bool  # render one item after another (lax.map) rather than vmap
    replicate: bool  # gather the images onto every device (eager calls; multi-host np.asarray)


def _choose_grid(n_tiles: int, h: int, w: int) -> tuple[int, int]:
    """The factorisation `gy * gx = n_tiles` with the least padded area, then the squarest
    tiles, then more rows."""
    best = None
    for gy in range(1, n_tiles + 1):
        if n_tiles % gy:
            continue
        gx = n_tiles // gy
        th, tw = -(-h // gy), -(-w // gx)
        key = (gy * th * gx * tw, abs(math.log(th / tw)), -gy)
        if best is None or key < best[0]:
            best = (key, (gy, gx))
    return best[1]


def _check_grid(grid) -> tuple[int, int]:
    try:
        gy, gx = (int(g) for g in grid)
    except (TypeError, ValueError) as err:
        raise ValueError(f"grid must be (rows, cols) of tiles, got {grid!r}") from err
    if gy < 1 or gx < 1:
        raise ValueError(f"grid must be at least (1, 1), got {grid!r}")
    return gy, gx


def _tile_cameras(cams: Camera, grid, tile_shape) -> Camera:
    """Sub-cameras `(N T, ...)` (view-major) whose `(th, tw)` images are the tiles of `cams`'
    `(H, W)` images (see the module notes)."""
    h, w = cams.image_size
    gy, gx = grid
    th, tw = tile_shape
    i, j = np.meshgrid(np.arange(gy), np.arange(gx), indexing="ij")
    cu = (j.reshape(-1) * tw + 0.5 * tw - 0.5 * w).astype(np.float64)  # (T,) in pixels
    cv = (0.5 * h - i.reshape(-1) * th - 0.5 * th).astype(np.float64)
    dt = cams.eye.dtype
    cu, cv = jnp.asarray(cu, dt), jnp.asarray(cv, dt)
    p = cams.pixel_size[:, None, None]  # (N, 1, 1)
    offset = p * (cu[None, :, None] * cams.right[:, None, :]
                  + cv[None, :, None] * cams.up[:, None, :])  # (N, T, 3)
    n, t = offset.shape[:2]

    def per_item(x):  # (N, ...) -> (N T, ...)
        return jnp.repeat(x, t, axis=0)

    eye, fwd = per_item(cams.eye), per_item(cams.forward)
    if cams.projection == "orthographic":
        eye = eye + offset.reshape(n * t, 3)
    else:
        fwd = fwd + offset.reshape(n * t, 3)
    return Camera(eye, fwd, per_item(cams.right), per_item(cams.up),
                  per_item(cams.pixel_size), (th, tw), cams.projection)


def _onto_mesh(tree, mesh: Mesh):
    """Committed arrays whose devices are not the mesh's, replicated onto the mesh (a `jit`
    over the mesh rejects them otherwise); uncommitted arrays and NumPy pass unchanged."""
    target = NamedSharding(mesh, PartitionSpec())
    mesh_devices = set(mesh.devices.flat)

    def move(x):
        if isinstance(x, jax.Array) and x.committed and x.sharding.device_set != mesh_devices:
            return jax.device_put(x, target)
        return x

    return jax.tree_util.tree_map(move, tree)


def _pad_items(x, n_items):
    n = x.shape[0]
    if n == n_items:
        return x
    idx = np.minimum(np.arange(n_items), n - 1)
    return x[idx]


@eqx.filter_jit
def _render_sharded_impl(replicated, cams, depths, mesh, plan: _Plan):
    """Jitted body: `replicated = (volume, tf, render_kwargs)`, `cams` batched `(N, ...)`,
    `depths` `(N, S)` for the tiles split (None for views)."""
    rep_dyn, rep_static = eqx.partition(replicated, eqx.is_array)
    if plan.split == "tiles":
        items = _tile_cameras(cams, plan.grid, plan.tile_shape)
        depths = jnp.repeat(depths, plan.grid[0] * plan.grid[1], axis=0)
    else:
        items = cams
    cam_dyn, cam_static = eqx.partition(items, eqx.is_array)
    cam_dyn = jax.tree_util.tree_map(lambda x: _pad_items(x, plan.n_items), cam_dyn)
    specs = (PartitionSpec(), PartitionSpec(AXIS))

    if plan.split == "views":
        def local(rd, cd):
            volume, tf, kw = eqx.combine(rd, rep_static)
            return render(volume, tf, eqx.combine(cd, cam_static), **kw)

        args = (rep_dyn, cam_dyn)
    else:
        depths = _pad_items(depths, plan.n_items)

        def local(rd, cd, dep):
            volume, tf, kw = eqx.combine(rd, rep_static)
            local_cams = eqx.combine(cd, cam_static)

            def one(args):
                return render(volume, tf, args[0], depths=args[1], **kw)

            if plan.skipping:  # keep the skipping conds conds (as render does for batches)
                return jax.lax.map(one, (local_cams, dep))
            return jax.vmap(one)((local_cams, dep))

        args = (rep_dyn, cam_dyn, depths)
        specs = specs + (PartitionSpec(AXIS),)
    out = jax.shard_map(local, mesh=mesh, in_specs=specs, out_specs=PartitionSpec(AXIS),
                        check_vma=False)(*args)
    if plan.split == "tiles":
        gy, gx = plan.grid
        th, tw = plan.tile_shape
        h, w = cams.image_size
        n = plan.n_views
        out = out[: n * gy * gx].reshape(n, gy, gx, th, tw, 4)
        out = out.transpose(0, 1, 3, 2, 4, 5).reshape(n, gy * th, gx * tw, 4)[:, :h, :w]
    else:
        out = out[: plan.n_views]
    if plan.replicate:
        out = jax.lax.with_sharding_constraint(out, NamedSharding(mesh, PartitionSpec()))
    return out if plan.batched else out[0]


def render_sharded(
    volume: Volume,
    tf,
    cameras: Camera,
    *,
    devices=None,
    split: str = "auto",
    grid: tuple[int, int] | None = None,
    **render_kwargs,
):
    """`render(volume, tf, cameras, **render_kwargs)` with the work split over devices:
    premultiplied RGBA `(N, H, W, 4)` for a batched camera of N views, `(H, W, 4)` for one.

    `devices`: as in `device_mesh` (`None`: every device of `jax.devices()`; an int; a list of
    devices; a 1-D `Mesh`). `split`: `"views"` (each device renders whole views; a view count
    not divisible by the device count is padded with copies of the last view, rendered and
    dropped; fewer views than devices raise `ValueError`), `"tiles"` (each view's image is cut
    into `grid` `(gy, gx)` tiles rendered by sub-cameras; default grid: `D / gcd(N, D)` tiles,
    as square as the image allows), or `"auto"` (views when N is a multiple of D, tiles
    otherwise; see the module notes for when tiles equal the full render). With one device
    and `split` `"auto"`/`"views"` this is `render` itself.

    Jit- and grad-compatible: call it under `jax.jit`, differentiate through it w.r.t. TF
    parameters and volume values; gradients equal one device's up to float summation order.
    Every other keyword goes to `render` unchanged (`method`, `n_slices`, `depths`, ...).
    Called eagerly, the result is a `jax.Array` replicated over the mesh (so `np.asarray`
    reads it on every host); under `jit`/`grad` XLA lays it out for its consumer.
    """
    if not isinstance(volume, Volume):
        raise ValueError(f"volume must be a jaxvr.Volume, got {type(volume).__name__}")
    if not isinstance(cameras, Camera):
        raise ValueError(f"cameras must be a jaxvr.Camera (one, or batched from jaxvr.orbit / "
                         f"stack_cameras), got {type(cameras).__name__}")
    for k in ("volume", "tf", "camera", "cameras"):
        if k in render_kwargs:
            raise ValueError(f"render_sharded got {k!r} twice: pass it positionally only")
    # the options as render's two values, so that the split reads them in one place
    options = {k: render_kwargs.pop(k) for k in list(render_kwargs)
               if k in INTEGRATION_OPTIONS + SCHEDULE_OPTIONS}
    integration, schedule = render_values(render_kwargs.pop("integration", None),
                                          render_kwargs.pop("schedule", None), **options)
    render_kwargs.update(integration=integration, schedule=schedule)
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    mesh = device_mesh(devices=devices)
    d = mesh.size
    batched = cameras.eye.ndim == 2
    n = int(cameras.eye.shape[0]) if batched else 1
    if grid is not None:
        grid = _check_grid(grid)
        if split == "views":
            raise ValueError("grid applies to split='tiles' (or 'auto'), not split='views'")
        split = "tiles"
    early = schedule.early_termination
    view_slicing = render_kwargs.get("slicing", "view") == "view"
    requested = split
    if split == "auto":
        split = "views" if (n % d == 0 or early > 0 or not view_slicing) else "tiles"
    if split == "tiles" and not view_slicing:
        raise ValueError("split='tiles' needs slicing='view' (a shear-warp render's "
                         "intermediate image belongs to the whole view): use split='views'")
    if split == "views":
        if n < d and requested == "views":
            raise ValueError(
                f"split='views' needs at least as many views as devices: {n} view(s), {d} "
                f"devices. Pass devices={n} (or a shorter device list), or split='tiles' / "
                f"'auto' to cut each view into tiles")
        if d == 1:
            return render(volume, tf, cameras, **render_kwargs)
    cams = cameras if batched else Camera(*(x[None] for x in (
        cameras.eye, cameras.forward, cameras.right, cameras.up, cameras.pixel_size)),
        cameras.image_size, cameras.projection)
    kw = dict(render_kwargs)
    h, w = cams.image_size
    # called eagerly: replicate the images (readable with np.asarray on every host); under a
    # trace (jit, grad) XLA lays them out as the consumer needs (a loss reduces per device)
    replicate = not any(_checks.is_tracer(x) for x in
                        jax.tree_util.tree_leaves((volume, tf, cameras, render_kwargs)))
    if replicate:  # arrays committed to other devices: copy them onto every mesh device
        volume, tf, cams, kw = _onto_mesh((volume, tf, cams, kw), mesh)
    if split == "views":
        n_items = -(-n // d) * d
        plan = _Plan(n, batched, "views", (1, 1), (h, w), n_items, False, replicate)
        return _render_sharded_impl((volume, tf, kw), cams, None, mesh, plan)

    # tiles: the slices of the full views, explicit per item
    n_slices = kw.pop("n_slices", None)
    slice_distance = kw.pop("slice_distance", None)
    depths = kw.pop("depths", None)
    view_depths = resolve_depths(volume, cams, n_slices=n_slices,
                                 slice_distance=slice_distance, depths=depths)  # (n, S)
    if grid is None:
        grid = _choose_grid(d // math.gcd(n, d), h, w)
    gy, gx = grid
    if gy > h or gx > w:
        raise ValueError(f"grid {grid} has more tiles than the {h} x {w} image has pixels "
                         f"along an axis")
    th, tw = -(-h // gy), -(-w // gx)
    tile = resolve_tile(schedule.tile, (h, w))  # the full view's
    full_ts = max(h, w) if tile is None else min(tile, max(h, w))
    schedule = dataclasses.replace(
        schedule, tile=max(1, min(full_ts, th, tw)),  # square tiles of the sub-image: no padding
        skip_empty=schedule.skip_empty and cams.projection != "perspective")
    kw["schedule"] = schedule
    skipping = schedule.skipping
    n_items = -(-(n * gy * gx) // d) * d
    plan = _Plan(n, batched, "tiles", (gy, gx), (th, tw), n_items, skipping, replicate)
    return _render_sharded_impl((volume, tf, kw), cams, view_depths, mesh, plan)


__all__ = ["AXIS", "SPLITS", "device_mesh", "render_sharded"]
