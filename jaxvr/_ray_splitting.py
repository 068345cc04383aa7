"""Exact float64 integration of rays through a trilinear grid and a piecewise-constant TF by
analytic ray splitting (the reference renderer's integrator).

The method is Weiss & Westermann, "Analytic Ray Splitting for Controlled Precision DVR" (EuroVis
2021, §3-4): a ray is walked cell by cell through the grid (a cell is the box between 2 x 2 x 2
neighbouring voxel centres; a 3-D DDA, Amanatides & Woo). Inside a cell the trilinear field along
the ray is a cubic polynomial in the ray parameter (their Eq. 2-3). The TF is constant inside each
bin, so the ray is cut wherever some field crosses an interior bin edge: the cubic is split into
monotone pieces at the real roots of its derivative (a quadratic, in closed form), and each edge a
monotone piece passes is crossed exactly once there, found by a bracketed, safeguarded Newton
solve to ~1e-14 in the cell's parameter. Between consecutive cuts every field stays inside one bin,
so the emission-absorption integral (DESIGN §2.1, Eq. 1-2) of each piece is a closed form:
`alpha = 1 - exp(-tau l)` and colour `tau c l (1 - e^-x) / x` with `x = tau l`, composited front to
back. No step size: the result is exact up to float64 rounding.

Vectorised: rays in chunks (`lax.map`), each chunk advanced together by a `lax.while_loop` whose
iterations are *windows*: a window is the part of the current cell from the current position to
the first of (the cell's exit, the next extremum of any field, the `K`-th next bin-edge crossing of
any field), so it holds at most `K` crossings per field and its work has a fixed shape, while a
cell with many crossings simply takes several windows. The loop's cap is computed on the host from
the data (`iteration_cap`); a ray still unfinished at the cap is an error, never a silent cut.

This module is independent of the renderer (`jaxvr.render`) that the reference judges: it imports
no renderer module, only jax and numpy.
"""


import jax
import jax.numpy as jnp
import numpy as np

WINDOW = 8  # bin-edge crossings per field solved at once (the window's K)
CHUNK = 8192  # rays advanced together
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


def window_size(bins: tuple[int, ...], window: int = WINDOW) -> int:
    """The crossings per field solved in one window: `window` (>= 2, so that each window that
    ends at a crossing moves past at least one new edge), or fewer where no field has as many
    interior edges (`R_f - 1`)."""
    if window < 2:
        raise ValueError(f"window must be >= 2, got {window}")
    return max(1, min(window, max(bins) - 1))


def iteration_cap(shape, edges: tuple[int, ...], k: int) -> int:
    """An upper bound on the windows any ray takes: the cells it can visit (`nx + ny + nz`) times
    the windows of one cell: the last one, 2 per field at derivative roots, and per field one
    each time `k` crossings are solved (a cubic crosses each of the `edges[f]` edges of a cell at
    most 3 times, and each such window moves past at least `k - 1` of them)."""
    per_cell = 1 + 2 * len(edges) + sum(3 * e // max(k - 1, 1) + 1 for e in edges)
    return int(sum(shape)) * per_cell


# --------------------------------------------------------------------------------------------
# The traversal


def _window(p, w, rmax, k):
    """One window of one cell: `p` `(B, F, 4)` the cell's cubics in bin units, `w` `(B,)` the
    current position, `rmax` `(F,)` the largest interior edge per field (`R_f - 1`). Returns the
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
    valid = between & (ua != ub)[..., None] & (edge >= 1.0) & (edge <= rmax[None, :, None])
    shape = edge[..., :k].shape
    cut = solve_crossings(
        jnp.broadcast_to(p[:, :, None, :], (*shape, 4)), edge[..., :k],
        jnp.broadcast_to(w[:, None, None], shape), jnp.broadcast_to(w_piece[:, None, None], shape),
        jnp.broadcast_to(rising[..., None], shape), valid[..., :k])
    cut = jnp.where(valid[..., :k], cut, 1.0)
    # a field with more than k crossings ahead ends the window at its k-th
    more = valid[..., k]
    w_end = jnp.minimum(w_piece, jnp.min(jnp.where(more, cut[..., k - 1], 1.0), axis=1))
    cuts = jnp.minimum(cut.reshape(cut.shape[0], -1), w_end[:, None])
    points = jnp.sort(jnp.concatenate([w[:, None], cuts, w_end[:, None]], axis=1), axis=1)
    return points, w_end


def _composite(points, p, length, tau, tau_c, bins):
    """Premultiplied `(rgb (B, 3), alpha (B,))` of the pieces between the sorted `points`
    `(B, P + 1)` of a window; `length` `(B,)` the world length of the whole cell's segment;
    `tau` `(prod R,)`, `tau_c` `(prod R, 3)` flat bins, C order, of shape `bins` (static)."""
    dw = points[:, 1:] - points[:, :-1]  # (B, P)
    mid = 0.5 * (points[:, 1:] + points[:, :-1])
    u = evaluate(p[:, None, :, :], jnp.broadcast_to(mid[:, :, None], (*mid.shape, p.shape[1])))
    index = jnp.zeros(mid.shape, jnp.int32)
    for f, r in enumerate(bins):
        index = index * r + jnp.clip(jnp.floor(u[..., f]), 0, r - 1).astype(jnp.int32)
    piece_len = length[:, None] * dw
    depth = tau[index] * piece_len
    # emission of a piece: tau c l (1 - e^-x) / x, x -> 0: tau c l
    grow = jnp.where(depth > 0, -jnp.expm1(-depth) / jnp.where(depth > 0, depth, 1.0), 1.0)
    before = jnp.cumsum(depth, axis=1) - depth
    rgb = jnp.sum(tau_c[index] * (piece_len * grow * jnp.exp(-before))[..., None], axis=1)
    return rgb, -jnp.expm1(-jnp.sum(depth, axis=1))


def _chunk(fields, scale, offset, tau, tau_c, rays, cap, *, shape, bins, k):
    """The rays of one chunk: `rays` `(B, 9)` = grid-space origin `(3)`, grid-space direction
    `(3)`, `t_enter`, `t_leave`, world length per unit t. Returns `(B, 4)` and the number of rays
    left unfinished at the cap."""
    g0, gd, speed = rays[:, 0:3], rays[:, 3:6], rays[:, 8]
    hit = rays[:, 7] > rays[:, 6]  # a miss may have infinite ends: integrate [0, 0] instead
    t_in, t_out = jnp.where(hit, rays[:, 6], 0.0), jnp.where(hit, rays[:, 7], 0.0)
    n = jnp.asarray(shape, jnp.int32)  # (nx, ny, nz)
    rmax_f = jnp.asarray([r - 1 for r in bins], g0.dtype)
    g_in = g0 + t_in[:, None] * gd
    start = jnp.where(gd < 0, jnp.ceil(g_in) - 1.0, jnp.floor(g_in))
    cell = jnp.clip(start.astype(jnp.int32), 0, n[None, :] - 2)
    offsets = jnp.asarray([dz * shape[0] * shape[1] + dy * shape[0] + dx
                           for dz in (0, 1) for dy in (0, 1) for dx in (0, 1)], jnp.int32)
    step = jnp.where(gd > 0, 1, jnp.where(gd < 0, -1, 0)).astype(jnp.int32)
    moving = gd != 0
    inv = 1.0 / jnp.where(moving, gd, 1.0)

    def cond(state):
        it, _, _, _, _, done = state
        return (it < cap) & ~jnp.all(done)

    def body(state):
        it, cell, t_a, w, acc, done = state
        bound = (cell + (gd > 0).astype(jnp.int32)).astype(g0.dtype)
        t_next = jnp.where(moving, (bound - g0) * inv, jnp.inf)
        t_cell = jnp.min(t_next, axis=1)
        t_b = jnp.maximum(jnp.minimum(t_cell, t_out), t_a)
        corner0 = cell.astype(g0.dtype)
        x0 = g0 + t_a[:, None] * gd - corner0
        x1 = g0 + t_b[:, None] * gd - corner0
        flat = (cell[:, 2] * shape[1] + cell[:, 1]) * shape[0] + cell[:, 0]
        corners = jnp.moveaxis(fields[:, flat[:, None] + offsets[None, :]], 0, 1)  # (B, F, 8)
        p = cubic_coefficients(corners, x0[:, None, :], x1[:, None, :])
        p = p * scale[None, :, None] + jnp.concatenate(
            [offset[None, :, None], jnp.zeros((1, p.shape[1], 3), p.dtype)], axis=2)
        points, w_end = _window(p, w, rmax_f, k)
        length = jnp.where(done, 0.0, (t_b - t_a) * speed)
        rgb, alpha = _composite(points, p, length, tau, tau_c, bins)
        seg = jnp.concatenate([rgb, alpha[:, None]], axis=1)
        acc = acc + (1.0 - acc[:, 3:]) * seg
        at_end = w_end >= 1.0
        stepped = cell + jnp.where((t_next == t_cell[:, None]) & at_end[:, None], step, 0)
        outside = jnp.any((stepped < 0) | (stepped > n[None, :] - 2), axis=1)
        leaves = at_end & ((t_cell >= t_out) | outside)
        cell = jnp.where((at_end & ~leaves & ~done)[:, None], stepped, cell)
        t_a = jnp.where(at_end & ~done, t_b, t_a)
        w = jnp.where(at_end | done, 0.0, w_end)
        return it + 1, cell, t_a, w, acc, done | leaves

    dt = g0.dtype
    state = (jnp.int32(0), cell, t_in, jnp.zeros_like(t_in), jnp.zeros((g0.shape[0], 4), dt),
             ~hit)
    _, _, _, _, acc, done = jax.lax.while_loop(cond, body, state)
    return acc, jnp.sum(~done)


def _integrate(fields, scale, offset, tau, tau_c, rays, cap, *, shape, bins, k):
    """`rays` `(n_chunks, chunk, 9)` -> `(n_chunks * chunk, 4)`, rays left unfinished."""

    def one(r):
        return _chunk(fields, scale, offset, tau, tau_c, r, cap, shape=shape, bins=bins, k=k)

    acc, left = jax.lax.map(one, rays)
    return acc.reshape(-1, 4), jnp.sum(left)


_integrate_jit = jax.jit(_integrate, static_argnames=("shape", "bins", "k"))


def integrate_rays(fields, spacing, origin, tau, tau_c, domain, ray_origin, ray_direction,
                   t_enter, t_leave, *, window: int = WINDOW, chunk: int = CHUNK) -> jax.Array:
    """Exact premultiplied RGBA of rays through a trilinear grid and a piecewise-constant TF.

    Args:
        fields: `(F, nz, ny, nx)` float64, concrete (the window size and loop cap are computed
            from them on the host); voxel `(k, j, i)` at `origin + (i sx, j sy, k sz)`.
        spacing, origin: `(sx, sy, sz)`, `(x, y, z)`.
        tau: `(R_1, ..., R_F)` extinction per world length; tau_c: `(R_1, ..., R_F, 3)`
            premultiplied colour; over `domain` (F pairs `(lo, hi)`), values outside it take the
            edge bins.
        ray_origin, ray_direction: `(N, 3)` world rays `origin + t direction`.
        t_enter, t_leave: `(N,)` the part of each ray to integrate, inside the box of voxel
            centres (`t_enter >= t_leave`: the ray misses; it gives 0).
        window: crossings per field solved at once; chunk: rays advanced together.
    Returns:
        `(N, 4)` float64, composited front to back from `t_enter`.
    Raises:
        RuntimeError if some ray is not finished after `iteration_cap` windows (a bound proven
        from the data; reaching it would be a bug, and the image is never silently cut short).
    """
    fields = jnp.asarray(fields, jnp.float64)
    tau = jnp.asarray(tau, jnp.float64)
    bins = tuple(int(r) for r in tau.shape)
    domain = tuple((float(lo), float(hi)) for lo, hi in domain)
    if fields.ndim != 4 or fields.shape[0] != len(bins) or len(domain) != len(bins):
        raise ValueError(f"fields {fields.shape}, tau {tau.shape} and domain {domain} disagree")
    edges = edges_per_cell(np.asarray(fields), domain, bins)
    k = window_size(bins, window)
    shape = (fields.shape[3], fields.shape[2], fields.shape[1])  # (nx, ny, nz)
    cap = iteration_cap(shape, edges, k)
    sp = jnp.asarray(spacing, jnp.float64)
    o = jnp.asarray(ray_origin, jnp.float64)
    d = jnp.asarray(ray_direction, jnp.float64)
    rays = jnp.concatenate([
        (o - jnp.asarray(origin, jnp.float64)[None, :]) / sp[None, :], d / sp[None, :],
        jnp.asarray(t_enter, jnp.float64)[:, None], jnp.asarray(t_leave, jnp.float64)[:, None],
        jnp.sqrt(jnp.sum(d * d, axis=1))[:, None]], axis=1)
    scale = jnp.asarray([r / (hi - lo) for (lo, hi), r in zip(domain, bins, strict=True)])
    offset = -scale * jnp.asarray([lo for lo, _ in domain])
    # chunks of a power of two from 128 rays up (small renders share one program), padded
    # with rays that miss (t_enter > t_leave)
    n = rays.shape[0]
    chunk = max(1, min(int(chunk), max(128, 1 << (n - 1).bit_length())))
    n_chunks = -(-n // chunk)
    filler = jnp.zeros((n_chunks * chunk - n, rays.shape[1]), rays.dtype).at[:, 6].set(1.0)
    batched = jnp.concatenate([rays, filler], axis=0).reshape(n_chunks, chunk, rays.shape[1])
    acc, left = _integrate_jit(fields.reshape(fields.shape[0], -1), scale, offset,
                               tau.reshape(-1), jnp.asarray(tau_c, jnp.float64).reshape(-1, 3),
                               batched, jnp.int32(cap), shape=shape, bins=bins, k=k)
    if int(left):
        raise RuntimeError(f"{int(left)} rays unfinished after {cap} windows (a bug: the cap "
                           "is a bound from the data)")
    return acc[:n]


__all__ = ["CHUNK", "NEWTON_ITERATIONS", "TOLERANCE", "WINDOW", "cubic_coefficients",
           "derivative_roots", "edges_per_cell", "evaluate", "integrate_rays", "iteration_cap",
           "slope", "solve_crossings", "window_size"]
