"""Pre-integration formulas against an independent float64 quadrature and closed forms."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxvr
from jaxvr import Grid, Surfaceness, TFTable, preintegrate, preintegrate_box

from .helpers import assert_close

# --------------------------------------------------------------------------------------------
# An independent reference: numerical quadrature of paper Eq. 1-2 in numpy.
# The segment is cut into N uniform sub-steps; a sub-step whose two ends fall in different bins
# is bisected (on the bin-index function, evaluated pointwise) until every piece lies in one bin.
# On each piece, emission and attenuation are integrated by 8-point Gauss-Legendre quadrature.
# Nothing here shares code with jaxvr's closed form.
# --------------------------------------------------------------------------------------------

GL_X, GL_W = np.polynomial.legendre.leggauss(8)


def _bin_index(tau_shape, domain, s):
    return tuple(
        int(np.clip(np.floor((s[f] - lo) / (hi - lo) * r), 0, r - 1))
        for f, ((lo, hi), r) in enumerate(zip(domain, tau_shape, strict=True))
    )


def quadrature_segment(tau, tau_c, domain, sf, sb, d, n_sub=10_000):
    sf, sb = np.asarray(sf, float), np.asarray(sb, float)

    def point(w):
        return sf + w * (sb - sf)

    pieces = []

    def split(w0, w1, depth=0):
        i0, i1 = _bin_index(tau.shape, domain, point(w0)), _bin_index(tau.shape, domain, point(w1))
        if i0 == i1 or depth > 60:
            pieces.append((w0, w1, i0))
            return
        wm = 0.5 * (w0 + w1)
        split(w0, wm, depth + 1)
        split(wm, w1, depth + 1)

    edges = np.linspace(0.0, 1.0, n_sub + 1)
    idx = [_bin_index(tau.shape, domain, point(w)) for w in edges]
    for k in range(n_sub):
        if idx[k] == idx[k + 1]:
            if pieces and pieces[-1][2] == idx[k] and pieces[-1][1] == edges[k]:
                pieces[-1] = (pieces[-1][0], edges[k + 1], idx[k])
            else:
                pieces.append((edges[k], edges[k + 1], idx[k]))
        else:
            split(edges[k], edges[k + 1])
    depth = 0.0
    colour = np.zeros(3)
    for w0, w1, i in pieces:
        t, tc = tau[i], tau_c[i]
        h = w1 - w0
        # emission over the piece: int_w0^w1 tc * exp(-(depth + d t (w - w0))) d dw
        wq = w0 + 0.5 * h * (GL_X + 1)
        integrand = np.exp(-(depth + d * t * (wq - w0)))
        colour += tc * d * 0.5 * h * np.sum(GL_W * integrand)
        depth += d * t * h
    return colour, 1.0 - np.exp(-depth)


def random_tf(shape, seed, zero_fraction=0.3):
    rng = np.random.default_rng(seed)
    tau = rng.uniform(0, 4, shape) * (rng.uniform(size=shape) > zero_fraction)
    col = rng.uniform(0, 1, (*shape, 3))
    dom = tuple((-0.5 * (f + 1), 1.0 + f) for f in range(len(shape)))
    return tau, tau[..., None] * col, dom


@pytest.mark.parametrize("shape", [(9,), (6, 5), (4, 3, 5)])
def test_exact_matches_independent_quadrature(shape):
    tau, tau_c, dom = random_tf(shape, seed=len(shape))
    table = TFTable(jnp.asarray(tau), jnp.asarray(tau_c), dom)
    rng = np.random.default_rng(10 + len(shape))
    n = 12
    lo = np.array([d[0] for d in dom])
    hi = np.array([d[1] for d in dom])
    sf = rng.uniform(lo - 0.2, hi + 0.2, (n, len(shape)))
    sb = rng.uniform(lo - 0.2, hi + 0.2, (n, len(shape)))
    sb[0] = sf[0]  # degenerate segment
    d = rng.uniform(0.05, 3.0, n)
    rgb, alpha = preintegrate(table, jnp.asarray(sf), jnp.asarray(sb), jnp.asarray(d),
                              formula="exact")
    for k in range(n):
        c_ref, a_ref = quadrature_segment(tau, tau_c, dom, sf[k], sb[k], d[k])
        assert_close(rgb[k], c_ref, atol=1e-9, what=f"colour of segment {k}")
        assert_close(alpha[k], a_ref, atol=1e-9, what=f"alpha of segment {k}")


@pytest.mark.parametrize("formula", ["kraus", "exact"])
@pytest.mark.parametrize("shape", [(5,), (4, 6), (3, 2, 4)])
def test_constant_tf_closed_form(formula, shape):
    tau, c = 1.7, np.array([0.2, 0.6, 0.9])
    g = Grid.constant(shape, domain=[(0, 1)] * len(shape), tau=tau, color=c,
                      parameterization="bounded", dtype=jnp.float64)
    rng = np.random.default_rng(0)
    sf = jnp.asarray(rng.uniform(0, 1, (20, len(shape))))
    sb = jnp.asarray(rng.uniform(0, 1, (20, len(shape))))
    d = jnp.asarray(rng.uniform(0, 5, 20))
    rgb, alpha = preintegrate(g, sf, sb, d, formula=formula)
    a_ref = 1 - np.exp(-np.asarray(d) * tau)
    assert_close(alpha, a_ref, rtol=1e-13, atol=1e-15)
    # kraus: alpha * tau c / (tau + eps*tau): exact up to the relative eps of 1e-10
    assert_close(rgb, a_ref[:, None] * c[None], rtol=1e-9, atol=1e-15)


def test_kraus_alpha_identical_to_exact_in_1d():
    tau, tau_c, dom = random_tf((16,), seed=3)
    table = jaxvr.integral_table(TFTable(jnp.asarray(tau), jnp.asarray(tau_c), dom))
    rng = np.random.default_rng(4)
    sf = jnp.asarray(rng.uniform(-0.6, 1.1, (200, 1)))
    sb = jnp.asarray(rng.uniform(-0.6, 1.1, (200, 1)))
    d = jnp.asarray(rng.uniform(0, 4, 200))
    _, a_k = preintegrate(table, sf, sb, d, formula="kraus")
    _, a_e = preintegrate(table, sf, sb, d, formula="exact")
    _, a_g = preintegrate(table, sf, sb, d, formula="engel")
    assert_close(a_k, a_e, atol=1e-14)
    assert_close(a_g, a_e, atol=1e-14)


def _kraus_vs_exact_colour_error(ds):
    """Max abs colour error of kraus and engel vs exact over random 1-D segments, per d."""
    tau, tau_c, dom = random_tf((16,), seed=5, zero_fraction=0.0)
    table = jaxvr.integral_table(TFTable(jnp.asarray(tau), jnp.asarray(tau_c), dom))
    rng = np.random.default_rng(6)
    sf = jnp.asarray(rng.uniform(-0.5, 1.0, (300, 1)))
    sb = jnp.asarray(rng.uniform(-0.5, 1.0, (300, 1)))
    out = {"kraus": [], "engel": []}
    for d in ds:
        ex, _ = preintegrate(table, sf, sb, d, formula="exact")
        for f in out:
            c, _ = preintegrate(table, sf, sb, d, formula=f)
            out[f].append(float(jnp.max(jnp.abs(c - ex))))
    return {f: np.array(v) for f, v in out.items()}


def test_kraus_colour_converges_as_d_goes_to_zero():
    """Absolute colour error vs exact is second order in d (relative error first order): the
    colour itself is O(d) and self-attenuation inside a segment is an O(d^2) effect."""
    ds = np.array([0.1, 0.05, 0.025, 0.0125])
    err = _kraus_vs_exact_colour_error(ds)
    order = np.polyfit(np.log(ds), np.log(err["kraus"]), 1)[0]
    order_engel = np.polyfit(np.log(ds), np.log(err["engel"]), 1)[0]
    assert 1.8 < order < 2.2, order
    assert 1.8 < order_engel < 2.2, order_engel


def test_kraus_converges_to_averaged_colour_as_d_grows():
    tau, tau_c, dom = random_tf((16,), seed=7, zero_fraction=0.0)
    table = jaxvr.integral_table(TFTable(jnp.asarray(tau), jnp.asarray(tau_c), dom))
    sf, sb = jnp.asarray([[0.05]]), jnp.asarray([[0.8]])
    mean = jaxvr.box_mean(table, sf, sb)
    avg = mean[0, 1:] / mean[0, 0]
    for d, tol in [(1e2, 1e-9), (1e4, 1e-9)]:
        c, a = preintegrate(table, sf, sb, d, formula="kraus")
        assert_close(a, [1.0], atol=1e-12)
        assert_close(c[0], avg, rtol=tol)
        assert float(jnp.max(c)) <= 1.0
    # exact instead converges to the colour of the front bin (it occludes the rest)
    c_exact, _ = preintegrate(table, sf, sb, 1e4, formula="exact")
    i = int(0.05 / 1.0 * 16 + 0.5 * 16 / 1.5) * 0  # front value's bin, computed below
    i = int(np.floor((0.05 - dom[0][0]) / (dom[0][1] - dom[0][0]) * 16))
    assert_close(c_exact[0], tau_c[i] / tau[i], rtol=1e-6)


def test_engel_colour_exceeds_one_for_large_d():
    """The reason for Eq. 8: without self-attenuation the colour grows with d."""
    g = Grid.constant((8,), domain=[(0, 1)], tau=1.0, color=(0.5, 0.5, 0.5),
                      parameterization="bounded", dtype=jnp.float64)
    s = jnp.asarray([[0.5]])
    c_e, _ = preintegrate(g, s, s, 10.0, formula="engel")
    c_k, _ = preintegrate(g, s, s, 10.0, formula="kraus")
    assert float(c_e.max()) > 1.0
    assert_close(c_e[0], [5.0, 5.0, 5.0], rtol=1e-12)
    assert float(c_k.max()) <= 0.5


def test_box_version_equals_segment_version_for_min_max_box():
    tau, tau_c, dom = random_tf((5, 6), seed=8)
    table = TFTable(jnp.asarray(tau), jnp.asarray(tau_c), dom)
    rng = np.random.default_rng(9)
    a = jnp.asarray(rng.uniform(-1, 2, (30, 2)))
    b = jnp.asarray(rng.uniform(-1, 2, (30, 2)))
    for formula in ("kraus", "engel"):
        c1, a1 = preintegrate(table, a, b, 0.7, formula=formula)
        c2, a2 = preintegrate_box(table, jnp.minimum(a, b), jnp.maximum(a, b), 0.7,
                                  formula=formula)
        assert_close(c1, c2, atol=0)
        assert_close(a1, a2, atol=0)


def test_box_pre_integration_catches_thin_peak_that_the_line_misses():
    """Eq. 11-12's point: a 2-D peak inside the box but off the front-to-back line is seen by
    the box, not by the exact line integral."""
    tau = np.zeros((8, 8))
    tau[6, 1] = 50.0
    tau_c = tau[..., None] * np.array([0.0, 0.0, 1.0])
    table = TFTable(jnp.asarray(tau), jnp.asarray(tau_c), ((0, 1), (0, 1)))
    sf, sb = jnp.asarray([[0.05, 0.05]]), jnp.asarray([[0.95, 0.95]])
    _, a_line = preintegrate(table, sf, sb, 1.0, formula="exact")
    _, a_box = preintegrate(table, sf, sb, 1.0, formula="kraus")
    assert float(a_line[0]) == 0.0
    assert float(a_box[0]) > 0.5


def test_surfaceness_scales_optical_depth():
    """Eq. 10: exponent times (1 - chi (1 - |grad s| / g0)); chi = 0 leaves alpha unchanged,
    chi = 1 scales the extinction by |grad s| / g0 (Eq. 9)."""
    g = Grid.constant((8,), domain=[(0, 1)], tau=2.0, color=(1.0, 0.0, 0.0),
                      parameterization="bounded", dtype=jnp.float64)
    chi = np.zeros(4)
    chi[2:] = 1.0  # surfaces for s >= 0.5
    surf = Surfaceness(jnp.asarray(chi), domain=[(0, 1)], g0=2.0)
    sf = jnp.asarray([[0.1], [0.6], [0.6]])
    sb = jnp.asarray([[0.2], [0.8], [0.8]])
    grad = jnp.asarray([[5.0], [1.0], [4.0]])
    d = 0.3
    for formula in ("kraus", "engel", "exact"):
        _, a = preintegrate(g, sf, sb, d, formula=formula, surfaceness=surf, gradient=grad)
        expect = 1 - np.exp(-d * 2.0 * np.array([1.0, 1.0 / 2.0, 4.0 / 2.0]))
        assert_close(a, expect, rtol=1e-12, what=formula)


def test_surfaceness_two_fields_multiply():
    g = Grid.constant((4, 4), domain=[(0, 1), (0, 1)], tau=1.0, parameterization="bounded",
                      dtype=jnp.float64)
    surf = Surfaceness(jnp.asarray([[0.5] * 4, [1.0] * 4]), domain=[(0, 1), (0, 1)])
    s = jnp.asarray([[0.5, 0.5]])
    grad = jnp.asarray([[3.0, 0.25]])
    _, a = preintegrate(g, s, s, 1.0, surfaceness=surf, gradient=grad)
    factor = (1 - 0.5 * (1 - 3.0)) * (1 - 1.0 * (1 - 0.25))
    assert_close(a, [1 - np.exp(-factor)], rtol=1e-12)


def test_float32_stays_float32():
    g = Grid.constant((8,), domain=[(0, 1)], tau=1.0)
    c, a = preintegrate(g, jnp.zeros((3, 1), jnp.float32), jnp.ones((3, 1), jnp.float32), 0.5)
    assert c.dtype == jnp.float32 and a.dtype == jnp.float32


def test_jit_vmap_grad_through_preintegrate():
    g = Grid.constant((6, 5), domain=[(0, 1), (0, 1)], tau=1.0, dtype=jnp.float64)
    sf = jnp.asarray(np.random.default_rng(0).uniform(0, 1, (4, 7, 2)))
    sb = jnp.asarray(np.random.default_rng(1).uniform(0, 1, (4, 7, 2)))

    def loss(g, sf, sb):
        c, a = preintegrate(g, sf, sb, 0.5)
        return jnp.sum(c) + jnp.sum(a)

    batched = jax.jit(jax.vmap(loss, in_axes=(None, 0, 0)))(g, sf, sb)
    looped = jnp.stack([loss(g, sf[i], sb[i]) for i in range(4)])
    assert_close(batched, looped, rtol=1e-13)
    grads = jax.grad(loss)(g, sf, sb)
    assert np.all(np.isfinite(np.asarray(grads.raw_tau)))
    assert float(jnp.abs(grads.raw_tau).sum()) > 0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"formula": "kramer"}, "formula must be one of"),
        ({"lookup": "cubic"}, "lookup must be one of"),
        ({"gradient": jnp.ones((3, 1))}, "gradient was given without surfaceness"),
    ],
)
def test_bad_arguments_raise(kwargs, match):
    g = Grid.constant((8,), domain=[(0, 1)])
    s = jnp.zeros((3, 1), jnp.float32)
    with pytest.raises(ValueError, match=match):
        preintegrate(g, s, s, 1.0, **kwargs)


def test_field_count_mismatch_raises():
    g = Grid.constant((8, 4), domain=[(0, 1), (0, 1)])
    s = jnp.zeros((3, 1), jnp.float32)
    with pytest.raises(ValueError, match="s_front must have the 2 TF fields"):
        preintegrate(g, s, s, 1.0)
    with pytest.raises(ValueError, match=r"s_front \(3, 2\) and s_back \(4, 2\)"):
        preintegrate(g, jnp.zeros((3, 2)), jnp.zeros((4, 2)), 1.0)
