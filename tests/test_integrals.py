"""Integral tables and box integrals against brute-force sums over the bins they cover."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxvr import (
    Grid,
    TFTable,
    box_integral,
    box_mean,
    integral_table,
    prefix_sum,
    summed_area_table,
)

from .helpers import assert_close

SHAPES = [(7,), (5, 6), (3, 4, 5)]


def random_table(shape, seed=0, dtype=jnp.float64):
    rng = np.random.default_rng(seed)
    tau = rng.uniform(0, 3, shape)
    col = rng.uniform(0, 1, (*shape, 3))
    dom = tuple((float(-1 + i), float(2 + 2 * i)) for i in range(len(shape)))
    return TFTable(jnp.asarray(tau, dtype), jnp.asarray(tau[..., None] * col, dtype), dom), tau, col


def brute_force_box(tau, col, dom, lo, hi):
    """Integral in bin units of (tau, tau c) over [lo, hi] clipped to the domain, by looping over
    every bin and multiplying overlaps."""
    shape = tau.shape
    u = [(np.clip(lo[f], *dom[f]) - dom[f][0]) / (dom[f][1] - dom[f][0]) * shape[f]
         for f in range(len(shape))]
    v = [(np.clip(hi[f], *dom[f]) - dom[f][0]) / (dom[f][1] - dom[f][0]) * shape[f]
         for f in range(len(shape))]
    out = np.zeros(4)
    for idx in itertools.product(*[range(r) for r in shape]):
        w = 1.0
        for f, i in enumerate(idx):
            w *= max(0.0, min(v[f], i + 1) - max(u[f], i))
        out += w * np.concatenate([[tau[idx]], tau[idx] * col[idx]])
    return out


def brute_force_mean(tau, col, dom, lo, hi):
    """Mean over [lo, hi] of the TF extended by its boundary bins, by dense midpoint sampling
    (exact for a piecewise-constant TF up to the sampling resolution)."""
    n = 4000 if len(lo) == 1 else (400 if len(lo) == 2 else 60)
    axes = []
    for f in range(len(lo)):
        if hi[f] == lo[f]:
            axes.append(np.array([lo[f]]))
        else:
            axes.append(lo[f] + (np.arange(n) + 0.5) / n * (hi[f] - lo[f]))
    grids = np.meshgrid(*axes, indexing="ij")
    idx = tuple(np.clip(np.floor((g - dom[f][0]) / (dom[f][1] - dom[f][0]) * tau.shape[f]), 0,
                        tau.shape[f] - 1).astype(int) for f, g in enumerate(grids))
    t = tau[idx]
    return np.concatenate([[t.mean()], (t[..., None] * col[idx]).reshape(-1, 3).mean(0)])


def test_prefix_sum_matches_cumsum():
    x = jnp.asarray(np.random.default_rng(1).normal(size=(9, 4)))
    assert_close(prefix_sum(x, 0), np.pad(np.cumsum(np.asarray(x), 0), ((1, 0), (0, 0))),
                 atol=1e-12)


@pytest.mark.parametrize("shape", SHAPES)
def test_summed_area_table_matches_float64_cumsum(shape):
    t, tau, col = random_table(shape)
    vals = np.concatenate([tau[..., None], tau[..., None] * col], -1)
    ref = vals
    for a in range(len(shape)):
        ref = np.cumsum(ref, a)
    ref = np.pad(ref, [(1, 0)] * len(shape) + [(0, 0)])
    sat = summed_area_table(jnp.asarray(vals))
    assert sat.shape == tuple(r + 1 for r in shape) + (4,)
    assert_close(sat, ref, atol=1e-12)
    assert_close(integral_table(t).sat, ref, atol=1e-12)


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("lookup", ["linear", "nearest"])
def test_box_integral_matches_brute_force(shape, lookup):
    t, tau, col = random_table(shape, seed=2)
    table = integral_table(t)
    rng = np.random.default_rng(3)
    f = len(shape)
    dom = t.domain
    lo_dom = np.array([d[0] for d in dom])
    hi_dom = np.array([d[1] for d in dom])
    a = rng.uniform(lo_dom - 0.3, hi_dom + 0.3, (40, f))
    b = rng.uniform(lo_dom - 0.3, hi_dom + 0.3, (40, f))
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    if lookup == "nearest":
        # Nearest lookups read the table at the nearest corner: the brute force integrates the
        # box with its corners rounded to the bin grid.
        r = np.array(shape)
        snap = lambda s: lo_dom + np.round(np.clip((s - lo_dom) / (hi_dom - lo_dom), 0, 1) * r) \
            / r * (hi_dom - lo_dom)  # noqa: E731
        lo_ref, hi_ref = snap(lo), snap(hi)
    else:
        lo_ref, hi_ref = lo, hi
    got = np.asarray(box_integral(table, jnp.asarray(lo), jnp.asarray(hi), lookup=lookup))
    for i in range(len(lo)):
        assert_close(got[i], brute_force_box(tau, col, dom, lo_ref[i], hi_ref[i]), atol=1e-10,
                     what=f"box {i}")


@pytest.mark.parametrize("shape", SHAPES)
def test_box_mean_linear_matches_brute_force(shape):
    t, tau, col = random_table(shape, seed=4)
    rng = np.random.default_rng(5)
    f = len(shape)
    lo_dom = np.array([d[0] for d in t.domain])
    hi_dom = np.array([d[1] for d in t.domain])
    a = rng.uniform(lo_dom - 0.5, hi_dom + 0.5, (12, f))
    b = a + rng.uniform(0, 1.5, (12, f)) * (hi_dom - lo_dom) / 2
    b[0] = a[0]  # a degenerate (point) box
    b[1, 0] = a[1, 0]  # zero width on one axis
    got = np.asarray(box_mean(t, jnp.asarray(a), jnp.asarray(b)))
    n = 4000 if f == 1 else (400 if f == 2 else 60)
    for i in range(len(a)):
        ref = brute_force_mean(tau, col, t.domain, a[i], b[i])
        # midpoint sampling misplaces each bin boundary by at most half a sample
        tol = 1e-12 if np.all(a[i] == b[i]) else 3.0 * f / n * 3.0
        assert_close(got[i], ref, atol=tol, what=f"box {i}")


def test_box_mean_of_zero_width_box_is_point_value():
    t, tau, col = random_table((6, 5), seed=6)
    s = jnp.asarray([[0.3, 1.1], [1.7, 3.9], [-5.0, 9.0]])
    got = np.asarray(box_mean(t, s, s))
    for i, p in enumerate(np.asarray(s)):
        idx = tuple(int(np.clip(np.floor((p[f] - d[0]) / (d[1] - d[0]) * r), 0, r - 1))
                    for f, (d, r) in enumerate(zip(t.domain, tau.shape, strict=True)))
        assert_close(got[i], np.concatenate([[tau[idx]], tau[idx] * col[idx]]), atol=1e-15)


def test_box_mean_is_order_independent():
    t, _, _ = random_table((5, 6), seed=7)
    a = jnp.asarray([[0.1, 3.0]])
    b = jnp.asarray([[1.4, 0.5]])
    assert_close(box_mean(t, a, b), box_mean(t, jnp.minimum(a, b), jnp.maximum(a, b)), atol=0)


def test_nearest_min_texel_keeps_one_texel():
    """Paper §4.1: with nearest lookups the box is widened to one texel; without, a sub-texel
    box averages to 0 (both ends round to one corner) or to twice the value."""
    tau = np.array([1.0, 2.0, 4.0, 8.0])
    t = TFTable(jnp.asarray(tau), jnp.asarray(tau[:, None] * np.full((4, 3), 0.5)), ((0.0, 4.0),))
    lo = jnp.asarray([[1.2], [1.45]])
    hi = jnp.asarray([[1.3], [1.55]])
    widened = np.asarray(box_mean(t, lo, hi, lookup="nearest"))[:, 0]
    raw = np.asarray(box_mean(t, lo, hi, lookup="nearest", min_texel=False))[:, 0]
    assert_close(widened, [2.0, 2.0], atol=1e-12)  # the texel [1, 2)
    assert_close(raw, [0.0, 2.0 / 0.1], atol=1e-9)  # 0, or one texel over a 0.1 width


def test_float32_table_precision_1024():
    """Box integrals of a float32 1024^2 table with tau <= 1e3 are within 1e-5 of float64,
    relative to the table total (see experiments/sat_precision.py for the figures)."""
    import experiments.sat_precision as sp

    m = sp.measure(r=1024, n_boxes=5000)
    assert m["pairwise_box_rel_total"] <= 1e-5
    assert m["thin_mean_box_mean_rel"] <= 1e-6
    # the naive running sum is measured and reported, not asserted: it is within 1e-5 here too
    assert m["naive_box_rel_total"] > 0


def test_grid_table_through_integral_table_under_jit():
    g = Grid.constant((4, 3), domain=[(0, 1), (0, 2)], tau=2.0, color=(0.5, 0.5, 0.5),
                      parameterization="bounded", dtype=jnp.float64)
    f = jax.jit(lambda g, lo, hi: box_mean(g, lo, hi))
    m = f(g, jnp.asarray([[0.1, 0.1]]), jnp.asarray([[0.9, 1.9]]))
    assert_close(m, [[2.0, 1.0, 1.0, 1.0]], atol=1e-12)


def test_bad_points_shape_raises():
    g = Grid.constant((4, 3), domain=[(0, 1), (0, 2)])
    with pytest.raises(ValueError, match="s_lo must have the 2 TF fields"):
        box_mean(g, jnp.zeros((5, 3), jnp.float32), jnp.zeros((5, 3), jnp.float32))
    with pytest.raises(ValueError, match="lookup must be one of"):
        box_mean(g, jnp.zeros((5, 2), jnp.float32), jnp.zeros((5, 2), jnp.float32), lookup="cubic")


@pytest.mark.parametrize("shape", [(7, 4), (5, 3, 4)])
def test_gather_planes_derivatives_match_plain_indexing(shape):
    """`gather_planes` (scalar reads forward, row reads in its derivative rule) has the value,
    forward-mode and reverse-mode derivatives of plain per-channel indexing, repeated indices
    (scatter-adds that collide) included."""
    from jaxvr import integrals

    rng = np.random.default_rng(3)
    arr = jnp.asarray(rng.normal(size=shape), jnp.float64)
    idx = [jnp.asarray(rng.integers(0, r, size=(6, 5)), jnp.int32) for r in shape[:-1]]
    idx[0] = idx[0].at[0].set(idx[0][1])  # collisions
    if len(idx) > 1:
        idx[1] = idx[1].at[0].set(idx[1][1])
    w = jnp.asarray(rng.normal(size=(shape[-1], 6, 5)), jnp.float64)

    def f(g):
        return lambda a: sum(jnp.sum(wc * p) for wc, p in zip(w, g(a, idx), strict=True))

    def plain(a, ix):
        return tuple(a[..., c][tuple(ix)] for c in range(a.shape[-1]))

    ours, ref = f(integrals.gather_planes), f(plain)
    v = jnp.asarray(rng.normal(size=shape), jnp.float64)
    assert_close(ours(arr), ref(arr), rtol=1e-14)
    assert_close(jax.jvp(ours, (arr,), (v,))[1], jax.jvp(ref, (arr,), (v,))[1], rtol=1e-13)
    assert_close(jax.grad(ours)(arr), jax.grad(ref)(arr), rtol=1e-13, atol=1e-14)
    assert_close(jax.jacfwd(jax.grad(ours))(arr), jax.jacfwd(jax.grad(ref))(arr), atol=1e-14)
