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
from .shearwarp import axis_chunk

# numbers (of the dtype) per pixel: (image, flight) forward; (image, flight, carry per chunk,
# residuals per slice of a chunk) in reverse mode. Fitted to XLA's CPU programs at 32^2-600^2,
# 64-192 slices, chunks 8-32 (experiments/memory.py; docs/memory.md).
FORWARD = {"post": (18.0, 18.0), "segment": (18.0, 62.0), "frustum": (18.0, 62.0)}
GRADIENT = {"post": (22.0, 22.0, 3.0, 24.0), "segment": (53.0, 97.0, 4.5, 52.5),
            "frustum": (53.0, 99.0, 4.5, 52.5)}


class RenderWork(typing.NamedTuple):
    """The sizes that set a render's memory (`render_work`), for one branch of its program:
    `image_pixels`, held through the render (summed over the cameras that run side by side, and
    in reverse mode over all cameras; object-aligned: output and intermediate image);
    `flight_pixels`, marched at once; `n_chunks` chunks of `chunk` slice steps;
    `output_pixels`, the whole output's pixels (4 numbers each); `copied`, numbers copied once
    per render (object-aligned: the zero-padded slices of the volume)."""

    image_pixels: int
    flight_pixels: int
    n_chunks: int
    chunk: int
    output_pixels: int
    copied: int = 0


def render_work(*, method: str, image_size, n_cameras: int, n_steps: int, schedule: Schedule,
                layouts=None, volume_shape=None, n_fields: int = 1,
                gradient: bool = False) -> tuple[RenderWork, ...]:
    """The `RenderWork` of each branch of a render of `n_cameras` `(H, W)` images in `n_steps`
    slice steps under a resolved `schedule` (one branch view-aligned; object-aligned, one per
    principal axis of `layouts`, `shearwarp.plan`, on a volume of `volume_shape` `(Z, Y, X)`
    and `n_fields` fields).
    Cameras run side by side (vmap) or one after another (`Schedule.cameras_in_turn`, and
    always object-aligned); one after another, a forward render holds one camera's work and
    every camera's output, reverse mode every camera's carries."""
    h, w = (int(n) for n in image_size)
    out = n_cameras * h * w
    if layouts is not None:
        shape_xyz = tuple(volume_shape)[::-1]
        works = []
        for lay in layouts:
            n_s = lay[1]
            chunk = axis_chunk(shape_xyz[lay[0]], n_s, schedule.chunk)
            steps = n_s - (0 if method == "post" else 1)
            inter = lay[2] * lay[3]
            held = (n_cameras if gradient else 1) * (h * w + inter)
            # the slices zero-padded to at most the intermediate image's extent in voxels plus
            # margins (shearwarp's slab buffer)
            m = lay[4]
            copied = n_fields * shape_xyz[lay[0]] * (lay[2] // m + 20) * (lay[3] // m + 20)
            works.append(RenderWork(held, inter, -(-steps // chunk), chunk, out, copied))
        return tuple(works)
    chunk = int(schedule.chunk)
    lay = image_layout(image_size, schedule)
    hp, wp = lay.padded
    if lay.tiled:
        flight = batch_sizes(lay.n_ty * lay.n_tx, lay.tile, schedule)[0] * lay.tile ** 2
    else:
        flight = lay.band_rows * wp
    together = 1 if schedule.cameras_in_turn else n_cameras
    held = (n_cameras if gradient else together) * hp * wp
    return (RenderWork(held, together * flight, -(-int(n_steps) // chunk), chunk, out),)


def render_bytes(works, *, method: str, itemsize: int, mode: str | None) -> int:
    """Estimated bytes of XLA's allocation for a render of `works` (`render_work`) in a dtype of
    `itemsize` bytes, without the volume and table. `mode`: None (the render), `"forward"` (a
    JVP: the render and its tangent, twice the render) or `"reverse"` (the render and its
    reverse mode: a branch of `lax.switch` keeps its own residuals, so branches add up)."""
    parts = []
    for work in works:
        if mode == "reverse":
            image, flight, carry, step = GRADIENT[method]
            n = (image * work.image_pixels + flight * work.flight_pixels
                 + carry * work.n_chunks * work.image_pixels
                 + step * work.chunk * work.flight_pixels)
        else:
            image, flight = FORWARD[method]
            n = (image * work.image_pixels + flight * work.flight_pixels) * (2 if mode else 1)
        parts.append(n + 4 * max(0, work.output_pixels - work.image_pixels) + work.copied)
    n = sum(parts) if mode == "reverse" else max(parts)
    return int(n * itemsize)


def differentiation(leaves) -> str | None:
    """How any of `leaves` is being differentiated here: `"reverse"` (a linearisation:
    `jax.grad`, `jax.vjp`, `jax.linearize`, whose residuals are kept), `"forward"` (`jax.jvp`,
    `jax.jacfwd`) or None, seen through one `vmap`. JAX names no public type for its tracers,
    so their names are matched; only the memory estimate uses this (a miss counts the forward
    render)."""
    found = None
    for x in leaves:
        for t in (x, getattr(x, "val", None)):
            name = type(t).__name__ if t is not None else ""
            if name == "LinearizeTracer":
                return "reverse"
            if name == "JVPTracer":
                found = "forward"
    return found


def check_render_memory(*, method: str, slicing: str, image_size, n_cameras: int, n_steps: int,
                        schedule: Schedule, layouts, volume_shape, n_fields: int, dtype,
                        mode: str | None,
                        input_bytes: int, device=None, check: bool = True) -> int:
    """The estimated bytes of a render (`render_bytes` plus `input_bytes`, the volume's and the
    table's); with `check`, first a `ValueError` naming `camera.image_size` when the bytes the
    render adds to its inputs (which exist already) exceed what `device` has available
    (`_checks.fits_in_memory`; off CPU, whose programs fitted the weights, only beyond twice
    that): the image, cameras, slices and chunk in words, and what would make it fit."""
    works = render_work(method=method, image_size=image_size, n_cameras=n_cameras,
                        n_steps=n_steps, schedule=schedule, layouts=layouts,
                        volume_shape=volume_shape, n_fields=n_fields,
                        gradient=mode == "reverse")
    adds = render_bytes(works, method=method, itemsize=np.dtype(dtype).itemsize, mode=mode)
    if check:
        h, w = (int(x) for x in image_size)
        chunks = sorted({wk.chunk for wk in works})
        what = (f"a {h} x {w} {method} render"
                f"{'' if n_cameras == 1 else f' of {n_cameras} cameras'}"
                f"{' and its gradient' if mode == 'reverse' else ''}"
                f"{' and its JVP' if mode == 'forward' else ''} ({slicing}-aligned, {n_steps} "
                f"slice steps in chunks of {'/'.join(map(str, chunks))}, {np.dtype(dtype).name})")
        on_cpu = device is None or device.platform == "cpu"
        _checks.fits_in_memory(
            adds, what, "camera.image_size", fraction=1.0 if on_cpu else 2.0, device=device,
            hint="render fewer pixels or cameras at once, fewer slices, or a smaller chunk "
                 "(estimate: docs/memory.md)")
    return adds + int(input_bytes)


__all__ = ["FORWARD", "GRADIENT", "RenderWork", "check_render_memory", "differentiation",
           "render_bytes", "render_work"]
