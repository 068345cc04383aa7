"""The memory a render or its gradient needs, estimated before it is traced: from the image
size, the cameras, the slices and their chunks, the band or tile batch marched at once and the
dtype, so that a request beyond the machine's memory is refused with what it needs instead of
XLA's RESOURCE_EXHAUSTED or the kernel's out-of-memory kill.

The estimate counts XLA's allocation for the render's program (`memory_analysis()`: its
temporaries and its output) plus the volume and the integral table, as a sum of four parts in
numbers of the volume's dtype, with per-method weights fitted to the programs XLA compiles
(`experiments/memory.py`, which also checks the estimate within 2x across methods, slicings,
sizes, chunks, dtypes, skipping and batched cameras; docs/memory.md):

- per image pixel (its rays, accumulators, output, and in reverse mode what each pixel keeps
  through the march);
- per pixel in flight (a band of rows, a batch of tiles, or the intermediate image of
  object-aligned slicing: the working set of one slice step);
- reverse mode only, per pixel and chunk of slices: the carry that `jax.checkpoint` keeps per
  chunk;
- reverse mode only, per pixel in flight and slice of a chunk: the residuals of the one chunk
  recomputed at a time.
"""

import typing

import numpy as np

from . import _checks
from ._tiling import Schedule, batch_sizes, image_layout

# numbers (of the dtype) per pixel: (image, flight) forward; (image, flight, carry per chunk,
# residuals per slice of a chunk) in reverse mode. Fitted to XLA's CPU programs at 32^2-600^2,
# 64-192 slices, chunks 8-32 (experiments/memory.py; docs/memory.md).
FORWARD = {"post": (18.0, 18.0), "segment": (18.0, 62.0), "frustum": (18.0, 62.0)}
GRADIENT = {"post": (22.0, 22.0, 3.0, 24.0), "segment": (53.0, 97.0, 4.5, 52.5),
            "frustum": (53.0, 99.0, 4.5, 52.5)}


class RenderWork(typing.NamedTuple):
    """The sizes that set a render's memory (`render_work`): `image_pixels`, summed over the
    cameras (object-aligned: output and intermediate image); `flight_pixels`, marched at once;
    `n_chunks` chunks of `chunk` slice steps."""

    image_pixels: int
    flight_pixels: int
    n_chunks: int
    chunk: int


def render_work(*, method: str, image_size, n_cameras: int, n_steps: int, schedule: Schedule,
                layouts=None) -> RenderWork:
    """The `RenderWork` of a render of `n_cameras` `(H, W)` images in `n_steps` slice steps
    under a resolved `schedule`; `layouts`: object-aligned slicing's plan (`shearwarp.plan`,
    one entry per principal axis), None for view-aligned slices."""
    h, w = (int(n) for n in image_size)
    chunk = int(schedule.chunk)
    n_chunks = -(-int(n_steps) // chunk)
    if layouts is not None:  # one camera after another; the intermediate image in flight
        inter = max(lay[2] * lay[3] for lay in layouts)
        return RenderWork(n_cameras * (h * w + inter), inter, n_chunks, chunk)
    lay = image_layout(image_size, schedule)
    hp, wp = lay.padded
    if lay.tiled:
        n_t = lay.n_ty * lay.n_tx
        flight = batch_sizes(n_t, lay.tile, schedule)[0] * lay.tile ** 2
    else:
        flight = lay.band_rows * wp
    # batched cameras run side by side (vmap) unless skipping, which runs them one by one
    side_by_side = 1 if schedule.skipping else n_cameras
    return RenderWork(n_cameras * hp * wp, side_by_side * flight, n_chunks, chunk)


def render_bytes(work: RenderWork, *, method: str, itemsize: int, gradient: bool) -> int:
    """Estimated bytes of XLA's allocation for a render (`gradient`: the render and its reverse
    mode) of `work` in a dtype of `itemsize` bytes, without the volume and table."""
    if gradient:
        image, flight, carry, step = GRADIENT[method]
        n = (image * work.image_pixels + flight * work.flight_pixels
             + carry * work.n_chunks * work.image_pixels + step * work.chunk * work.flight_pixels)
    else:
        image, flight = FORWARD[method]
        n = image * work.image_pixels + flight * work.flight_pixels
    return int(n * itemsize)


def is_differentiated(leaves) -> bool:
    """Whether any of `leaves` is being differentiated here (`jax.grad`, `jax.vjp`,
    `jax.linearize`, `jax.jvp`), seen through one `vmap`: JAX names no public type for its
    linearisation and JVP tracers, so their names are matched. Only the memory estimate uses
    this (a miss makes it count the forward render)."""
    names = ("LinearizeTracer", "JVPTracer")
    for x in leaves:
        for t in (x, getattr(x, "val", None)):
            if t is not None and type(t).__name__ in names:
                return True
    return False


def check_render_memory(*, method: str, slicing: str, image_size, n_cameras: int, n_steps: int,
                        schedule: Schedule, layouts, dtype, gradient: bool,
                        input_bytes: int) -> int:
    """The estimated bytes of a render (`render_bytes` plus `input_bytes`, the volume's and the
    table's), after a `ValueError` naming `camera.image_size` when they exceed what the machine
    has available (`_checks.fits_in_memory`): the image, cameras, slices and chunk in words, and
    what would make it fit."""
    work = render_work(method=method, image_size=image_size, n_cameras=n_cameras,
                       n_steps=n_steps, schedule=schedule, layouts=layouts)
    n = render_bytes(work, method=method, itemsize=np.dtype(dtype).itemsize,
                     gradient=gradient) + int(input_bytes)
    h, w = (int(x) for x in image_size)
    what = (f"a {h} x {w} {method} render{'' if n_cameras == 1 else f' of {n_cameras} cameras'}"
            f"{' and its gradient' if gradient else ''} ({slicing}-aligned, {n_steps} slice steps"
            f" in chunks of {work.chunk}, {np.dtype(dtype).name})")
    _checks.fits_in_memory(
        n, what, "camera.image_size", fraction=1.0,
        hint="render fewer pixels or cameras at once, fewer slices, or a smaller chunk "
             "(estimate: docs/memory.md)")
    return n


__all__ = ["FORWARD", "GRADIENT", "RenderWork", "check_render_memory", "is_differentiated",
           "render_bytes", "render_work"]
