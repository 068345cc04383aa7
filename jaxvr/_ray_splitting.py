"""Exact float64 integration of rays through a trilinear grid and a piecewise-constant TF by
analytic ray splitting (the reference renderer's integrator).

The method is Weiss & Westermann, "Analytic Ray Splitting for Controlled Precision DVR" (EuroVis
2021 short papers, 31-35, doi:10.2312/evs.20211051): inside a cell of the grid (the box between
2 x 2 x 2 neighbouring voxel centres) the trilinear field along a ray is a cubic in the ray
parameter, so the ray can be split analytically into monotone pieces (at the real roots of the
cubic's derivative, a quadratic) and, on each, at the points where the field takes the TF's
control values. They split at the control points of a piecewise-polynomial TF and integrate with
a quadrature of controlled precision; here the TF is piecewise constant (DESIGN §1), so the cuts
are the interior bin edges (found on each monotone piece by a bracketed, safeguarded Newton solve
to ~1e-14 in the cell's parameter), every field stays in one bin between consecutive cuts, and each
piece's emission-absorption integral (DESIGN §2.1, Eq. 1-2) is a closed form: `alpha = 1 - e^-x`,
colour `tau c l (1 - e^-x) / x` with `x = tau l`, composited front to back. No step size: the
result is exact up to float64 rounding. Cells are walked with a 3-D DDA (Amanatides & Woo).

Vectorised: `CHUNK` slots of rays advance together in one `lax.while_loop`, and a slot whose ray
finishes takes the next ray of the queue at once. One iteration is one *window* per slot: the part
of the current cell from the current position to the first of (the cell's exit, the next
extremum of any field, the `K`-th next bin-edge crossing of any field), so it holds at most `K`
crossings per field and has a fixed shape, while a cell with many crossings takes several windows.
The cap on a ray's windows is a bound computed on the host from the data (`iteration_cap`); a ray
still unfinished at the cap is an error, never a silent cut.

This module is independent of the renderer (`jaxvr.render`) that the reference judges: it imports
no renderer module, only jax and numpy.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

WINDOW = 4  # bin-edge crossings per field solved at once (the window's K)
CHUNK = 2048  # rays in flight together (slots)
NEWTON_ITERATIONS = 100  # cap of the safeguarded Newton loop (bisection alone needs ~47)
TOLERANCE = 1e-14  # on the cell parameter w in [0, 1]
_MARGIN = 1e-9  # bin units: an edge this close to a cell's value range counts as inside


# --------------------------------------------------------------------------------------------
# The cubic inside one cell


def _lerp_poly(a, b, t0, dt):
    """`a + t (b - a)` for polynomials `a`, `b` in w (lists of coefficient arrays, lowest first)
    and the linear `t = t0 + dt w`: one degree more."""
    d = [bi - ai for ai, bi in zip(a, b, strict=True)]
    out = [ai + t0 * di for ai, di in zip(a, d, strict=True)] + [jnp.zeros_like(a[0])]
    for k, di in enumerate(d):
        out[k + 1] = out[k + 1] + dt * di
    return out


def cubic_coefficients(corners, x0, x1):
    """The trilinear interpolant along a segment of one cell as a cubic in `w` in `[0, 1]`.

    Args:
        corners: `(..., 8)` the cell's corner values, index `4 dz + 2 dy + dx`.
        x0, x1: `(..., 3)` the segment's ends in cell-local coordinates `(x, y, z)` (`[0, 1]^3`
            inside the cell), broadcast against `corners[..., 0]`.
    Returns:
        `(..., 4)` coefficients `p0..p3`, `f(w) = p0 + p1 w + p2 w^2 + p3 w^3` at the point
        `x0 + w (x1 - x0)`; exact (a trilinear function of a linear one), no fit.
    """
    v = [corners[..., n] for n in range(8)]
    d = x1 - x0
    ex = [_lerp_poly([v[4 * dz + 2 * dy]], [v[4 * dz + 2 * dy + 1]], x0[..., 0], d[..., 0])
          for dz in (0, 1) for dy in (0, 1)]  # along x, for (dz, dy) = 00, 01, 10, 11
    ey = [_lerp_poly(ex[2 * dz], ex[2 * dz + 1], x0[..., 1], d[..., 1]) for dz in (0, 1)]
    ez = _lerp_poly(ey[0], ey[1], x0[..., 2], d[..., 2])
    return jnp.stack(ez, axis=-1)


def evaluate(p, w):
    """The cubics `p` `(..., 4)` at `w` `(...)` (Horner) -> `(...)`."""
    return ((p[..., 3] * w + p[..., 2]) * w + p[..., 1]) * w + p[..., 0]


def slope(p, w):
    """The derivatives of the cubics `p` `(..., 4)` at `w` `(...)` -> `(...)`."""
    return (3.0 * p[..., 3] * w + 2.0 * p[..., 2]) * w + p[..., 1]


def derivative_roots(p):
    """The real roots of the derivatives `3 p3 w^2 + 2 p2 w + p1` of the cubics `p` `(..., 4)`:
    `(..., 2)`, `inf` where there is none. Closed form with the cancellation-free quadratic
    formula; a vanishing `p3` (the field linear or quadratic along the ray) gives the linear root
    or none, a double root is returned twice, a constant has none."""
    a, b, c = 3.0 * p[..., 3], 2.0 * p[..., 2], p[..., 1]
    disc = b * b - 4.0 * a * c
    real = disc >= 0
    q = -0.5 * (b + jnp.where(b < 0, -1.0, 1.0) * jnp.sqrt(jnp.where(real, disc, 0.0)))
    quad = real & (a != 0)
    r1 = jnp.where(quad, q / jnp.where(a != 0, a, 1.0), jnp.inf)
    # c / q: the other quadratic root, or -c / b when a = 0; q = 0 with a != 0 means b = c = 0
    r2 = jnp.where(real & (q != 0), c / jnp.where(q != 0, q, 1.0), jnp.where(quad, 0.0, jnp.inf))
    return jnp.stack([r1, r2], axis=-1)


def solve_crossings(p, level, lo, hi, rising, active):
    """Where the cubics `p` `(..., 4)`, monotone on `[lo, hi]` `(...)` (rising where `rising`),
    take the value `level` `(...)`, which must lie strictly between their values at `lo` and `hi`
    where `active` `(...)` (elsewhere the result is some point of `[lo, hi]`).

    Safeguarded Newton (Numerical Recipes' `rtsafe`): a Newton step where it stays inside the
    bracket and is at most half the step before, else bisection; the bracket shrinks every
    iteration, and the loop stops where the step (Newton's or the bracket) is below `TOLERANCE`
    (or the value is hit) for every element. Returns `w` `(...)` in `[lo, hi]`.
    """
    sign = jnp.where(rising, 1.0, -1.0)
    f_lo, f_hi = evaluate(p, lo), evaluate(p, hi)
    span = f_hi - f_lo
    guess = lo + jnp.clip((level - f_lo) / jnp.where(span != 0, span, 1.0), 0.0, 1.0) * (hi - lo)
    lo_, hi_ = lo, hi
    done = ~active | (hi - lo <= TOLERANCE)

    def cond(state):
        it, _, _, _, _, done = state
        return (it < NEWTON_ITERATIONS) & ~jnp.all(done)

    def body(state):
        it, x, lo_, hi_, dx_old, done = state
        g = sign * (evaluate(p, x) - level)
        dg = sign * slope(p, x)
        lo_ = jnp.where(g < 0, x, lo_)
        hi_ = jnp.where(g > 0, x, hi_)
        step = -g / jnp.where(dg > 0, dg, 1.0)
        newton = x + step
        # a Newton step below the tolerance is converged (its own rounding may leave the bracket)
        small = (dg > 0) & (jnp.abs(step) <= TOLERANCE)
        bisect = ((dg <= 0) | (newton <= lo_) | (newton >= hi_)
                  | (jnp.abs(2.0 * g) > jnp.abs(dx_old * dg)))
        x_new = jnp.where(small, jnp.clip(newton, lo_, hi_),
                          jnp.where(bisect, 0.5 * (lo_ + hi_), newton))
        dx = x_new - x
        stop = small | (g == 0) | (jnp.abs(dx) <= TOLERANCE) | (hi_ - lo_ <= TOLERANCE)
        x = jnp.where(done | (g == 0), x, x_new)
        return it + 1, x, lo_, hi_, jnp.where(done, dx_old, dx), done | stop

    state = (jnp.int32(0), guess, lo_, hi_, hi - lo, done)
    _, x, _, _, _, _ = jax.lax.while_loop(cond, body, state)
    return jnp.clip(x, lo, hi)


# --------------------------------------------------------------------------------------------
# Host-side bounds from the data


def edges_per_cell(fields, domain, bins) -> tuple[int, ...]:
    """Per field, the most interior bin edges inside any one cell's value range.

    A trilinear interpolant inside a cell lies between its smallest and largest corner value,
    so no segment in a cell crosses other edges; with `_MARGIN` for rounding.

    Args:
        fields: `(F, nz, ny, nx)` concrete values.
        domain: F pairs `(lo, hi)`; bins: F bin counts `R_f`.
    Returns: F ints.
    """
    out = []
    for f, ((lo, hi), r) in enumerate(zip(domain, bins, strict=True)):
        u = (np.asarray(fields[f], np.float64) - lo) * (r / (hi - lo))
        mn, mx = u, u
        for ax in range(3):
            sl_a = tuple(slice(1, None) if a == ax else slice(None) for a in range(3))
            sl_b = tuple(slice(None, -1) if a == ax else slice(None) for a in range(3))
            mn = np.minimum(mn[sl_a], mn[sl_b])
            mx = np.maximum(mx[sl_a], mx[sl_b])
        first = np.maximum(np.ceil(mn - _MARGIN), 1)
        last = np.minimum(np.floor(mx + _MARGIN), r - 1)
        out.append(int(np.max(np.maximum(last - first + 1, 0), initial=0)))
    return tuple(out)


def window_size(window: int = WINDOW) -> int:
    """The crossings per field solved in one window: `window`, at least 2, so that each window
    that ends at a crossing moves past at least one new edge. The same for every TF (a field
    with fewer interior edges leaves some unused), so that TFs share one program."""
    if int(window) < 2:
        raise ValueError(f"window must be >= 2, got {window}")
    return int(window)


def iteration_cap(shape, edges: tuple[int, ...], k: int) -> int:
    """An upper bound on the windows any ray takes: the cells it can visit (`nx + ny + nz`) times
    the windows of one cell: the last one, 2 per field at derivative roots, and per field one
    each time `k` crossings are solved (a cubic crosses each of the `edges[f]` edges of a cell at
    most 3 times, and each such window moves past at least `k - 1` of them)."""
    per_cell = 1 + 2 * len(edges) + sum(3 * e // max(k - 1, 1) + 1 for e in edges)
    return int(sum(shape)) * per_cell


# --------------------------------------------------------------------------------------------
# The traversal


def _window(p, w, rmax, k, active):
    """One window of one cell: `p` `(B, F, 4)` the cell's cubics in bin units, `w` `(B,)` the
    current position, `rmax` `(F,)` the largest interior edge per field (`R_f - 1`), `active`
    `(B,)` the slots that hold a ray (the others solve nothing). Returns the
    sorted cut points `(B, F k + 2)` from `w` to the window's end, and the end `(B,)`."""
    roots = derivative_roots(p)  # (B, F, 2)
    ahead = (roots > w[:, None, None]) & (roots < 1.0)
    w_piece = jnp.min(jnp.where(ahead, roots, 1.0), axis=(1, 2))  # every field monotone up to it
    wb = jnp.broadcast_to(w[:, None], p.shape[:2])
    ua, ub = evaluate(p, wb), evaluate(p, jnp.broadcast_to(w_piece[:, None], p.shape[:2]))
    rising = ub > ua
    # the first interior edge past the current value (values outside the domain: its edge)
    base = jnp.where(rising, jnp.maximum(jnp.floor(ua) + 1.0, 1.0),
                     jnp.minimum(jnp.ceil(ua) - 1.0, rmax[None, :]))
    j = jnp.arange(k + 1, dtype=p.dtype)[None, None, :]
    edge = base[..., None] + jnp.where(rising[..., None], j, -j)  # (B, F, k + 1)
    between = jnp.where(rising[..., None], edge < ub[..., None], edge > ub[..., None])
    valid = (between & (ua != ub)[..., None] & (edge >= 1.0) & (edge <= rmax[None, :, None])
             & active[:, None, None])
    cut = _solve_compact(p, edge[..., :k], w, w_piece, rising, valid[..., :k])
    # each field's crossings come in order along its monotone piece (cummax: rounding too)
    cut = jax.lax.cummax(jnp.where(valid[..., :k], cut, 1.0), axis=2)
    # a field with more than k crossings ahead ends the window at its k-th
    more = valid[..., k]
    w_end = jnp.minimum(w_piece, jnp.min(jnp.where(more, cut[..., k - 1], 1.0), axis=1))
    cuts = jnp.minimum(cut, w_end[:, None, None])
    columns = [cuts[:, f, j] for f in range(cuts.shape[1]) for j in range(k)]
    if cuts.shape[1] > 1:  # merge the fields' sorted lists
        columns = sort_columns(columns)
    return jnp.stack([w, *columns, w_end], axis=1), w_end


def _solve_compact(p, level, lo, hi, rising, valid):
    """`solve_crossings` for the `valid` elements of `level` `(B, F, k)` only (a few percent on
    real data), gathered `B` at a time into a dense batch (as many rounds as needed); `p`
    `(B, F, 4)`, `lo`, `hi` `(B,)`, `rising` `(B, F)`. Returns `(B, F, k)` (invalid: 1)."""
    b, n_f, k = level.shape
    n = b * n_f * k
    size = b
    flat = valid.reshape(-1)
    rank = jnp.cumsum(flat, dtype=jnp.int32) - 1
    total = jnp.sum(flat, dtype=jnp.int32)
    element = jnp.arange(n, dtype=jnp.int32)
    levels = level.reshape(-1)
    cubics = p.reshape(b * n_f, 4)
    rises = rising.reshape(-1)

    def cond(state):
        r, _ = state
        return r * size < total

    def body(state):
        r, out = state
        start = r * size
        mine = flat & (rank >= start) & (rank < start + size)
        # the elements of this round, densely: which element each of the `size` places holds
        which = jnp.zeros(size, jnp.int32).at[jnp.where(mine, rank - start, size)].set(
            element, mode="drop")
        used = jnp.arange(size, dtype=jnp.int32) < total - start
        ray, field_ = which // (n_f * k), which // k
        x = solve_crossings(cubics[field_], levels[which], lo[ray], hi[ray], rises[field_],
                            used)
        return r + 1, out.at[jnp.where(used, which, n)].set(x, mode="drop")

    _, out = jax.lax.while_loop(cond, body, (jnp.int32(0), jnp.ones(n, lo.dtype)))
    return out.reshape(b, n_f, k)


def _merge_sort_pairs(n: int) -> list[tuple[int, int]]:
    """Batcher's odd-even merge sort: the comparators `(i, j)`, `i < j`, of a sorting network
    for `n` (a power of two) elements."""
    pairs = []

    def merge(lo, size, r):
        step = 2 * r
        if step < size:
            merge(lo, size, step)
            merge(lo + r, size, step)
            pairs.extend((i, i + r) for i in range(lo + r, lo + size - r, step))
        else:
            pairs.append((lo, lo + r))

    def sort(lo, size):
        if size > 1:
            sort(lo, size // 2)
            sort(lo + size // 2, size // 2)
            merge(lo, size, 1)

    sort(0, n)
    return pairs


def sort_columns(columns):
    """The arrays `columns` (a list of `(B,)`) sorted elementwise: `out[0] <= out[1] <= ...`, by
    a sorting network of min/max (one fused elementwise pass on CPU, where a sort along a short
    axis is slow). Padded to a power of two with `+inf`, which sorts last and is dropped."""
    n = len(columns)
    size = 1 << max(n - 1, 0).bit_length()
    cols = list(columns) + [jnp.full_like(columns[0], jnp.inf)] * (size - n)
    for i, j in _merge_sort_pairs(size):
        cols[i], cols[j] = jnp.minimum(cols[i], cols[j]), jnp.maximum(cols[i], cols[j])
    return cols[:n]


def _composite(points, p, length, table, bins):
    """Premultiplied `(rgb (B, 3), alpha (B,))` of the pieces between the sorted `points`
    `(B, P + 1)` of a window; `length` `(B,)` the world length of the whole cell's segment;
    `table` `(>= prod R, 4)` the bins' `(tau, tau c)`, flat in C order, `bins` `(F,)` int32."""
    dw = points[:, 1:] - points[:, :-1]  # (B, P)
    mid = 0.5 * (points[:, 1:] + points[:, :-1])
    u = evaluate(p[:, None, :, :], jnp.broadcast_to(mid[:, :, None], (*mid.shape, p.shape[1])))
    index = jnp.zeros(mid.shape, jnp.int32)
    for f in range(p.shape[1]):
        r = bins[f]
        index = index * r + jnp.clip(jnp.floor(u[..., f]).astype(jnp.int32), 0, r - 1)
    bin_ = table[index]  # (B, P, 4)
    piece_len = length[:, None] * dw
    depth = bin_[..., 0] * piece_len
    a = -jnp.expm1(-depth)
    # emission of a piece: tau c l (1 - e^-x) / x, x -> 0: tau c l
    grow = jnp.where(depth > 0, a / jnp.where(depth > 0, depth, 1.0), 1.0)
    weight = piece_len * grow
    trans = jnp.ones_like(length)
    rgb = jnp.zeros((length.shape[0], 3), length.dtype)
    for i in range(dw.shape[1]):  # front to back, unrolled (P is small)
        rgb = rgb + bin_[:, i, 1:] * (trans * weight[:, i])[:, None]
        trans = trans * (1.0 - a[:, i])
    return rgb, 1.0 - trans


class _Slots(NamedTuple):
    """The rays in flight, one per slot, each `(B, ...)`."""

    ray: jax.Array  # index into the queue
    g0: jax.Array  # grid-space origin (B, 3)
    gd: jax.Array  # grid-space direction (B, 3)
    t_out: jax.Array  # where the ray leaves the box
    speed: jax.Array  # world length per unit t
    cell: jax.Array  # (B, 3) int32, (i, j, k) of the current cell
    t_a: jax.Array  # where the ray entered the current cell
    w: jax.Array  # position in the cell's segment, [0, 1)
    acc: jax.Array  # (B, 4) composited so far
    count: jax.Array  # windows taken
    active: jax.Array  # the slot holds an unfinished ray


def _load(slots: _Slots, free, rays, n_rays, next_ray, dims):
    """Fill the `free` slots with the next rays of the queue `rays` `(M, 9)` (its first `n_rays`
    are real): origin, direction (grid space), `t_enter`, `t_leave`, speed; `dims` `(3,)`
    int32 the grid's `(nx, ny, nz)`."""
    new_id = next_ray + jnp.cumsum(free, dtype=jnp.int32) - 1
    take = free & (new_id < n_rays)
    r = rays[jnp.clip(new_id, 0, rays.shape[0] - 1)]
    g0, gd, t_in, t_out, speed = r[:, 0:3], r[:, 3:6], r[:, 6], r[:, 7], r[:, 8]
    g_in = g0 + t_in[:, None] * gd
    start = jnp.where(gd < 0, jnp.ceil(g_in) - 1.0, jnp.floor(g_in))
    cell = jnp.clip(start.astype(jnp.int32), 0, dims[None, :] - 2)
    t1, t3 = take, take[:, None]
    loaded = _Slots(
        jnp.where(t1, new_id, slots.ray), jnp.where(t3, g0, slots.g0),
        jnp.where(t3, gd, slots.gd), jnp.where(t1, t_out, slots.t_out),
        jnp.where(t1, speed, slots.speed), jnp.where(t3, cell, slots.cell),
        jnp.where(t1, t_in, slots.t_a), jnp.where(t1, 0.0, slots.w),
        jnp.where(t3, 0.0, slots.acc), jnp.where(t1, 0, slots.count),
        jnp.where(free, take, slots.active))
    return loaded, next_ray + jnp.sum(take, dtype=jnp.int32)


def _advance(slots: _Slots, fields, scale, offset, table, dims, bins, k):
    """One window of every slot's ray: the new slots (the finished rays marked inactive, their
    `acc` final) and which slots finished now."""
    g0, gd, cell, t_a, w, done = slots.g0, slots.gd, slots.cell, slots.t_a, slots.w, ~slots.active
    n = dims[None, :]
    moving = gd != 0
    bound = (cell + (gd > 0).astype(jnp.int32)).astype(g0.dtype)
    t_next = jnp.where(moving, (bound - g0) / jnp.where(moving, gd, 1.0), jnp.inf)
    t_cell = jnp.min(t_next, axis=1)
    t_b = jnp.maximum(jnp.minimum(t_cell, slots.t_out), t_a)
    corner0 = cell.astype(g0.dtype)
    x0 = g0 + t_a[:, None] * gd - corner0
    x1 = g0 + t_b[:, None] * gd - corner0
    nx, nxy = dims[0], dims[0] * dims[1]
    offsets = jnp.stack([dz * nxy + dy * nx + dx
                         for dz in (0, 1) for dy in (0, 1) for dx in (0, 1)])
    flat = (cell[:, 2] * dims[1] + cell[:, 1]) * nx + cell[:, 0]
    corners = jnp.moveaxis(fields[:, flat[:, None] + offsets[None, :]], 0, 1)  # (B, F, 8)
    p = cubic_coefficients(corners, x0[:, None, :], x1[:, None, :])
    p = p * scale[None, :, None] + jnp.concatenate(
        [offset[None, :, None], jnp.zeros((1, p.shape[1], 3), p.dtype)], axis=2)
    rmax = (bins - 1).astype(g0.dtype)
    points, w_end = _window(p, w, rmax, k, slots.active)
    length = jnp.where(done, 0.0, (t_b - t_a) * slots.speed)
    rgb, alpha = _composite(points, p, length, table, bins)
    seg = jnp.concatenate([rgb, alpha[:, None]], axis=1)
    acc = slots.acc + (1.0 - slots.acc[:, 3:]) * seg
    at_end = w_end >= 1.0
    step = jnp.where(gd > 0, 1, jnp.where(gd < 0, -1, 0)).astype(jnp.int32)
    stepped = cell + jnp.where((t_next == t_cell[:, None]) & at_end[:, None], step, 0)
    outside = jnp.any((stepped < 0) | (stepped > n - 2), axis=1)
    leaves = slots.active & at_end & ((t_cell >= slots.t_out) | outside)
    moves = slots.active & at_end & ~leaves
    new = slots._replace(
        cell=jnp.where(moves[:, None], stepped, cell), t_a=jnp.where(moves, t_b, t_a),
        w=jnp.where(at_end | done, 0.0, w_end), acc=acc,
        count=slots.count + slots.active.astype(jnp.int32), active=slots.active & ~leaves)
    return new, leaves


def _march(fields, scale, offset, table, dims, bins, rays, n_rays, cap_ray, cap, *, k, slots):
    """All rays of the queue `rays` `(M, 9)` (the first `n_rays` real), `slots` at a time: a
    slot whose ray finishes takes the next one from the queue in the same iteration, so no slot
    idles while rays wait. `fields` `(F, >= nx ny nz)` flat, `dims` `(3,)` and `bins` `(F,)`
    int32: shapes as data, so that volumes and TFs of other sizes (padded to the same powers of
    two) share one program. Returns `(M, 4)` and the number of rays unfinished (a ray taking
    more than `cap_ray` windows, or the loop reaching `cap` iterations)."""
    dt = rays.dtype
    m = rays.shape[0]
    empty = _Slots(jnp.zeros(slots, jnp.int32), jnp.zeros((slots, 3), dt),
                   jnp.ones((slots, 3), dt), jnp.zeros(slots, dt), jnp.zeros(slots, dt),
                   jnp.zeros((slots, 3), jnp.int32), jnp.zeros(slots, dt), jnp.zeros(slots, dt),
                   jnp.zeros((slots, 4), dt), jnp.zeros(slots, jnp.int32),
                   jnp.zeros(slots, bool))
    first, next_ray = _load(empty, jnp.ones(slots, bool), rays, n_rays, jnp.int32(0), dims)
    out = jnp.zeros((m + 1, 4), dt)  # the last row takes the writes of unfinished slots

    def cond(state):
        it, sl, _, _, _ = state
        return (it < cap) & jnp.any(sl.active)

    def body(state):
        it, sl, next_ray, out, failed = state
        sl, finished = _advance(sl, fields, scale, offset, table, dims, bins, k)
        over = sl.active & (sl.count >= cap_ray)
        out = out.at[jnp.where(finished, sl.ray, m)].set(sl.acc)
        failed = failed + jnp.sum(over, dtype=jnp.int32)
        sl = sl._replace(active=sl.active & ~over)
        sl, next_ray = _load(sl, ~sl.active, rays, n_rays, next_ray, dims)
        return it + 1, sl, next_ray, out, failed

    state = (jnp.int32(0), first, next_ray, out, jnp.int32(0))
    _, sl, next_ray, out, failed = jax.lax.while_loop(cond, body, state)
    left = failed + jnp.sum(sl.active, dtype=jnp.int32) + n_rays - next_ray
    return out[:m], left


_march_jit = jax.jit(_march, static_argnames=("k", "slots"))


def _padded(x, axis=0, least=256):
    """`x` padded with zeros along `axis` to a power of two, at least `least`."""
    n = x.shape[axis]
    pad = [(0, 0)] * x.ndim
    pad[axis] = (0, max(least, 1 << max(n - 1, 0).bit_length()) - n)
    return np.pad(x, pad)


def integrate_rays(fields, spacing, origin, tau, tau_c, domain, ray_origin, ray_direction,
                   t_enter, t_leave, *, window: int = WINDOW, chunk: int = CHUNK) -> jax.Array:
    """Exact premultiplied RGBA of rays through a trilinear grid and a piecewise-constant TF.

    Args:
        fields: `(F, nz, ny, nx)` float64, concrete (the loop's caps are computed from them on
            the host); voxel `(k, j, i)` at `origin + (i sx, j sy, k sz)`.
        spacing, origin: `(sx, sy, sz)`, `(x, y, z)`.
        tau: `(R_1, ..., R_F)` extinction per world length; tau_c: `(R_1, ..., R_F, 3)`
            premultiplied colour; over `domain` (F pairs `(lo, hi)`), values outside it take the
            edge bins.
        ray_origin, ray_direction: `(N, 3)` world rays `origin + t direction`.
        t_enter, t_leave: `(N,)` the part of each ray to integrate, inside the box of voxel
            centres (`t_enter >= t_leave`: the ray misses; it gives 0).
        window: crossings per field solved at once (>= 2); chunk: rays advanced together.
    Returns:
        `(N, 4)` float64 numpy, composited front to back from `t_enter`.
    Raises:
        RuntimeError if some ray is not finished after `iteration_cap` windows (a bound proven
        from the data; reaching it would be a bug, and the image is never silently cut short).
    """
    fields = np.asarray(fields, np.float64)
    tau = np.asarray(tau, np.float64)
    bins = tuple(int(r) for r in tau.shape)
    domain = tuple((float(lo), float(hi)) for lo, hi in domain)
    if fields.ndim != 4 or fields.shape[0] != len(bins) or len(domain) != len(bins):
        raise ValueError(f"fields {fields.shape}, tau {tau.shape} and domain {domain} disagree")
    edges = edges_per_cell(fields, domain, bins)
    k = window_size(window)
    shape = (fields.shape[3], fields.shape[2], fields.shape[1])  # (nx, ny, nz)
    cap_ray = iteration_cap(shape, edges, k)
    o = np.asarray(ray_origin, np.float64)
    d = np.asarray(ray_direction, np.float64)
    t_in, t_out = np.asarray(t_enter, np.float64), np.asarray(t_leave, np.float64)
    hit = np.flatnonzero(t_out > t_in)  # the queue: only the rays that meet the box
    sp = np.asarray(spacing, np.float64)
    rays = np.concatenate([(o[hit] - np.asarray(origin, np.float64)) / sp, d[hit] / sp,
                           t_in[hit, None], t_out[hit, None],
                           np.linalg.norm(d[hit], axis=1)[:, None]], axis=1)
    n = len(hit)
    rays = _padded(rays)  # the queue: small renders share one program
    slots = max(1, min(int(chunk), rays.shape[0]))
    cap = -(-n * cap_ray // slots) + cap_ray + 1
    scale = np.array([r / (hi - lo) for (lo, hi), r in zip(domain, bins, strict=True)])
    offset = -scale * np.array([lo for lo, _ in domain])
    flat = _padded(np.asarray(fields).reshape(len(bins), -1), axis=1, least=4096)
    table = _padded(np.concatenate([np.asarray(tau).reshape(-1, 1),
                                    np.asarray(tau_c, np.float64).reshape(-1, 3)], axis=1))
    with jax.enable_x64(True):
        arrays = [jnp.asarray(x) for x in (flat, scale, offset, table)]
        acc, left = _march_jit(*arrays, jnp.asarray(shape, jnp.int32), jnp.asarray(bins, jnp.int32),
                               jnp.asarray(rays), jnp.int32(n), jnp.int32(cap_ray),
                               jnp.int32(min(cap, 2**31 - 1)), k=k, slots=slots)
    if int(left):
        raise RuntimeError(f"{int(left)} rays unfinished after {cap_ray} windows each (a bug: "
                           "the cap is a bound from the data)")
    out = np.zeros((len(t_in), 4))
    out[hit] = np.asarray(acc)[:n]
    return out


__all__ = ["CHUNK", "NEWTON_ITERATIONS", "TOLERANCE", "WINDOW", "cubic_coefficients",
           "derivative_roots", "edges_per_cell", "evaluate", "integrate_rays", "iteration_cap",
           "slope", "solve_crossings", "sort_columns", "window_size"]
