"""How the work of a render is cut and scheduled: `Schedule` (chunks of slices, tiles, skipping,
bands and batches), bands of rows, tiles and their default size, and the tile scheduler that
runs each chunk of slices on its active tiles only, in batches."""

import dataclasses
import typing

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import _checks
from ._march import march_chunk

# `render`'s default slices per chunk, by slicing: the faster of 8 and 16 for each
# (docs/tuning.md)
DEFAULT_CHUNK = {"view": 8, "object": 16}

# about the pixels of a band of rows, by method (`Schedule.band_pixels` by default): an image
# rendered as one tile that has more runs in bands, one after another, so that the residuals a
# gradient recomputes per chunk scale with the band, not the image. Post's bands are 4x larger:
# a post sample costs more in smaller pieces, and its residuals are small (docs/tuning.md).
BAND_PIXELS = {"post": 1 << 18, "segment": 1 << 16, "frustum": 1 << 16}


def split_tiles(x, th, tw, n_ty, n_tx, corners):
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


# pixels per batch of tiles in `scheduled_tiles`: XLA on CPU runs each kernel at a fixed cost,
# so a batch of small tiles shares one launch. Post runs full batches of BIG_BATCHES x
# BATCH_PIXELS first, then full ones of BATCH_PIXELS, then the rest in batches of BATCH_PIXELS
# / 8: its samples are cheap, so the fixed cost weighs; segment and frustum keep one size
# (docs/tuning.md).
BATCH_PIXELS = 16384
BIG_BATCHES = {"post": 4, "segment": 1, "frustum": 1}


# the rest runs in eighths of a batch only in images of at least this many tiles, else in full
# batches: each batch size is one more copy of the march to compile (docs/tuning.md)
EIGHTHS_MIN_TILES = 64


class ImageLayout(typing.NamedTuple):
    """How one view-aligned render cuts its `(H, W)` image (`image_layout`): `tiled` (several
    `tile` x `tile` tiles, `n_ty` x `n_tx`, run by `scheduled_tiles`) or one piece of `n_bands`
    bands of `band_rows` rows; `padded` `(Hp, Wp)`: the image grown to whole tiles or bands."""

    tiled: bool
    tile: int
    n_ty: int
    n_tx: int
    n_bands: int
    band_rows: int
    padded: tuple[int, int]


def image_layout(image_size, schedule: "Schedule") -> ImageLayout:
    """The `ImageLayout` of an `(H, W)` image under a resolved `schedule`: tiles serve skipping
    only (without it one tile: tiles run one after another, docs/tuning.md), a tile is never
    padded past the image, and one tile of more than `band_pixels` runs in bands of whole
    rows, one after another."""
    h, w = (int(n) for n in image_size)
    use_tiles = schedule.tile and schedule.skipping
    ts = min(int(schedule.tile), max(h, w)) if use_tiles else max(h, w)
    n_ty, n_tx = -(-h // ts), -(-w // ts)
    if n_ty * n_tx > 1:
        return ImageLayout(True, ts, n_ty, n_tx, 1, ts, (n_ty * ts, n_tx * ts))
    n_b = max(1, min(h, -(-h * w // schedule.band_pixels)))
    bh = -(-h // n_b)
    n_b = -(-h // bh)
    return ImageLayout(False, ts, 1, 1, n_b, bh, (n_b * bh, w))


def batch_sizes(n_tiles: int, tile: int, schedule: "Schedule") -> list[int]:
    """`scheduled_tiles`' batch sizes in tiles, largest first: `big_batches` full batches of
    `kb = batch_pixels / tile^2` tiles, `kb`, and `kb / 8` in images of at least
    `eighths_min_tiles` tiles (full batches of each but the last, which takes the rest)."""
    kb = max(1, min(n_tiles, schedule.batch_pixels // (tile * tile)))
    sizes = {min(n_tiles, schedule.big_batches * kb), kb}
    if n_tiles >= schedule.eighths_min_tiles:
        sizes.add(max(1, kb // 8))
    return sorted(sizes, reverse=True)


def scheduled_tiles(tile_functions, tiled, xs, *, method, schedule, n_fields, dt):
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
    (docs/perf.md). `xs = (z, z_next, z0, z1)` `(C, K)` as in `march`.

    Reverse mode: each chunk runs under `jax.checkpoint` (one state per chunk is kept) and so
    does each batch inside it (its steps' residuals are held for one batch at a time): 76 /
    89 MB of XLA temp for a 128^2, 96-slice gradient with 64 / 16 px tiles, against 308 / 499
    MB without the chunk checkpoint, and no slower (ad hoc, frustum, in batches of one size; a
    post batch of `BIG_BATCHES["post"] kb` tiles holds that many times the residuals)."""
    org, drc, t_in, t_out, t_len, active = tiled
    n_t, ts = t_in.shape[0], t_in.shape[1]
    early_termination = schedule.early_termination
    sizes = batch_sizes(n_t, ts, schedule)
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
            return march_chunk(sample, colour, (acc_t, prev_t, cur_t),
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


class Schedule(eqx.Module):
    """How a render's work is cut and scheduled, the options that travel together from `render`
    (and `fit`, `render_sharded`, the runner) to the march. None of them changes the image but
    `empty_tolerance` and `early_termination` (each bounded, see `render`).

    - `chunk`: slices per `jax.checkpoint` chunk, also the depth granularity of skipping (None:
      `DEFAULT_CHUNK[slicing]`, 8 view-aligned, 16 object-aligned);
    - `tile`: the tile edge in pixels for skipping, `"auto"` (`auto_tile`), or None (one tile);
    - `skip_empty`: empty-space skipping; `empty_tolerance` in [0, 1): the optical depth a
      skipped brick may hold; `early_termination` in [0, 1): stop a tile once every pixel's
      opacity is >= 1 - t;
    - `band_pixels`: pixels per band of rows of an image rendered as one tile (None:
      `BAND_PIXELS[method]`); `batch_pixels`, `big_batches` (None: `BIG_BATCHES[method]`) and
      `eighths_min_tiles`: the tile scheduler's batch sizes (`scheduled_tiles`).

    Checked on construction (a `ValueError` naming the field); all fields static and
    keyword-only."""

    chunk: int | None = eqx.field(static=True)
    tile: int | str | None = eqx.field(static=True)
    skip_empty: bool = eqx.field(static=True)
    empty_tolerance: float = eqx.field(static=True)
    early_termination: float = eqx.field(static=True)
    band_pixels: int | None = eqx.field(static=True)
    batch_pixels: int = eqx.field(static=True)
    big_batches: int | None = eqx.field(static=True)
    eighths_min_tiles: int = eqx.field(static=True)

    def __init__(self, *, chunk=None, tile="auto", skip_empty=True, empty_tolerance=0.0,
                 early_termination=0.0, band_pixels=None, batch_pixels=BATCH_PIXELS,
                 big_batches=None, eighths_min_tiles=EIGHTHS_MIN_TILES):
        self.chunk = None if chunk is None else _checks.count(chunk, "chunk")
        if isinstance(tile, str):
            if tile != "auto":
                raise ValueError(f"tile must be an int >= 1, 'auto' or None, got {tile!r}")
            self.tile = tile
        else:
            self.tile = None if tile is None else _checks.count(tile, "tile")
        if not isinstance(skip_empty, (bool, np.bool_)):
            raise ValueError(f"skip_empty must be True or False, got {skip_empty!r}")
        self.skip_empty = bool(skip_empty)
        for name, value in (("empty_tolerance", empty_tolerance),
                            ("early_termination", early_termination)):
            v = _checks.real(value, name)
            if not 0.0 <= v < 1.0:
                raise ValueError(f"{name} must be in [0, 1), got {value}")
        self.empty_tolerance = float(empty_tolerance)
        self.early_termination = float(early_termination)
        self.band_pixels = None if band_pixels is None else _checks.count(band_pixels,
                                                                          "band_pixels")
        self.batch_pixels = _checks.count(batch_pixels, "batch_pixels")
        self.big_batches = None if big_batches is None else _checks.count(big_batches,
                                                                          "big_batches")
        self.eighths_min_tiles = _checks.count(eighths_min_tiles, "eighths_min_tiles")

    def resolved(self, *, method: str, slicing: str, image_size, n_steps: int) -> "Schedule":
        """This schedule with every default made concrete for one render (`n_steps` march
        steps): the chunk (at most `n_steps`), the tile (`"auto"` -> `auto_tile(image_size)`),
        the band and big-batch sizes of `method`; `empty_tolerance` 0 without skipping. Equal
        requests give equal values, so a jitted render is compiled once for them."""
        chunk = DEFAULT_CHUNK[slicing] if self.chunk is None else self.chunk
        return dataclasses.replace(
            self, chunk=max(1, min(int(chunk), int(n_steps))),
            tile=resolve_tile(self.tile, image_size),
            empty_tolerance=self.empty_tolerance if self.skip_empty else 0.0,
            band_pixels=BAND_PIXELS[method] if self.band_pixels is None else self.band_pixels,
            big_batches=BIG_BATCHES[method] if self.big_batches is None else self.big_batches)

    @property
    def skipping(self) -> bool:
        """Whether anything is skipped (empty space or opaque tiles): tiles then serve it."""
        return self.skip_empty or self.early_termination > 0

    @property
    def cameras_in_turn(self) -> bool:
        """Whether a batch of cameras renders one camera after another (`lax.map`), not side by
        side (`vmap`): when skipping, so that its conds stay conds (under vmap a cond evaluates
        both branches)."""
        return self.skipping


__all__ = ["BAND_PIXELS", "BATCH_PIXELS", "BIG_BATCHES", "DEFAULT_CHUNK", "EIGHTHS_MIN_TILES",
           "ImageLayout", "Schedule", "auto_tile", "batch_sizes", "image_layout", "resolve_tile",
           "scheduled_tiles", "split_tiles"]
