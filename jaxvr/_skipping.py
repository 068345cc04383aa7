"""Empty-space skipping: bricks of voxels, their value ranges, which of them can hold TF mass
(from the integral table's box means), and which (tile, chunk) pairs of an image can see one."""

import math

import jax
import jax.numpy as jnp
import numpy as np

from .integrals import IntegralTable, box_mean, prefix_tables
from .volume import Volume

# voxels per brick edge for empty-space skipping: FINE_BRICK where the volume has at most
# MAX_FINE_BRICKS such bricks, else BRICK. Finer bricks skip more but cost more to classify
# (docs/tuning.md)
BRICK = 8
FINE_BRICK = 4
MAX_FINE_BRICKS = 16384


def brick_edge(shape) -> int:
    """The brick edge (voxels) that skipping uses for a volume of `shape` `(nz, ny, nx)`."""
    fine = math.prod(max(1, -(-(int(n) - 1) // FINE_BRICK)) for n in shape)
    return FINE_BRICK if fine <= MAX_FINE_BRICKS else BRICK


def brick_ranges(volume: Volume, brick: int | None = None):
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
        # voxel past the end). No edge-padded copy of the volume: faster without one
        # (docs/tuning.md).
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


def nonempty_bricks(volume, table, dt, tolerance=0.0, brick=None):
    """Which bricks can hold TF mass: `(B,)` bool, with their world boxes `(B, 3)` (lower,
    upper). A brick is empty when the TF's mean extinction over its value range, widened by one
    bin on each side (for linear and nearest lookups), is exactly 0 (`box_mean`); with
    `tolerance = t > 0` when no bin of that range has an extinction above `t / L` (`L =
    volume.diagonal`, of the box of voxel centres: the longest a ray runs inside the volume),
    so that the skipped samples of any ray add up to an optical depth of at most `t`.
    `brick`: the edge (default `brick_edge`)."""
    lo, hi, box_lo, box_hi = brick_ranges(volume, brick)
    nf = volume.n_fields
    widen = jnp.asarray([(d[1] - d[0]) / r for d, r in zip(table.domain, table.shape,
                                                          strict=True)], dt)
    vlo = lo.reshape(nf, -1).T - widen[None]
    vhi = hi.reshape(nf, -1).T + widen[None]
    if tolerance > 0:  # the diagonal is > 0: every grid dimension >= 2, spacings > 0
        table = significant_bins(table, float(tolerance) / volume.diagonal)
    return box_mean(table, vlo, vhi)[:, 0] > 0, box_lo, box_hi


def significant_bins(table: IntegralTable, tau_min: float) -> IntegralTable:
    """The one-channel integral table of the indicator `tau > tau_min` of `table`'s bins (its
    box mean is > 0 exactly where some bin of the box has such an extinction)."""
    tau = jax.lax.stop_gradient(table.table[..., 0])
    ind = (tau > tau_min).astype(tau.dtype)
    prefix, _ = prefix_tables(ind, jnp.zeros(ind.shape + (0,), ind.dtype))
    return IntegralTable(prefix, jnp.ones((), ind.dtype), table.domain, table.shape)


def active_chunks(volume, table, camera, ts, n_ty, n_tx, chunk_lo, chunk_hi, dt,
                   tolerance=0.0):
    """Which `(tile, chunk)` pairs can see a non-empty brick: `(T, C)` bool.

    A brick is empty when the TF's mean extinction over its value range, widened by one bin on
    each side (for linear and nearest lookups), is exactly 0 (`box_mean` from the integral
    table). A pair is active when a non-empty brick's screen footprint (plus a 2-pixel margin)
    meets the tile and its depth range meets the chunk's slab. `tolerance`: see
    `nonempty_bricks`."""
    nonempty, box_lo, box_hi = nonempty_bricks(volume, table, dt, tolerance)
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


__all__ = ["BRICK", "FINE_BRICK", "MAX_FINE_BRICKS", "active_chunks", "brick_edge", "brick_ranges",
           "nonempty_bricks", "significant_bins"]
