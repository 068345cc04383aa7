"""Gradient checks: automatic derivatives (forward and reverse, to second order, float64) against
finite differences, with `jax.test_util.check_grads`, for every formula and every TF
parameterisation, w.r.t. the TF parameters, `s_front`, `s_back` and `d`.

How the work is split. Every formula reads a TF only through its table `(tau, tau c)`, so the
derivative w.r.t. the TF parameters is (chain rule, which AD applies exactly) the derivative of
the parameterisation's `table()` composed with the formula's derivative w.r.t. the table. The
checks follow that split: `test_parameterisation_grads` checks `params -> table` for every
parameterisation (and `Surfaceness.extinction_scale`, which scales `d`), and `test_formula_grads`
checks `(tau, tau c, s_front, s_back, d) -> (rgb, alpha)` for every formula in 1-D and 2-D (3-D
below), `vmap`ped over a batch of tables: random, `tau = 1e6`, one non-zero bin, all zero.
`test_end_to_end_grads` runs the composite once per parameterisation family. The split is
what keeps this file near a minute: XLA's CPU compile time grows with the program, and a
second-order reverse-over-reverse program of a 3-D box mean (64 table reads) takes over a minute
to compile, so the full order-2 checks (`test_formula_grads_full`: 2-D and 3-D, and kraus and
engel's in 1-D) are marked `slow`; the default run checks exact in 1-D to order 2 in both modes,
and otherwise to order 2 in forward mode and order 1 in reverse mode (kraus and engel in 3-D:
order 1 in reverse mode only).

Where the checks are taken. In the table and in `d` every formula is smooth wherever the box
mean of `tau` is positive. In `s` they are only piecewise smooth: linear box means and the exact
integral have kinks where a box or segment end crosses a bin boundary (and a mean is constant in
`s` while both ends stay in one bin); nearest lookups jump where a corner rounds to the next
texel; surfaceness jumps where the box centre crosses a surfaceness bin. So every random point has
each of those coordinates at least `MARGIN` = 0.02 bins from the nearest kink, and the
finite-difference step `FD_STEP` = 1e-6 (along a unit-normal direction; bins are >= 0.1 value
units wide here) cannot cross one. Degenerate points that are smooth (`s_front == s_back`, a
zero-width axis, boxes outside the domain, `d = 0`, `d = 1e3`, `tau = 1e6`, an all-zero table for
engel and exact) go through the same checks. The degenerate points that are true kinks (the
eps-ratio where the box mean `tau` is 0) are tested for finiteness and against one-sided
differences at the end of this file, with the reason stated.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

import jaxvr
from jaxvr import GaussianMixture, Grid, PiecewiseLinear, Surfaceness, TFTable

from .helpers import assert_close, assert_finite

FD_STEP = 1e-6
MARGIN = 0.02
F64 = jnp.float64
COLOUR = np.array([0.8, 0.5, 0.2])


def _check(f, args, *, order=2, modes=("fwd", "rev")):
    check_grads(f, args, order=order, modes=modes, eps=FD_STEP)


# --------------------------------------------------------------------------------------------
# Points: random ones away from kinks, plus the smooth degenerate ones.
# --------------------------------------------------------------------------------------------


def _clear(u, *, nearest=False):
    frac = u - np.floor(u)
    ok = (frac > MARGIN) & (frac < 1 - MARGIN)
    if nearest:
        ok &= np.abs(frac - 0.5) > MARGIN
    return ok.all(axis=-1)


def _points(domain, shape, *, n=10, seed=0, nearest=False, chi_bins=None, inside=None):
    """`(s_front, s_back, d)` `(n, F), (n, F), (n,)`: random rows in `[-1, R + 1)` bins (so
    some lie outside the domain) with every coordinate `MARGIN` from a kink, and degenerate rows:
    0-1 `s_front == s_back`, 2 a zero-width first axis, 3 and 4 both ends below / above the
    domain, 5 `d = 0`, 6 `d = 1e3`. With `inside=j` (a bin index) every `s_front` lies in bin `j`
    (so every box reaches it) and row 4 goes below the domain instead."""
    rng = np.random.default_rng(seed)
    lo = np.array([a for a, _ in domain])
    width = np.array([b - a for a, b in domain])
    r = np.array(shape, float)
    uf, ub = np.zeros((0, len(r))), np.zeros((0, len(r)))
    while len(uf) < n:
        cf, cb = rng.uniform(-1, r + 1, (8 * n, len(r))), rng.uniform(-1, r + 1, (8 * n, len(r)))
        if inside is not None:
            # Nearest lookups round a corner in the upper half of bin j up, out of bin j.
            cf = np.asarray(inside) + rng.uniform(0, 0.5 if nearest else 1, cf.shape)
        ok = _clear(cf, nearest=nearest) & _clear(cb, nearest=nearest)
        if chi_bins is not None:
            ok &= _clear(0.5 * (cf + cb) * chi_bins / r) & _clear(cf * chi_bins / r)
        uf, ub = np.concatenate([uf, cf[ok]]), np.concatenate([ub, cb[ok]])
    uf, ub = uf[:n].copy(), ub[:n].copy()
    ub[0], ub[1] = uf[0], uf[1]
    ub[2, 0] = uf[2, 0]
    ub[3] = -0.6 + 0.0 * r
    if inside is None:
        uf[3] = -0.3 - 0.2 * rng.uniform(size=r.shape)
        uf[4], ub[4] = r + 0.3, r + 0.45 + 0.2 * rng.uniform(size=r.shape)
    else:
        ub[4] = -0.7 + 0.0 * r
    d = rng.uniform(0.2, 3.0, n)
    d[5], d[6] = 0.0, 1e3
    return lo + uf * width / r, lo + ub * width / r, d


# --------------------------------------------------------------------------------------------
# 1. Parameterisation -> table, for every parameterisation.
# --------------------------------------------------------------------------------------------


def _grid(shape, domain, parameterization, *, seed):
    rng = np.random.default_rng(seed)
    tau = rng.uniform(0.2, 2.0, shape)
    color = rng.uniform(0.05, 0.95, (*shape, 3))
    return Grid.from_table(tau, color, domain=domain, parameterization=parameterization, dtype=F64)


def _gauss(f, resolution, parameterization, *, seed):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(2, f, f)) * 0.1
    cov = a @ np.swapaxes(a, 1, 2) + 0.04 * np.eye(f)
    return GaussianMixture(
        rng.uniform(0.25, 0.75, (2, f)), cov, rng.uniform(0.5, 2.0, 2),
        rng.uniform(0.1, 0.9, (2, 3)), domain=[(0.0, 1.0)] * f, resolution=resolution,
        parameterization=parameterization, dtype=F64,
    )


def _piecewise(parameterization):
    # Control points sit >= 0.1 bins from every bin centre: the table (jnp.interp at the
    # centres) has a kink where a centre crosses a control point.
    return PiecewiseLinear(
        [0.1, 0.37, 0.6, 0.85], [1.5, 0.3, 2.0, 0.8],
        [[1.0, 0.2, 0.1], [0.2, 0.9, 0.3], [0.4, 0.4, 0.9], [0.8, 0.7, 0.1]],
        domain=[(0.0, 1.0)], resolution=16, parameterization=parameterization, dtype=F64,
    )


PARAMETERISATIONS = {
    "grid1-softplus": lambda: _grid((8,), [(0.0, 1.0)], "softplus", seed=1),
    "grid2-bounded": lambda: _grid((6, 5), [(-1.0, 1.0), (0.0, 2.0)], "bounded", seed=2),
    "grid3-softplus": lambda: _grid((3, 4, 3), [(0.0, 1.0)] * 3, "softplus", seed=3),
    "gauss2-softplus": lambda: _gauss(2, (8, 6), "softplus", seed=4),
    "gauss3-bounded": lambda: _gauss(3, (4, 4, 3), "bounded", seed=5),
    "piecewise-softplus": lambda: _piecewise("softplus"),
}


# the 2-D Gaussian mixture under -m slow (the 3-D one, bounded, and softplus elsewhere stay)
@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n == "gauss2-softplus"
                                  else n for n in sorted(PARAMETERISATIONS)])
def test_parameterisation_grads(name):
    """`params -> (tau, tau c)`: trainable positions, Cholesky factors, softplus/sigmoid maps."""
    tf = PARAMETERISATIONS[name]()
    params, static = eqx.partition(tf, eqx.is_inexact_array)

    @jax.jit
    def table(params):
        t = eqx.combine(params, static).table()
        return t.tau, t.tau_c

    assert_finite(table(params), what=name)
    if name.startswith("piecewise"):
        # jnp.interp four times over: the reverse-over-reverse program is the slow compile.
        _check(table, (params,), modes=("fwd",))
        _check(table, (params,), order=1, modes=("rev",))
    else:
        _check(table, (params,))


def test_piecewise_bounded_positions_grads():
    """Bounded control points (positions used as they are); order 1 keeps the compile short,
    the softplus case above runs the same `jnp.interp` to order 2."""
    tf = _piecewise("bounded")
    params, static = eqx.partition(tf, eqx.is_inexact_array)

    @jax.jit
    def table(params):
        t = eqx.combine(params, static).table()
        return t.tau, t.tau_c

    _check(table, (params,), order=1)


@pytest.mark.parametrize("parameterization", ["softplus", "bounded"])
def test_surfaceness_grads(parameterization):
    """`Surfaceness.extinction_scale` (paper Eq. 10) w.r.t. `raw_chi`, the box centre (constant
    between surfaceness bins) and the gradient magnitudes, two fields."""
    rng = np.random.default_rng(6)
    chi = Surfaceness(rng.uniform(0.1, 0.9, (2, 4)), domain=[(0.0, 1.0), (-1.0, 1.0)], g0=0.7,
                      parameterization=parameterization, dtype=F64)
    params, static = eqx.partition(chi, eqx.is_inexact_array)
    s_mid, _, _ = _points([(0.0, 1.0), (-1.0, 1.0)], (4, 4), n=12, seed=7)
    grad_mag = rng.uniform(0.0, 2.0, s_mid.shape)

    @jax.jit
    def scale(params, s, g):
        return eqx.combine(params, static).extinction_scale(s, g)

    _check(scale, (params, jnp.asarray(s_mid), jnp.asarray(grad_mag)))


# --------------------------------------------------------------------------------------------
# 2. Table, s, d -> (rgb, alpha), for every formula, over a batch of tables.
# --------------------------------------------------------------------------------------------

TABLE_KINDS = ("random", "one-bin", "all-zero")


def _table_batch(shape, *, kinds=TABLE_KINDS, nearest=True, chi_bins=4):
    """`(domain, tau (B, R...), tau_c (B, R..., 3), s_front (B, n, F), s_back, d (B, n))`.

    random: tau in [0.2, 2]; one-bin: bin 0 at tau = 2, every box reaching it (empty boxes are
    the kink, tested below); all-zero: every tau 0, d <= 3 (at d = 1e3 its linear-regime third
    derivatives, ~d^3, make the central difference at step 1e-6 err by ~1e-2; the other tables
    test d = 1e3), kraus colour masked (see `_formula_fn`); tau1e6: tau in [5e5, 1e6], d >= 0.2
    (at d = 0 the optical depth d * 1e6 moves by 1 per 1e-6 of d). Points keep clear of nearest
    rounding points and of surfaceness bins too, so one batch serves every lookup."""
    rng = np.random.default_rng(sum(shape))
    domain = [(0.0, 1.0)] * len(shape)
    origin = (0,) * len(shape)
    taus, tcs, pts = [], [], []
    for b, kind in enumerate(kinds):
        tau = rng.uniform(0.2, 2.0, shape)
        if kind == "tau1e6":
            tau = rng.uniform(0.5e6, 1e6, shape)
        elif kind in ("one-bin", "all-zero"):
            tau = np.zeros(shape)
            tau[origin] = 2.0 if kind == "one-bin" else 0.0
        taus.append(tau)
        tcs.append(tau[..., None] * rng.uniform(0.05, 0.95, (*shape, 3)))
        sf, sb, d = _points(domain, shape, seed=b, nearest=nearest, chi_bins=chi_bins,
                            inside=origin if kind == "one-bin" else None)
        if kind == "tau1e6":
            d = np.maximum(d, 0.2)
        elif kind == "all-zero":
            d = np.minimum(d, 3.0)
        pts.append((sf, sb, d))
    stack = lambda xs: jnp.asarray(np.stack(xs), F64)  # noqa: E731
    return (domain, stack(taus), stack(tcs), *(stack([p[k] for p in pts]) for k in range(3)))


SURFACENESS = Surfaceness(np.array([0.2, 0.9, 0.5, 0.7]), domain=[(0.0, 1.0)], g0=0.7, dtype=F64)


def _formula_fn(domain, formulas, *, kinds=TABLE_KINDS, nearest=False, surfaceness=False):
    """Jitted, vmapped over tables: `(tau, tau_c, s_front, s_back, d) -> (B, n, 4 k)`, the
    `(rgb, alpha)` of each formula side by side, with linear lookups, and if asked with nearest
    lookups (`min_texel=True`; not for exact, which has no lookup) and with surfaceness (1-D,
    gradient magnitudes `|s_front|`, so `s` moves them too). kraus and engel share the box mean,
    so checking both costs about as much as checking one. The kraus colour of an all-zero table
    is masked to 0: there it has a true kink (`test_all_zero_tf_kraus_is_a_kink`); alpha is
    smooth and kept."""
    variants = [{}]
    if nearest:
        variants.append({"lookup": "nearest"})
    if surfaceness:
        variants.append({"surfaceness": SURFACENESS})

    def one(tau, tau_c, sf, sb, d, empty):
        tf = TFTable(tau, tau_c, domain)
        outs = []
        for kw in variants:
            if "surfaceness" in kw:
                kw = {**kw, "gradient": jnp.abs(sf)}
            for formula in formulas:
                if formula == "exact" and "lookup" in kw:
                    continue
                rgb, alpha = jaxvr.preintegrate(tf, sf, sb, d, formula=formula, **kw)
                if formula == "kraus":
                    rgb = jnp.where(empty, jnp.zeros_like(rgb), rgb)
                outs.append(jnp.concatenate([rgb, alpha[..., None]], axis=-1))
        return jnp.concatenate(outs, axis=-1)

    # The mask is a constant, not an argument: finite differences must not move it.
    empty = jnp.asarray([kind == "all-zero" for kind in kinds])
    return jax.jit(lambda *args: jax.vmap(one)(*args, empty))


FORMULA_GROUPS = {"kraus+engel": ("kraus", "engel"), "exact": ("exact",)}


@pytest.mark.parametrize("group", sorted(FORMULA_GROUPS))
def test_formula_grads_1d(group):
    """1-D, linear lookups; kraus and engel also with surfaceness (which only scales `d`, the
    same for exact): exact to order 2 in both modes, kraus+engel to order 2 in forward mode and
    order 1 in reverse mode (their reverse-over-reverse check, in `test_formula_grads_full`
    under -m slow, took 8 of the 15 s this check took whole, run alone)."""
    domain, *args = _table_batch((8,))
    f = _formula_fn(domain, FORMULA_GROUPS[group], surfaceness=group != "exact")
    assert_finite(f(*args), what=group)
    if group == "exact":
        _check(f, tuple(args))
    else:
        _check(f, tuple(args), modes=("fwd",))
        _check(f, tuple(args), order=1, modes=("rev",))


# the 2-D kraus+engel case compiles for ~40 s: opt-in (its formulas' gradients are checked in
# 1-D, the 2-D tables' by exact, in the default run)
@pytest.mark.parametrize("group", [pytest.param(g, marks=pytest.mark.slow) if g == "kraus+engel"
                                   else g for g in sorted(FORMULA_GROUPS)])
def test_formula_grads_2d(group):
    """2-D, linear and nearest lookups, to order 2 in forward mode and order 1 in reverse mode
    (the full check, whose reverse-over-reverse programs dominate the compile time, is in
    `test_formula_grads_full`, marked slow)."""
    domain, *args = _table_batch((6, 5))
    f = _formula_fn(domain, FORMULA_GROUPS[group], nearest=True)
    assert_finite(f(*args), what=group)
    _check(f, tuple(args), modes=("fwd",))
    _check(f, tuple(args), order=1, modes=("rev",))


# the 3-D tables' kraus+engel case compiles for ~40 s: opt-in (exact stays in the default run)
@pytest.mark.parametrize("group", [pytest.param(g, marks=pytest.mark.slow) if g == "kraus+engel"
                                   else g for g in sorted(FORMULA_GROUPS)])
def test_formula_grads_3d(group):
    """3-D, a random table: exact to order 2 forward and order 1 reverse; kraus+engel (64 reads)
    to order 1 in reverse mode (their second-order reverse-over-reverse program alone takes
    over a minute to compile on 2 cores; `test_formula_grads_full` runs it, marked slow)."""
    domain, *args = _table_batch((3, 4, 3), kinds=("random",), nearest=False)
    f = _formula_fn(domain, FORMULA_GROUPS[group], kinds=("random",))
    if group == "exact":
        _check(f, tuple(args), modes=("fwd",))
    _check(f, tuple(args), order=1, modes=("rev",))


@pytest.mark.slow
@pytest.mark.parametrize("shape", [(8,), (6, 5), (3, 4, 3)], ids=["1d", "2d", "3d"])
@pytest.mark.parametrize("group", sorted(FORMULA_GROUPS))
def test_formula_grads_full(group, shape):
    """Order 2 in both modes; in 1-D with surfaceness (as `test_formula_grads_1d`), in 2-D and
    3-D with nearest lookups."""
    domain, *args = _table_batch(shape)
    one_d = len(shape) == 1
    f = _formula_fn(domain, FORMULA_GROUPS[group], nearest=not one_d,
                    surfaceness=one_d and group != "exact")
    _check(f, tuple(args))


def test_formula_grads_tau_1e6():
    """tau in [5e5, 1e6], all formulas, 1-D, order 1. The FD step is
    1e-4 here: second-order differences at these magnitudes carry rounding noise ~2e-10 / step
    (measured), while the curvature of a saturated segment is tiny."""
    domain, *args = _table_batch((8,), kinds=("tau1e6",))
    f = _formula_fn(domain, ("kraus", "engel", "exact"), kinds=("tau1e6",), nearest=True)
    check_grads(f, tuple(args), order=1, modes=("fwd", "rev"), eps=1e-4)


# --------------------------------------------------------------------------------------------
# 3. The composite, once per parameterisation family.
# --------------------------------------------------------------------------------------------

END_TO_END = {
    "grid1-softplus": ("grid1-softplus", "kraus"),
    "piecewise-softplus": ("piecewise-softplus", "exact"),
    "grid2-bounded": ("grid2-bounded", "engel"),
}


@pytest.mark.parametrize("case", sorted(END_TO_END))
def test_end_to_end_grads(case):
    """The composite `params, s, d -> (rgb, alpha)` (order 1, reverse mode), one formula per
    family in rotation: the chain rule through `table()` and `integral_table` (whose `tau_scale`
    is a `stop_gradient`: finite differences see it move, AD does not; the effect is of order
    `eps`, far below the tolerance)."""
    name, formula = END_TO_END[case]
    tf = PARAMETERISATIONS[name]()
    params, static = eqx.partition(tf, eqx.is_inexact_array)
    t = tf.table()
    sf, sb, d = (jnp.asarray(x, F64) for x in _points(t.domain, t.shape, seed=3))

    @jax.jit
    def f(params, sf, sb, d):
        rgb, alpha = jaxvr.preintegrate(eqx.combine(params, static), sf, sb, d, formula=formula)
        return jnp.concatenate([rgb, alpha[..., None]], axis=-1)

    _check(f, (params, sf, sb, d), order=1, modes=("rev",))


# --------------------------------------------------------------------------------------------
# 4. Where the eps-ratio has its kink: boxes with mean tau = 0.
# --------------------------------------------------------------------------------------------


def _sparse_grid(tau):
    tau = np.asarray(tau, float)
    color = np.broadcast_to(COLOUR, (*tau.shape, 3))
    return Grid.from_table(tau, color, domain=[(0.0, 1.0)], parameterization="bounded",
                           dtype=F64)


def _tau_direction(tf, v):
    """A tangent of a bounded Grid that moves only `tau`, along `v`."""
    return eqx.tree_at(lambda g: (g.raw_tau, g.raw_color), tf,
                       (jnp.asarray(v, F64), jnp.zeros_like(tf.raw_color)))


def _moved(tf, v, h):
    return eqx.tree_at(lambda g: g.raw_tau, tf, tf.raw_tau + h * jnp.asarray(v, F64))


def test_all_zero_tf_kraus_is_a_kink():
    """kraus at an all-zero TF is a true kink. `eps` is relative to the table's largest `tau`, so
    along any direction `v >= 0` the colour is positively homogeneous of degree 1 in the step:
    `C(h v) = h * d * mean(v c) * (1 + O(eps) + O(h d))`, Engel's slope, for every `h > 0`, while
    AD returns exactly 0 for the colour (the dead start the docs warn about; alpha's gradient is
    alive). `check_grads` would rightly fail; instead: finite gradients, AD colour derivative 0,
    and one-sided differences equal to Engel's slope at step sizes 1e-14 .. 1e-8."""
    tf = _sparse_grid(np.zeros(8))
    sf, sb, d = (jnp.asarray(x, F64) for x in _points(*_frame(tf), seed=23))
    v = np.random.default_rng(0).uniform(0.5, 1.5, 8)

    def colour(tf, formula="kraus"):
        return jaxvr.preintegrate(tf, sf, sb, d, formula=formula)[0]

    g = jax.grad(lambda t: sum(jnp.sum(x) for x in jaxvr.preintegrate(t, sf, sb, d)))(tf)
    assert_finite(g, what="grad at the all-zero TF")
    assert float(jnp.max(jnp.abs(g.raw_tau))) > 0  # alpha's gradient
    _, ad = jax.jvp(colour, (tf,), (_tau_direction(tf, v),))
    assert float(jnp.max(jnp.abs(ad))) == 0.0
    _, engel = jax.jvp(lambda t: colour(t, "engel"), (tf,), (_tau_direction(tf, v),))
    assert float(jnp.max(jnp.abs(engel))) > 1.0
    for h in (1e-14, 1e-11, 1e-8):
        assert_close(colour(_moved(tf, v, h)) / h, engel, rtol=1e-4, atol=1e-9,
                     what=f"one-sided difference, h = {h}")


def test_empty_boxes_bend_on_the_eps_scale():
    """Boxes in the empty part of a TF with one non-zero bin (tau_max = 2): the colour
    `alpha * mean(tau c) / (mean tau + eps tau_max)` bends on the scale `eps * tau_max` = 2e-10 of
    the box's mean tau. The true derivative there is 0 (AD gives 0, and a one-sided difference
    with a step 1e-4 of that scale agrees to 1e-4 of Engel's slope), but a step 1e4 times that
    scale sees Engel's slope: finite differences at any usual step would disagree with AD, so
    `check_grads` is not the test here. With `eps = 1e-2` the bend is wider than the FD step and
    `check_grads` passes at the same boxes."""
    tau = np.zeros(8)
    tau[5] = 2.0
    tf = _sparse_grid(tau)
    sf = jnp.asarray([[0.05], [0.2], [0.3]], F64)
    sb = jnp.asarray([[0.3], [0.2], [0.45]], F64)
    d = jnp.asarray([1.0, 2.0, 10.0], F64)
    v = np.ones(8)

    def colour(tf):
        return jaxvr.preintegrate(tf, sf, sb, d)[0]

    g = jax.grad(lambda t: sum(jnp.sum(x) for x in jaxvr.preintegrate(t, sf, sb, d)))(tf)
    assert_finite(g, what="grad at empty boxes")
    _, ad = jax.jvp(colour, (tf,), (_tau_direction(tf, v),))
    assert float(jnp.max(jnp.abs(ad))) == 0.0
    engel_slope = np.asarray(d)[:, None] * COLOUR
    eps_abs = 1e-10 * 2.0
    below = colour(_moved(tf, v, 1e-4 * eps_abs)) / (1e-4 * eps_abs)
    above = colour(_moved(tf, v, 1e4 * eps_abs)) / (1e4 * eps_abs)
    assert float(jnp.max(jnp.abs(below) / engel_slope)) < 2e-4
    assert_close(above, engel_slope, rtol=2e-4, what="one-sided difference far above eps")

    params, static = eqx.partition(tf, eqx.is_inexact_array)

    @jax.jit
    def wide(params, sf, sb, d):
        rgb, alpha = jaxvr.preintegrate(eqx.combine(params, static), sf, sb, d, eps=1e-2)
        return jnp.concatenate([rgb, alpha[..., None]], axis=-1)

    _check(wide, (params, sf, sb, d), order=1)


def _frame(tf):
    t = tf.table()
    return t.domain, t.shape
