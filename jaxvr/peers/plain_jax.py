"""The baseline peer: a plain JAX post-classified ray marcher, "what a JAX user writes in an
afternoon" (DESIGN §7) — no pre-integration, no slice buffering, no integral tables.

One ray per pixel centre (orthographic camera), `n` samples at the depths jaxvr's slices use
(`jaxvr.slice_depths`, so the sampling matches `method="post"`), trilinear interpolation with
`jax.scipy.ndimage.map_coordinates(order=1)`, the TF looked up in the nearest bin, opacity
`1 - exp(-tau * step)`, front-to-back compositing in a `lax.fori_loop`, all under one `jit`.
Samples outside the box of voxel centres add nothing.

Used by `jaxvr run configs/time_vs_error.yaml` (peer `plain_jax`); on its own:

    python -m jaxvr.peers.plain_jax      # renders Marschner-Lobb, prints time and RMSE
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.ndimage import map_coordinates

from .._slicing import slice_depths

NAME = "plain_jax"
DESCRIPTION = "plain JAX ray marcher: post-classified, nearest TF bin, map_coordinates"


@partial(jax.jit, static_argnames=("n_steps", "image_size"))
def march(fields, spacing, origin, tau, color, lo, hi, eye, forward, right, up, pixel_size,
          depth0, step, *, n_steps: int, image_size: tuple[int, int]):
    """Premultiplied RGBA `(H, W, 4)`. `fields` `(F, nz, ny, nx)`; `tau` `(R,)*F`, `color`
    `(R,)*F + (3,)`; `lo`, `hi` `(F,)` the TF domain; camera vectors `(3,)`."""
    h, w = image_size
    dt = fields.dtype
    u = (jnp.arange(w, dtype=dt) + 0.5 - w / 2) * pixel_size
    v = (h / 2 - jnp.arange(h, dtype=dt) - 0.5) * pixel_size
    b3 = lambda x: x[None, None, :]  # noqa: E731  (3,) or (F,) -> (1, 1, .), no rank promotion
    origins = b3(eye) + u[None, :, None] * b3(right) + v[:, None, None] * b3(up)  # (H, W, 3)
    shape = b3(jnp.asarray(fields.shape[1:][::-1], dt))  # (nx, ny, nz)
    res = b3(jnp.asarray(tau.shape, dt))
    lo, hi, origin, spacing, forward = b3(lo), b3(hi), b3(origin), b3(spacing), b3(forward)

    def body(k, carry):
        rgb, a = carry
        p = origins + (depth0 + k * step) * forward
        idx = (p - origin) / spacing  # voxel coordinates (x, y, z)
        inside = jnp.all((idx >= 0) & (idx <= shape - 1), axis=-1)
        coords = [idx[..., 2], idx[..., 1], idx[..., 0]]
        s = jnp.stack([map_coordinates(f, coords, order=1, mode="nearest") for f in fields], -1)
        b = jnp.clip(jnp.floor((s - lo) / (hi - lo) * res), 0, res - 1).astype(jnp.int32)
        bins = tuple(b[..., i] for i in range(b.shape[-1]))
        alpha = jnp.where(inside, -jnp.expm1(-tau[bins] * step), jnp.zeros_like(a))
        rgb = rgb + ((1 - a) * alpha)[..., None] * color[bins]
        return rgb, a + (1 - a) * alpha

    rgb, a = jax.lax.fori_loop(0, n_steps, body, (jnp.zeros((h, w, 3), dt),
                                                  jnp.zeros((h, w), dt)))
    return jnp.concatenate([rgb, a[..., None]], axis=-1)


def make_renderer(volume, table, camera, n_slices: int):
    """A zero-argument function that renders `volume` (a `jaxvr.Volume`) through `table` (a
    `jaxvr.TFTable`) seen by the orthographic `camera` with `n_slices` samples per ray."""
    if camera.projection != "orthographic":
        raise ValueError("the plain marcher is orthographic only")
    dt = volume.dtype
    depths = np.asarray(slice_depths(volume, camera, n_slices=n_slices), np.float64)
    tau = np.asarray(table.tau, np.float64)
    col = np.where(tau[..., None] > 0, np.asarray(table.tau_c, np.float64)
                   / np.where(tau > 0, tau, 1.0)[..., None], 0.0)
    (lo, hi) = zip(*table.domain, strict=True)
    arr = lambda x: jnp.asarray(np.asarray(x, np.float64), dt)  # noqa: E731
    args = (volume.fields, arr(volume.spacing), arr(volume.origin), arr(tau), arr(col), arr(lo),
            arr(hi), *(arr(getattr(camera, k)) for k in ("eye", "forward", "right", "up")),
            arr(camera.pixel_size), arr(depths[0]), arr(depths[1] - depths[0]))
    return lambda: march(*args, n_steps=int(n_slices), image_size=tuple(camera.image_size))


if __name__ == "__main__":
    import time

    import jaxvr

    vol = jaxvr.datasets.marschner_lobb(32)
    tf = jaxvr.GaussianMixture([[0.5]], [[0.02]], [30.0], [[0.9, 0.6, 0.2]],
                               domain=[(0.0, 1.0)], resolution=(64,)).table()
    cam = jaxvr.look_at((2.6, -1.8, 1.6), (0, 0, 0), image_size=(64, 64), width=2.9)
    ref = jaxvr.render_reference(vol, tf, cam, subpixels=1)
    f = make_renderer(vol, tf, cam, 128)
    jax.block_until_ready(f())
    t0 = time.perf_counter()
    img = jax.block_until_ready(f())
    print(f"plain marcher: {time.perf_counter() - t0:.4f} s, "
          f"RMSE {float(np.sqrt(np.mean((np.asarray(img) - ref) ** 2))):.4g}")
