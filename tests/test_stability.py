"""Numerical stability: no NaN or Inf in values or gradients over a sweep of extreme inputs, a
hypothesis search for single adversarial ones, and the measured contrast between the colour
formulas (`experiments/contrast.py`, numbers in docs/numerics-contrast.md), asserted where the
claims hold.

The sweep (multinerf's shape): per dtype (float32, float64), 1-D: 64 tables x 256 segments
(16384 inputs); 2-D: 32 tables x 128 boxes (4096). Tables: random log-uniform tau in
[1e-12, 1e6] with exact zeros, all zero, a single non-zero bin (1e-30 .. 1e6), constant 1e6,
1e-30 beside empty bins, 0 / 1e6 alternating, tiny beside huge. Segments: random, on exact bin
boundaries, s_front == s_back, back a hair after front (1e-7 .. 1e-38), reversed, outside the
domain (near and at +-1e3), at the domain's ends. d: 0, 1e-30, 1e-8, log-uniform 1e-6 .. 1e3,
1e3. Every formula with both lookups: values, and gradients of the summed output w.r.t. the
table (tau, tau c), s_front, s_back and d, all finite.
"""

import atexit
import functools
import shutil
import tempfile

import hypothesis.configuration
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import experiments.contrast as contrast
import jaxvr
from jaxvr import Grid, TFTable

CONFIGS = (
    ("kraus-linear", {"formula": "kraus"}),
    ("kraus-nearest", {"formula": "kraus", "lookup": "nearest"}),
    ("engel-linear", {"formula": "engel"}),
    ("engel-nearest", {"formula": "engel", "lookup": "nearest"}),
    ("exact", {"formula": "exact"}),
)


# --------------------------------------------------------------------------------------------
# The sweep
# --------------------------------------------------------------------------------------------


def _tables(rng, n, shape):
    """`n` tables `(n, R...)` cycling through the extreme kinds."""
    taus = []
    for i in range(n):
        kind = i % 8
        if kind == 0:
            tau = 10.0 ** rng.uniform(-12, 6, shape) * (rng.uniform(size=shape) > 0.3)
        elif kind == 1:
            tau = np.zeros(shape)
        elif kind == 2:
            tau = np.zeros(shape)
            tau[tuple(rng.integers(0, r) for r in shape)] = [1e-30, 1e-12, 1.0, 1e6][i // 8 % 4]
        elif kind == 3:
            tau = np.full(shape, 1e6)
        elif kind == 4:
            tau = np.where(rng.uniform(size=shape) > 0.5, 1e-30, 0.0)
        elif kind == 5:
            tau = np.where(np.indices(shape).sum(0) % 2 == 0, 0.0, 1e6)
        elif kind == 6:
            tau = rng.uniform(0, 2, shape)
        else:
            tau = np.where(rng.uniform(size=shape) > 0.5, 1e-20, 1e6)
        taus.append(tau)
    tau = np.stack(taus)
    colour = rng.choice([0.0, 1.0, 0.3, 0.77], size=(*tau.shape, 3))
    colour = np.where(rng.uniform(size=colour.shape) > 0.5, rng.uniform(size=colour.shape), colour)
    return tau, tau[..., None] * colour


def _values(rng, size, r):
    """Per-axis values in the domain [0, 1] with `r` bins: the extreme kinds, shuffled."""
    k = rng.integers(0, r + 1, size) / r
    pools = [
        rng.uniform(-0.5, 1.5, size),  # random, some outside
        k,  # exact bin boundaries (and the domain's ends)
        np.where(rng.uniform(size=size) > 0.5, -1e3, 1e3),  # far outside
        rng.choice([0.0, 1.0, -1e-30, 1.0 + 1e-7], size),  # the domain's ends
    ]
    pick = rng.integers(0, len(pools), size)
    return np.choose(pick, pools)


def _segments(rng, n_tables, n_points, r, f):
    shape = (n_tables, n_points, f)
    sf = _values(rng, shape, r)
    sb = _values(rng, shape, r)
    mode = rng.integers(0, 5, (n_tables, n_points, 1))
    hair = rng.choice([1e-7, 1e-12, 1e-20, 1e-30, 1e-38], shape)
    sb = np.where(mode == 0, sf, sb)  # s_front == s_back
    sb = np.where(mode == 1, sf + hair, sb)  # a hair apart
    sb = np.where(mode == 2, sf - hair * 1e6, sb)  # reversed, close
    d = np.choose(rng.integers(0, 5, (n_tables, n_points)),
                  [np.zeros((n_tables, n_points)), np.full((n_tables, n_points), 1e-30),
                   np.full((n_tables, n_points), 1e-8),
                   10.0 ** rng.uniform(-6, 3, (n_tables, n_points)),
                   np.full((n_tables, n_points), 1e3)])
    return sf, sb, d


@functools.cache
def _checker(domain, dtype_name):
    """Jitted: per table (vmapped) and per config, the number of non-finite values and of
    non-finite gradient entries (w.r.t. tau, tau c, s_front, s_back, d) of sum(rgb) + sum(alpha)
    over the table's segments."""

    def per_table(tau, tau_c, sf, sb, d):
        counts = []
        for _, kw in CONFIGS:
            def total(tau, tau_c, sf, sb, d, kw=kw):
                rgb, alpha = jaxvr.preintegrate(TFTable(tau, tau_c, domain), sf, sb, d, **kw)
                return jnp.sum(rgb) + jnp.sum(alpha), (rgb, alpha)

            grads, vals = jax.grad(total, argnums=(0, 1, 2, 3, 4), has_aux=True)(
                tau, tau_c, sf, sb, d)
            bad = lambda xs: sum(jnp.sum(~jnp.isfinite(x)) for x in xs)  # noqa: E731
            counts.append(jnp.stack([bad(vals), bad(grads)]))
        return jnp.stack(counts)

    return jax.jit(lambda *a: jnp.sum(jax.vmap(per_table)(*a), axis=0))


def _sweep(dtype, shape, n_tables, n_points, seed):
    rng = np.random.default_rng(seed)
    tau, tau_c = _tables(rng, n_tables, shape)
    sf, sb, d = _segments(rng, n_tables, n_points, shape[0], len(shape))
    args = [jnp.asarray(x, dtype) for x in (tau, tau_c, sf, sb, d)]
    domain = ((0.0, 1.0),) * len(shape)
    counts = np.asarray(_checker(domain, jnp.dtype(dtype).name)(*args))
    return {name: (int(c[0]), int(c[1])) for (name, _), c in zip(CONFIGS, counts, strict=True)}


# float32, where non-finite values arise, in 1-D and 2-D; float64 in 1-D (2-D under -m slow)
@pytest.mark.parametrize("dtype, shape, n_tables, n_points", [
    pytest.param(jnp.float32, (16,), 64, 256, id="1d-f32"),
    pytest.param(jnp.float32, (6, 5), 32, 128, id="2d-f32"),
    pytest.param(jnp.float64, (16,), 64, 256, id="1d-f64"),
    pytest.param(jnp.float64, (6, 5), 32, 128, id="2d-f64", marks=pytest.mark.slow)])
def test_sweep_values_and_gradients_finite(dtype, shape, n_tables, n_points):
    counts = _sweep(dtype, shape, n_tables, n_points, seed=len(shape))
    bad = {k: v for k, v in counts.items() if v != (0, 0)}
    assert not bad, f"non-finite (values, gradient entries) per formula-lookup: {bad}"


# --------------------------------------------------------------------------------------------
# Hypothesis: single adversarial inputs, shrunk on failure
# --------------------------------------------------------------------------------------------

# No example database (settings below), and hypothesis's other caches (it stores constants
# scraped from the source) go to a temporary directory, not into the repository.
_HYPOTHESIS_HOME = tempfile.mkdtemp(prefix="jaxvr-hypothesis-")
hypothesis.configuration.set_hypothesis_home_dir(_HYPOTHESIS_HOME)
atexit.register(shutil.rmtree, _HYPOTHESIS_HOME, ignore_errors=True)

R_HYP = 8
_tau = st.one_of(st.just(0.0), st.sampled_from([1e-38, 1e-30, 1e-12, 1e-6, 1e6]),
                 st.floats(0.0, 1e6, allow_nan=False, allow_infinity=False))
_s = st.one_of(st.sampled_from([k / R_HYP for k in range(R_HYP + 1)]),
               st.floats(-3.0, 4.0, allow_nan=False, allow_infinity=False),
               st.builds(lambda k, h: k / R_HYP + h, st.integers(0, R_HYP),
                         st.sampled_from([1e-7, -1e-7, 1e-12, -1e-30])))
_d = st.one_of(st.just(0.0), st.sampled_from([1e-30, 1e3]),
               st.floats(0.0, 1e3, allow_nan=False, allow_infinity=False))


@settings(deadline=None, max_examples=60, database=None)
@given(tau=st.lists(_tau, min_size=R_HYP, max_size=R_HYP),
       colour=st.lists(st.floats(0.0, 1.0), min_size=3, max_size=3),
       sf=_s, sb=_s, d=_d, dtype=st.sampled_from(["float32", "float64"]))
def test_hypothesis_single_inputs_finite(tau, colour, sf, sb, d, dtype):
    tau = np.asarray(tau)
    tau_c = tau[:, None] * np.asarray(colour) * np.linspace(0.5, 1.0, R_HYP)[:, None]
    args = [jnp.asarray(x, dtype)[None] for x in (tau, tau_c, [[sf]], [[sb]], [d])]
    counts = np.asarray(_checker(((0.0, 1.0),), dtype)(*args))
    assert not counts.any(), dict(zip([n for n, _ in CONFIGS], counts.tolist(), strict=True))


# --------------------------------------------------------------------------------------------
# The measured contrast (experiments/contrast.py), asserted where it holds
# --------------------------------------------------------------------------------------------


def test_a_large_d_kraus_bounded_engel_grows():
    """(a) Measured (256 segments, 64 bins): kraus colour <= 0.994, gradient norm 10.9 at both
    d = 1e2 and 1e4; Engel's colour and gradient x100.0 from 1e2 to 1e4."""
    rows = {(r["formula"], r["d"]): r for r in contrast.measure_large_d(n_seg=64)}
    for d in (1.0, 1e2, 1e4):
        assert rows["kraus", d]["max_colour"] <= 1.0
        assert rows["exact", d]["max_colour"] <= 1.0
    k2, k4 = rows["kraus", 1e2]["max_grad"], rows["kraus", 1e4]["max_grad"]
    assert k4 <= 1.01 * k2 and k4 < 50.0
    for key in ("max_colour", "max_grad"):
        ratio = rows["engel", 1e4][key] / rows["engel", 1e2][key]
        assert abs(ratio / 100.0 - 1.0) < 1e-6, key


def test_b_empty_tf_eps_zero_is_nan_eps_positive_finite():
    """(b) jaxvr's eps = 0 is NaN (value, gradient) in an empty box, eps = 1e-10 finite; literal
    Eq. 8 likewise in the empty box, and NaN at zero width even with eps > 0."""
    rows = {(r["case"], r["method"], r["eps"]): r for r in contrast.measure_empty()}
    empty, thin = "empty box [0.1, 0.3]", "zero width at s = 0.7 (filled)"
    for method in ("jaxvr kraus", "literal Eq. 8"):
        assert not rows[empty, method, 0.0]["value_finite"]
        assert not rows[empty, method, 0.0]["grad_finite"]
        assert rows[empty, method, 1e-10]["value_finite"]
        assert rows[empty, method, 1e-10]["grad_finite"]
    for eps in (0.0, 1e-10):
        assert rows[thin, "jaxvr kraus", eps]["value_finite"]
        assert rows[thin, "jaxvr kraus", eps]["grad_finite"]
        assert not rows[thin, "literal Eq. 8", eps]["value_finite"]


def test_c_thin_segments():
    """(c) Measured: w.r.t. the table, linear lookups and nearest with min_texel stay <= 1.95 at
    every width; nearest without min_texel gives mean tau x0 or x(1/w) and Engel's gradient
    grows like 1/w; w.r.t. s, every formula at a bin boundary grows like 1/w (the claim is
    refuted there: that is the true derivative)."""
    widths = (1e-2, 1e-8, 0.0)
    configs = [c for c in contrast.THIN_CONFIGS if c != ("kraus", "nearest", False)]
    rows = contrast.measure_thin(n_seg=16, widths=widths, configs=configs)
    assert all(r["finite"] for r in rows)
    get = {(r["where"], r["formula"], r["lookup"], r["width_bins"]): r for r in rows}
    for r in rows:
        if "min_texel=False" not in r["lookup"]:
            assert r["max_grad_table"] < 2.5, r
    raw = "nearest (min_texel=False)"
    for w in (1e-2, 1e-8):
        ratio = get["half-texel", "engel", raw, w]
        assert ratio["mean_ratio_min"] == pytest.approx(1.0 / w, rel=1e-6)
        assert get["inside", "engel", raw, w]["mean_ratio_max"] == 0.0
    grow = (get["half-texel", "engel", raw, 1e-8]["max_grad_table"]
            / get["half-texel", "engel", raw, 1e-2]["max_grad_table"])
    assert grow > 1e5
    for formula in ("kraus", "engel", "exact"):
        s1 = get["boundary", formula, "linear", 1e-2]["max_grad_s"]
        s2 = get["boundary", formula, "linear", 1e-8]["max_grad_s"]
        assert s2 / s1 == pytest.approx(1e6, rel=1e-3)
        assert get["inside", formula, "linear", 1e-8]["max_grad_s"] == 0.0


def test_d_price_of_eps_and_no_dead_start():
    """(d) Measured kraus/Engel slope ratios: 1.0 at box mean tau 1e-6, 0.75 at 1e-10, 0.174 at
    1e-11, 0 at 0; uniformly tiny tables (softplus floor 1e-6, bounded 1e-9, 1e-11) keep a ratio
    of 1 with jaxvr's relative eps, an absolute eps leaves 0.174 at 1e-11."""
    m = contrast.measure_eps_price()
    ratio = {r["region_tau"]: r["ratio"] for r in m["fade"]}
    assert ratio[1e-6] > 0.9999
    assert ratio[1e-10] == pytest.approx(0.75, rel=1e-6)
    assert ratio[1e-11] == pytest.approx(2.1 / 12.1, rel=1e-5)  # (m^2 + 2 m e) / (m + e)^2
    assert ratio[0.0] == 0.0
    assert all(r["engel_slope"] == pytest.approx(0.7) for r in m["fade"])
    dead = {r["table"]: r for r in m["dead_start"]}
    for r in dead.values():
        assert r["ratio_relative_eps"] > 0.9999
    assert dead["bounded, uniform 1e-11"]["ratio_absolute_eps"] < 0.2
    assert m["all_zero_bounded_slope"] == 0.0
    floor = Grid.from_table(np.zeros(8), np.full((8, 3), 0.5), domain=[(0, 1)], dtype=jnp.float64)
    assert float(jnp.min(floor.table().tau)) == pytest.approx(1e-6, rel=1e-9)


def test_e_float32_alpha():
    """(e) Measured: float32 1 - exp(-x) is 0 up to x = 2.98e-8 (2^-25) and off by 20% between
    1e-7 and 1e-5; jaxvr's float32 kraus colour at tau ~ 1e-6, d = 0.01 is non-zero and within
    3.5e-6 of float64 (inputs rounded to float32 first)."""
    m = contrast.measure_float32(n_seg=64)
    assert 2.9e-8 < m["last_x_naive_zero"] < 6e-8
    assert m["naive_max_rel_err_1e-7_1e-5"] > 0.1
    assert m["expm1_max_rel_err_1e-10_1e-5"] < 1e-6
    assert m["kraus32_min_colour"] > 0.0
    assert m["kraus32_vs_64_max_rel"] < 1e-5
    assert m["naive32_max_colour"] == 0.0


def test_opacity_gradient_survives_deep_segments():
    """d alpha / d x = exp(-x) stays positive (and exact) for deep segments in float32; JAX's
    own derivative of expm1 cancels to 0 beyond x ~ 17."""
    from jaxvr._numerics import opacity_from_depth

    x = jnp.asarray([1.0, 17.0, 20.0, 40.0, 80.0], jnp.float32)
    g = jax.vmap(jax.grad(opacity_from_depth))(x)
    np.testing.assert_allclose(np.asarray(g), np.exp(-np.asarray(x, np.float64)), rtol=1e-6)
    assert np.all(np.asarray(g) > 0)
