"""The measured contrast between the colour formulas (core issue: "measure, don't assert").

Five claims about Kraus's eps-ratio (paper Eq. 8, 11-12) against Engel's colour (Eq. 6), the
exact integral (Eq. 1-2) and the literal formula, each measured here:

  (a) as d -> inf the kraus colour stays <= 1 with a bounded gradient w.r.t. the table, while
      Engel's value and gradient grow in proportion to d;
  (b) where Delta T = 0 the ratio with eps = 0 is NaN in value and gradient, kraus with eps > 0
      is finite (jaxvr's means-based eps = 0 and Eq. 8 taken literally, |dK| / |dT|);
  (c) as Delta s -> 0 every formula keeps bounded gradients with linear lookups; with nearest
      lookups only with min_texel=True;
  (d) the price of eps: the kraus colour's gradient w.r.t. tau fades once the box's mean tau
      falls below eps * tau_scale, and how jaxvr avoids a dead start;
  (e) float32: alpha as -expm1(-x) against 1 - exp(-x).

Every function returns plain numbers; `tests/test_stability.py` calls them (at small sizes) and
asserts the claims that hold, with thresholds from these measurements.

Run: python experiments/contrast.py   (prints the tables, writes docs/numerics-contrast.md)
"""

import pathlib
import sys

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import jaxvr  # noqa: E402
from jaxvr import Grid, TFTable, box_integral, color_from_means, preintegrate  # noqa: E402

F64, F32 = jnp.float64, jnp.float32
DOC = pathlib.Path(__file__).resolve().parent.parent / "docs" / "numerics-contrast.md"


def _table(tau, colour, dtype=F64) -> TFTable:
    tau = jnp.asarray(tau, dtype)
    return TFTable(tau, tau[..., None] * jnp.asarray(colour, dtype), ((0.0, 1.0),))


_CACHE: dict = {}


def _cached(key, build):
    """One jitted function per configuration, so loops over data reuse the compile."""
    if key not in _CACHE:
        _CACHE[key] = build()
    return _CACHE[key]


def _segment_grads(formula, domain, **kw):
    """Jitted `(tau, tau_c, s_front (n, 1), s_back, d) -> (rgb (n, 3), |grad_table| (n,),
    |grad_s| (n,))`: per segment, the colour and the gradient norms of `sum(rgb) + alpha` (or of
    `sum(rgb)` alone with `colour_only=True`) w.r.t. the table `(tau, tau c)` and w.r.t.
    `(s_front, s_back)`."""
    colour_only = kw.pop("colour_only", False)

    def build():
        def out(tau, tau_c, sf, sb, d):
            rgb, alpha = preintegrate(TFTable(tau, tau_c, domain), sf[None], sb[None], d,
                                      formula=formula, **kw)
            return rgb[0], jnp.sum(rgb) + (0.0 if colour_only else jnp.sum(alpha))

        def one(tau, tau_c, sf, sb, d):
            g = jax.grad(lambda *a: out(*a)[1], argnums=(0, 1, 2, 3))(tau, tau_c, sf, sb, d)
            norm = lambda *xs: jnp.sqrt(sum(jnp.sum(x**2) for x in xs))  # noqa: E731
            return out(tau, tau_c, sf, sb, d)[0], norm(g[0], g[1]), norm(g[2], g[3])

        return jax.jit(jax.vmap(one, in_axes=(None, None, 0, 0, None)))

    key = ("seg", formula, domain, colour_only, tuple(sorted(kw.items())))
    return _cached(key, build)


# --------------------------------------------------------------------------------------------
# (a) d -> infinity
# --------------------------------------------------------------------------------------------


def measure_large_d(n_seg=256, bins=64, ds=(1.0, 1e2, 1e4), seed=0) -> list[dict]:
    """A 64-bin table, tau in [0.1, 2], colours in [0, 1], random segments, linear lookups."""
    rng = np.random.default_rng(seed)
    table = _table(rng.uniform(0.1, 2.0, bins), rng.uniform(0, 1, (bins, 3)))
    sf = jnp.asarray(rng.uniform(0, 1, (n_seg, 1)))
    sb = jnp.asarray(rng.uniform(0, 1, (n_seg, 1)))
    rows = []
    for formula in jaxvr.FORMULAS:
        f = _segment_grads(formula, table.domain, colour_only=True)
        for d in ds:
            rgb, gnorm, _ = f(table.tau, table.tau_c, sf, sb, jnp.asarray(d))
            rows.append({"formula": formula, "d": d, "max_colour": float(jnp.max(rgb)),
                         "max_grad": float(jnp.max(gnorm)),
                         "median_grad": float(jnp.median(gnorm))})
    return rows


# --------------------------------------------------------------------------------------------
# (b) Delta T = 0
# --------------------------------------------------------------------------------------------


def _literal_eq8(table, sf, sb, d, eps):
    """Eq. 8 as written: `alpha * |Delta K| / (|Delta T| + eps)` with `Delta T`, `Delta K` the
    integrals (not means) between the two values, `alpha = 1 - exp(-d Delta T / Delta s)`."""
    it = jaxvr.integral_table(table)
    lo, hi = jnp.minimum(sf, sb), jnp.maximum(sf, sb)
    delta = box_integral(it, lo, hi)  # bin units
    ds = (it.to_bins(hi) - it.to_bins(lo))[..., 0]
    dt, dk = jnp.abs(delta[..., 0]), jnp.abs(delta[..., 1:])
    alpha = -jnp.expm1(-d * dt / ds)
    return alpha[..., None] * dk / (dt + eps)[..., None]


def measure_empty(seed=0) -> list[dict]:
    """Bins 0..31 empty, 32..63 tau in [0.5, 2]. Cases: a box inside the empty half, and a
    zero-width segment (s_front == s_back) inside the filled half. For each: value and gradient
    (w.r.t. the table) of jaxvr kraus at eps = 1e-10 and eps = 0, and of literal Eq. 8 at
    eps = 1e-10 (absolute) and eps = 0."""
    rng = np.random.default_rng(seed)
    tau = np.concatenate([np.zeros(32), rng.uniform(0.5, 2.0, 32)])
    colour = rng.uniform(0, 1, (64, 3))
    cases = {"empty box [0.1, 0.3]": (0.1, 0.3), "zero width at s = 0.7 (filled)": (0.7, 0.7)}
    t = _table(tau, colour)
    rows = []
    for method, eps in (("jaxvr kraus", 1e-10), ("jaxvr kraus", 0.0),
                        ("literal Eq. 8", 1e-10), ("literal Eq. 8", 0.0)):
        def f(tau, tau_c, sf, sb, method=method, eps=eps):
            t = TFTable(tau, tau_c, ((0.0, 1.0),))
            d = jnp.ones(sf.shape[:-1], sf.dtype)
            if method == "jaxvr kraus":
                return preintegrate(t, sf, sb, d, eps=eps)[0]
            return _literal_eq8(t, sf, sb, d, eps)

        def value_and_table_grad(*args, f=f):
            return f(*args), jax.grad(lambda *xs: jnp.sum(f(*xs)), argnums=(0, 1))(*args)

        both = jax.jit(value_and_table_grad)
        for case, (a, b) in cases.items():
            val, g = both(t.tau, t.tau_c, jnp.asarray([[a]]), jnp.asarray([[b]]))
            rows.append({"case": case, "method": method, "eps": eps,
                         "value_finite": bool(jnp.all(jnp.isfinite(val))),
                         "grad_finite": bool(all(jnp.all(jnp.isfinite(x)) for x in g)),
                         "value": float(jnp.max(val))})
    return rows


# --------------------------------------------------------------------------------------------
# (c) Delta s -> 0
# --------------------------------------------------------------------------------------------


# Where a thin segment sits, in bins from a bin's low edge: inside a bin, on a bin boundary
# (a jump of tau), and on a half-texel point (where nearest lookups round corners apart).
PLACEMENTS = {"inside": 0.3, "boundary": 0.0, "half-texel": 0.5}
THIN_CONFIGS = (("kraus", "linear", True), ("engel", "linear", True), ("exact", "linear", True),
                ("kraus", "nearest", True), ("engel", "nearest", True),
                ("kraus", "nearest", False), ("engel", "nearest", False))


def measure_thin(n_seg=64, bins=64, widths=(1e-1, 1e-2, 1e-4, 1e-8, 0.0), configs=THIN_CONFIGS,
                 seed=0) -> list[dict]:
    """Segments of width `w` bins (64 bins on [0, 1], tau in [0.1, 2], d = 1) at each of
    `PLACEMENTS`. Per formula and lookup: the largest gradient norm of `sum(rgb) + alpha` w.r.t.
    the table and w.r.t. (s_front, s_back), and the range of the ratio of the box mean tau to
    the true (linear) mean."""
    rng = np.random.default_rng(seed)
    table = _table(rng.uniform(0.1, 2.0, bins), rng.uniform(0, 1, (bins, 3)))
    it = jaxvr.integral_table(table)
    k = rng.integers(1, bins - 1, n_seg).astype(float)
    rows = []
    for where, offset in PLACEMENTS.items():
        for w in widths:
            centre = (k + offset) / bins
            sf = jnp.asarray(centre - 0.5 * w / bins)[:, None]
            sb = jnp.asarray(centre + 0.5 * w / bins)[:, None]
            true_mean = jaxvr.box_mean(it, sf, sb)[:, 0]
            for formula, lookup, min_texel in configs:
                f = _segment_grads(formula, table.domain, lookup=lookup, min_texel=min_texel)
                _, gt, gs = f(table.tau, table.tau_c, sf, sb, jnp.asarray(1.0))
                if formula == "exact":
                    ratio = jnp.ones_like(true_mean)
                else:
                    mean = jaxvr.box_mean(it, sf, sb, lookup=lookup, min_texel=min_texel)[:, 0]
                    ratio = mean / true_mean
                rows.append({"where": where, "width_bins": w, "formula": formula,
                             "lookup": lookup + ("" if min_texel else " (min_texel=False)"),
                             "max_grad_table": float(jnp.max(gt)),
                             "max_grad_s": float(jnp.max(gs)),
                             "mean_ratio_min": float(jnp.min(ratio)),
                             "mean_ratio_max": float(jnp.max(ratio)),
                             "finite": bool(jnp.all(jnp.isfinite(gt)) & jnp.all(jnp.isfinite(gs)))})
    return rows


# --------------------------------------------------------------------------------------------
# (d) the price of eps
# --------------------------------------------------------------------------------------------


def _tau_slope(tf_tau, colour, box, formula, *, d=1.0, eps_abs=None, bins=None):
    """d(colour channel 0)/d(tau of the `bins` marked 1, together), at a box `(lo, hi)`;
    jaxvr's relative eps (1e-10), or the absolute `eps_abs` through `color_from_means`."""

    def build():
        def slope(tau0, under, colour, lo, hi, d):
            def c0(h):
                t = _table(tau0 + h * under, colour)
                if eps_abs is None:
                    return preintegrate(t, lo, hi, d, formula=formula)[0][0, 0]
                mean = jaxvr.box_mean(t, lo, hi)
                return color_from_means(mean, d[None], eps_abs=eps_abs)[0][0, 0]

            return jax.grad(c0)(jnp.zeros((), tau0.dtype))

        return jax.jit(slope)

    f = _cached(("slope", formula, eps_abs), build)
    return float(f(jnp.asarray(tf_tau, F64), jnp.asarray(bins, F64), jnp.asarray(colour, F64),
                   jnp.asarray([[box[0]]]), jnp.asarray([[box[1]]]), jnp.asarray(d, F64)))


def measure_eps_price(bins=64) -> dict:
    """A table with tau = 1 everywhere (so tau_scale = 1) except bins 10..19 at `t`; the box
    [10.2, 19.8] bins lies in that region; colour 0.7 in channel 0; d = 1. The slope of kraus's
    colour w.r.t. the region's tau against Engel's, for t from 1e-6 to 0. Then the dead-start
    cases: a softplus Grid made from an all-zero table, and bounded tables uniformly at 1e-9 and
    1e-11, with jaxvr's relative eps and with an absolute eps = 1e-10."""
    colour = np.full((bins, 3), 0.7)
    region = np.zeros(bins)
    region[10:20] = 1.0
    box = (10.2 / bins, 19.8 / bins)
    fade = []
    for t in (1e-6, 1e-8, 1e-9, 1e-10, 1e-11, 1e-12, 0.0):
        tau = np.where(region > 0, t, 1.0)
        k = _tau_slope(tau, colour, box, "kraus", bins=region)
        e = _tau_slope(tau, colour, box, "engel", bins=region)
        fade.append({"region_tau": t, "kraus_slope": k, "engel_slope": e, "ratio": k / e})
    floor = Grid.from_table(np.zeros(bins), colour, domain=[(0.0, 1.0)], dtype=F64)
    floor_tau = np.asarray(floor.table().tau)
    everywhere = np.ones(bins)
    dead = []
    for name, tau in (("softplus Grid from all-zero (floor 1e-6)", floor_tau),
                      ("bounded, uniform 1e-9", np.full(bins, 1e-9)),
                      ("bounded, uniform 1e-11", np.full(bins, 1e-11))):
        k = _tau_slope(tau, colour, box, "kraus", bins=everywhere)
        e = _tau_slope(tau, colour, box, "engel", bins=everywhere)
        a = _tau_slope(tau, colour, box, "kraus", bins=everywhere, eps_abs=1e-10)
        dead.append({"table": name, "min_tau": float(tau.min()), "ratio_relative_eps": k / e,
                     "ratio_absolute_eps": a / e})
    zero = _tau_slope(np.zeros(bins), colour, box, "kraus", bins=everywhere)
    return {"fade": fade, "dead_start": dead, "all_zero_bounded_slope": zero}


# --------------------------------------------------------------------------------------------
# (e) float32 alpha
# --------------------------------------------------------------------------------------------


def measure_float32(n_seg=256, bins=64, seed=0) -> dict:
    """Where float32 `1 - exp(-x)` becomes 0 (and its relative error above that), against
    `-expm1(-x)`; then jaxvr's float32 kraus colour at tau in [0.5e-6, 2e-6], d = 0.01 against
    float64, and what the colour would be with alpha = 1 - exp(-x) in float32."""
    x = jnp.logspace(-10, -5, 5001, dtype=F64)
    x32 = x.astype(F32)
    naive = 1.0 - jnp.exp(-x32)
    good = -jnp.expm1(-x32)
    true = -jnp.expm1(-x)
    zero = np.asarray(naive == 0)
    last_zero = float(x[zero].max()) if zero.any() else 0.0
    first_nonzero = float(x[~zero].min())
    rel = lambda a: np.asarray(jnp.abs(a.astype(F64) - true) / true)  # noqa: E731
    band = np.asarray((x > 1e-7) & (x < 1e-5))

    rng = np.random.default_rng(seed)
    # Inputs rounded to float32 first, so float64 sees the same numbers and the difference is
    # float32 arithmetic alone.
    r32 = lambda *shape_lo_hi: rng.uniform(*shape_lo_hi).astype(np.float32).astype(float)  # noqa: E731
    tau = r32(0.5e-6, 2e-6, bins)
    colour = r32(0.1, 1.0, (bins, 3))
    sf, sb = r32(0, 1, (n_seg, 1)), r32(0, 1, (n_seg, 1))
    out = {}
    for dt in (F32, F64):
        t = _table(tau, colour, dt)
        rgb, alpha = preintegrate(t, jnp.asarray(sf, dt), jnp.asarray(sb, dt), 0.01)
        out[dt] = (np.asarray(rgb, np.float64), np.asarray(alpha, np.float64))
    rgb32, rgb64 = out[F32][0], out[F64][0]
    t32 = _table(tau, colour, F32)
    mean = jaxvr.box_mean(t32, jnp.asarray(sf, F32), jnp.asarray(sb, F32))
    naive_alpha = 1.0 - jnp.exp(-jnp.asarray(0.01, F32) * mean[:, 0])
    naive_rgb = naive_alpha[:, None] * mean[:, 1:] / (mean[:, :1] + 1e-10 * 2e-6)
    return {
        "last_x_naive_zero": last_zero,
        "first_x_naive_nonzero": first_nonzero,
        "naive_max_rel_err_1e-7_1e-5": float(rel(naive)[band].max()),
        "expm1_max_rel_err_1e-10_1e-5": float(rel(good).max()),
        "kraus32_min_colour": float(rgb32.min()),
        "kraus32_vs_64_max_rel": float(np.max(np.abs(rgb32 - rgb64) / rgb64)),
        "alpha32_vs_64_max_rel": float(np.max(np.abs(out[F32][1] - out[F64][1]) / out[F64][1])),
        "naive32_max_colour": float(np.asarray(naive_rgb).max()),
        "optical_depth": float(0.01 * tau.max()),
    }


# --------------------------------------------------------------------------------------------
# Report
# --------------------------------------------------------------------------------------------


def _md_table(rows, cols, fmt=None):
    fmt = fmt or {}
    head = "| " + " | ".join(cols) + " |\n|" + "|".join("---" for _ in cols) + "|\n"
    body = ""
    for r in rows:
        cells = []
        for c in cols:
            v = r[c]
            cells.append(fmt.get(c, "{:.3g}").format(v) if isinstance(v, float) else str(v))
        body += "| " + " | ".join(cells) + " |\n"
    return head + body


def _pivot(rows, key):
    """Rows (placement, formula/lookup) x columns (widths) of `key` (or a min..max range)."""
    widths = sorted({r["width_bins"] for r in rows}, reverse=True)
    groups = {}
    for r in rows:
        cell = (f"{r['mean_ratio_min']:.3g}..{r['mean_ratio_max']:.3g}" if key == "mean_ratio"
                else f"{r[key]:.3g}")
        groups.setdefault((r["where"], f"{r['formula']} {r['lookup']}"), {})[r["width_bins"]] = cell
    head = "| where | formula, lookup | " + " | ".join(f"w={w:g}" for w in widths) + " |\n"
    head += "|---|---|" + "|".join("---" for _ in widths) + "|\n"
    return head + "".join(f"| {w} | {f} | " + " | ".join(v[x] for x in widths) + " |\n"
                          for (w, f), v in groups.items())


def report() -> str:
    a = measure_large_d()
    b = measure_empty()
    c = measure_thin()
    d = measure_eps_price()
    e = measure_float32()
    out = ["# Numerics: measured contrast between the colour formulas\n",
           "Written by `python experiments/contrast.py` (float64 unless stated; "
           f"jax {jax.__version__}, CPU). `tests/test_stability.py` asserts each claim that "
           "holds, with thresholds set from these numbers.\n"]

    def grad_ratio(formula):
        g = {r["d"]: r for r in a if r["formula"] == formula}
        return g[1e4]["max_grad"] / g[1e2]["max_grad"], g[1e4]["max_colour"] / g[1e2][
            "max_colour"]

    kg, _ = grad_ratio("kraus")
    eg, ec = grad_ratio("engel")
    out += ["## (a) d -> infinity\n",
            "64-bin table, tau in [0.1, 2], 256 random segments, linear lookups. `max_grad`: "
            "largest norm over segments of d(sum rgb)/d(tau, tau c).\n",
            _md_table(a, ["formula", "d", "max_colour", "max_grad", "median_grad"]),
            f"\nFrom d = 1e2 to 1e4 Engel's largest colour grows x{ec:.4g} and its gradient "
            f"x{eg:.4g} (proportional to d); kraus's gradient changes x{kg:.4g} and its colour "
            "stays <= 1. The exact integral's colour stays <= 1 too; its gradient still grows "
            "between 1e2 and 1e4 (segments whose first piece is ever shorter reach optical depth "
            "~1 there) but is bounded by ~1/min(tau). **Holds.**\n"]
    out += ["## (b) Delta T = 0\n",
            "Bins 0..31 empty, 32..63 filled; d = 1. Gradient w.r.t. the table.\n",
            _md_table(b, ["case", "method", "eps", "value_finite", "grad_finite", "value"]),
            "\njaxvr adds eps to the *mean* extinction, so its eps = 0 is NaN (value and "
            "gradient) only where the box mean is 0, an empty box; with eps = 1e-10 it is "
            "finite there. Eq. 8 taken literally (integrals, |dK| / (|dT| + eps)) is NaN at "
            "eps = 0 in the empty box and finite with eps > 0 there, as the issue says; but it "
            "is also NaN for a zero-width segment in a *filled* region, whatever eps, because "
            "its alpha divides Delta T = 0 by Delta s = 0, where jaxvr's mean is the point "
            "value. **Holds**, and jaxvr's form also removes the Delta s = 0 NaN.\n"]
    out += ["## (c) Delta s -> 0\n",
            "64 bins, tau in [0.1, 2], d = 1; 64 segments of width w bins placed inside a bin "
            "(0.3 from its edge), on a bin boundary, or on a half-texel point. Largest gradient "
            "norm of sum(rgb) + alpha w.r.t. the table, then w.r.t. (s_front, s_back), then "
            "the range of box-mean tau / true mean tau.\n"]
    for key, title in (("max_grad_table", "|grad w.r.t. table|"), ("max_grad_s",
                                                                     "|grad w.r.t. s|"),
                       ("mean_ratio", "mean tau / true mean tau")):
        out += [f"\n{title}:\n", _pivot(c, key)]
    out += ["\nW.r.t. the table every formula's gradient stays bounded as w -> 0 with linear "
            "lookups, and with nearest lookups with `min_texel=True`. Without it the mean tau "
            "is 0 (both corners round to one texel corner: inside a bin, on a boundary) or one "
            "texel's integral over the width, x(1/w) (x2 only at w = 1/2; x1e8 at w = 1e-8) on "
            "a half-texel point: Engel's colour and gradient grow like 1/w; kraus's gradient "
            "stays bounded (its alpha saturates and its colour is a ratio) but its alpha is "
            "wrong (1 instead of ~d tau), and at w = 0 both give 0. **Holds for the table**, "
            "in the sense that only min_texel=True gives bounded gradients *and* right values "
            "for every formula. W.r.t. s the claim is **refuted** for every formula "
            "at a bin boundary: the mean over a width-w segment across a jump of tau moves at "
            "~jump/w per unit of s, which is the true derivative of the exact integral too, not "
            "a numerical artefact (inside a bin the s-gradient is exactly 0; nearest lookups "
            "are flat in s).\n"]
    out += ["## (d) The price of eps\n",
            "tau = 1 everywhere (tau_scale = 1) except the 10 bins under the box at "
            "`region_tau`; colour 0.7; d = 1. Slope of the colour w.r.t. the region's tau.\n",
            _md_table(d["fade"], ["region_tau", "kraus_slope", "engel_slope", "ratio"]),
            "\nKraus's slope is Engel's times (m^2 + 2 m eps)/(m + eps)^2 for box mean tau m: "
            "it fades once m falls below eps * tau_scale = 1e-10 and is exactly 0 at m = 0. "
            "**Holds.** The dead start, and how jaxvr avoids it:\n",
            _md_table(d["dead_start"], ["table", "min_tau", "ratio_relative_eps",
                                        "ratio_absolute_eps"]),
            f"\nAll-zero bounded table: kraus slope = {d['all_zero_bounded_slope']:.3g} "
            "(a true dead start; alpha's gradient is alive, so one step of a fit leaves it). "
            "A softplus Grid cannot be zero (from_table floors tau at 1e-6) and eps is "
            "relative to the table's largest tau, so a uniformly tiny table keeps Engel's "
            "slope; an absolute eps would kill it at 1e-11. **Holds.**\n"]
    out += ["## (e) float32 alpha\n",
            _md_table([e], ["last_x_naive_zero", "first_x_naive_nonzero",
                            "naive_max_rel_err_1e-7_1e-5", "expm1_max_rel_err_1e-10_1e-5"]),
            "\n", _md_table([e], ["optical_depth", "kraus32_min_colour", "kraus32_vs_64_max_rel",
                                  "alpha32_vs_64_max_rel", "naive32_max_colour"]),
            f"\nfloat32 `1 - exp(-x)` is exactly 0 for x <= {e['last_x_naive_zero']:.3g} (so "
            "the issue's 'below ~6e-8' is, on this CPU, below ~3e-8: exp(-x) rounds to 1 once "
            "x is under half an ulp of 1, 2^-25) and off by up to "
            f"{e['naive_max_rel_err_1e-7_1e-5']:.2g} relative between 1e-7 and 1e-5; "
            "`-expm1(-x)` is accurate throughout. jaxvr's float32 kraus colour at tau ~ 1e-6, "
            f"d = 0.01 (optical depth <= {e['optical_depth']:.2g}) is non-zero and within "
            f"{e['kraus32_vs_64_max_rel']:.2g} of float64, where 1 - exp(-x) gives colour "
            f"{e['naive32_max_colour']:.3g}. **Holds.**\n"]
    return "\n".join(out)


def main(argv=None) -> int:
    text = report()
    print(text)
    DOC.parent.mkdir(parents=True, exist_ok=True)
    DOC.write_text(text)
    print(f"wrote {DOC}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
