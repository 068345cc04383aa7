"""Kind `stability`: the numerics of pre-integration under extreme inputs (no rendering).

Probes (each one unit), float32 and float64 where it matters, values against the float64
`exact` closed form (paper Eq. 1-2), gradients (w.r.t. the TF table: `tau` and colour of a
bounded `Grid`) against float64 central finite differences along random directions, and
NaN/Inf counts of values and gradients:

- `eps`: the eps-ratio (Eq. 8) from `eps = 0` through `1e-2` on segments that cross empty and
  near-empty (tau = 1e-9) bins;
- `degenerate`: zero-length value ranges (s_f = s_b, inside a bin and on a bin boundary),
  |s_b - s_f| = 10^-k, d = 0, an all-zero TF, values outside the domain, zero-width 2-D boxes;
- `precision`: float32 against float64 for `kraus`, `engel`, `exact` on random segments;
- `table.<R>`: R x R tables (64^2 .. 2048^2): float32 box means from `integral_table` against
  float64, on random and on thin boxes, and the build time;
- `decades`: a homogeneous segment with tau and d each over 10^lo .. 10^hi (optical depth over
  twice as many decades): alpha and colour relative error in float32 against the closed form
  `alpha = 1 - exp(-tau d)`, `C = alpha c`, and d alpha / d tau against its closed form
  `d exp(-tau d)`.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxvr

from ..rundir import Table
from ._common import figure

F32, F64 = jnp.float32, jnp.float64


def _grid(tau, col, dt, domain=((0.0, 1.0),)):
    return jaxvr.Grid.from_table(jnp.asarray(tau, dt), jnp.asarray(col, dt),
                                 domain=list(domain), parameterization="bounded")


def _tf1d(rng, r=32):
    """A 1-D TF with an empty quarter, a near-empty (1e-9) quarter and a busy half."""
    tau = rng.uniform(1.0, 50.0, r)
    tau[: r // 4] = 0.0
    tau[r // 4: r // 2] = 1e-9
    return tau, rng.uniform(0.05, 0.95, (r, 3))


def _segments(rng, n, lo=0.0, hi=1.0, d_max=0.05):
    sf = rng.uniform(lo, hi, (n, 1))
    sb = rng.uniform(lo, hi, (n, 1))
    d = rng.uniform(1e-3, d_max, n)
    return sf, sb, d


def _pi(tf, sf, sb, d, dt, formula, eps):
    kw = {} if formula == "exact" else {"eps": eps}
    rgb, a = jaxvr.preintegrate(tf, jnp.asarray(sf, dt), jnp.asarray(sb, dt), jnp.asarray(d, dt),
                                formula=formula, **kw)
    return jnp.concatenate([rgb, a[..., None]], axis=-1)


def _loss_and_grad(tau, col, sf, sb, d, dt, formula, eps, w, domain=((0.0, 1.0),)):
    """Value `(n, 4)`, and the gradient of `sum(w * value)` w.r.t. (tau, colour)."""
    def loss(p):
        tf = jaxvr.Grid(p[0], p[1], tuple(tuple(x) for x in domain),
                        parameterization="bounded")
        return jnp.sum(jnp.asarray(w, dt) * _pi(tf, sf, sb, d, dt, formula, eps))
    p = (jnp.asarray(tau, dt), jnp.asarray(col, dt))
    val = _pi(_grid(tau, col, dt, domain), sf, sb, d, dt, formula, eps)
    return np.asarray(val, np.float64), jax.grad(loss)(p), loss


def _grad_fd_error(loss64, p64, grad, rng, step, k=3):
    """Max relative error of <grad, v> against central differences of `loss64` along `k`
    random *relative* directions `v = p * N(0, 1)` (float64): every parameter moves in
    proportion to itself, so zero extinctions stay zero and tiny ones stay positive."""
    worst = 0.0
    h = step
    for _ in range(k):
        v = tuple(x * jnp.asarray(rng.standard_normal(x.shape), F64) for x in p64)
        fp = float(loss64(tuple(x + h * u for x, u in zip(p64, v, strict=True))))
        fm = float(loss64(tuple(x - h * u for x, u in zip(p64, v, strict=True))))
        fd = (fp - fm) / (2 * h)
        ad = float(sum(jnp.sum(g.astype(F64) * u) for g, u in zip(grad, v, strict=True)))
        if not np.isfinite(ad):
            return float("nan")
        worst = max(worst, abs(ad - fd) / max(abs(fd), 1e-12))
    return worst


def _bad(x) -> int:
    return int(sum(np.sum(~np.isfinite(np.asarray(leaf)))
                   for leaf in jax.tree_util.tree_leaves(x)))


def run(ctx, cfg):
    s = cfg.stability
    with jax.enable_x64(True):
        eps_rows = ctx.unit("eps", lambda: _probe_eps(s))["rows"]
        deg_rows = ctx.unit("degenerate", lambda: _probe_degenerate(s))["rows"]
        prec_rows = ctx.unit("precision", lambda: _probe_precision(s))["rows"]
        table_rows = ctx.map_units([(f"table.{r}", (lambda r=r: _probe_table(s, r)))
                                    for r in s.table_sizes], desc="tables")
        dec = ctx.unit("decades", lambda: _probe_decades(s))
    _report(ctx, s, eps_rows, deg_rows, prec_rows, table_rows, dec)
    worst_nan = sum(r[-2] + r[-1] for r in deg_rows)
    return {"title": f"{cfg.run_name}: numerical stability",
            "summary": {"decades alpha max rel err (f32)": dec["alpha_max_rel"],
                        "decades colour max rel err (f32)": dec["colour_max_rel"],
                        "decades NaN/Inf (values, grads)": f"{dec['bad_values']}, "
                                                           f"{dec['bad_grads']}",
                        "degenerate cases NaN/Inf total": worst_nan}}


# ------------------------------------------------------------------------------ probes

def _probe_eps(s):
    rng = np.random.default_rng(s.seed)
    tau, col = _tf1d(rng)
    sf, sb, d = _segments(rng, s.n_segments)
    w = rng.uniform(0.5, 1.5, (s.n_segments, 4))
    exact, _, _ = _loss_and_grad(tau, col, sf, sb, d, F64, "exact", 0.0, w)
    rows = []
    for eps in s.eps:
        v64, g64, loss64 = _loss_and_grad(tau, col, sf, sb, d, F64, "kraus", eps, w)
        v32, g32, _ = _loss_and_grad(tau, col, sf, sb, d, F32, "kraus", eps, w)
        p64 = (jnp.asarray(tau, F64), jnp.asarray(col, F64))
        rows.append([eps, float(np.nanmax(np.abs(v64 - exact))),
                     float(np.nanmax(np.abs(v32 - exact))), _bad(v32) + _bad(v64),
                     _bad(g32) + _bad(g64),
                     _grad_fd_error(loss64, p64, g64, rng, s.fd_step)])
    return {"rows": rows}


def _probe_degenerate(s):
    rng = np.random.default_rng(s.seed + 1)
    tau, col = _tf1d(rng, 16)
    n = 8
    centre = (np.arange(n) + 0.5) / n * 0.5 + 0.5  # busy half, bin-interior values
    boundary = np.full(n, 10 / 16)
    dd = 0.01  # optical depths <= 0.5: the formulas' model error stays small
    cases = [("s_f = s_b inside a bin", centre, centre, dd),
             ("s_f = s_b on a bin boundary", boundary, boundary, dd)]
    for k in (2, 4, 8, 12):
        cases.append((f"|s_b - s_f| = 1e-{k}", centre, centre + 10.0**-k, dd))
    cases += [("d = 0", centre, centre[::-1], 0.0),
              ("values outside the domain", centre - 2.0, centre + 3.0, dd),
              ("s_f = s_b in the empty quarter", np.full(n, 0.1), np.full(n, 0.1), dd),
              ("in the 1e-9 quarter", np.full(n, 0.3), np.full(n, 0.31), dd)]
    rows = []
    w = rng.uniform(0.5, 1.5, (n, 4))
    for name, a, b, length in cases:
        sf, sb, d = a[:, None], b[:, None], np.full(n, length)
        exact, _, _ = _loss_and_grad(tau, col, sf, sb, d, F64, "exact", 0.0, w)
        errs, bad_v, bad_g = [], 0, 0
        for formula in ("kraus", "engel", "exact"):
            for dt in (F32, F64):
                v, g, _ = _loss_and_grad(tau, col, sf, sb, d, dt, formula, 1e-10, w)
                bad_v += _bad(v)
                bad_g += _bad(g)
                if dt == F32 and formula == "kraus":
                    errs.append(float(np.nanmax(np.abs(v - exact))))
                if dt == F32 and formula == "exact":
                    errs.append(float(np.nanmax(np.abs(v - exact))))
        rows.append([name, *errs, bad_v, bad_g])
    # all-zero TF and a zero-width 2-D box
    z = np.zeros(16)
    sf, sb, d = centre[:, None], centre[::-1, None], np.full(n, dd)
    errs, bad_v, bad_g = [], 0, 0
    for formula in ("kraus", "exact"):
        v, g, _ = _loss_and_grad(z, col, sf, sb, d, F32, formula, 1e-10, w)
        errs.append(float(np.max(np.abs(v))))
        bad_v += _bad(v)
        bad_g += _bad(g)
    rows.append(["all-zero TF", *errs, bad_v, bad_g])
    tau2 = rng.uniform(0, 20, (8, 8))
    col2 = rng.uniform(0.1, 0.9, (8, 8, 3))
    pts = rng.uniform(0, 1, (n, 2))
    for name, hi in (("2-D box of zero width", pts), ("2-D box, one axis zero width",
                                                      pts + np.array([0.2, 0.0]))):
        dom = ((0.0, 1.0), (0.0, 1.0))
        exact, _, _ = _loss_and_grad(tau2, col2, pts, hi, d, F64, "exact", 0.0, w, dom)
        v, g, _ = _loss_and_grad(tau2, col2, pts, hi, d, F32, "kraus", 1e-10, w, dom)
        ve, ge, _ = _loss_and_grad(tau2, col2, pts, hi, d, F32, "exact", 0.0, w, dom)
        rows.append([name, float(np.max(np.abs(v - exact))), float(np.max(np.abs(ve - exact))),
                     _bad(v) + _bad(ve), _bad(g) + _bad(ge)])
    return {"rows": rows}


def _probe_precision(s):
    rng = np.random.default_rng(s.seed + 2)
    tau, col = _tf1d(rng, 64)
    sf, sb, d = _segments(rng, s.n_segments)
    w = np.ones((s.n_segments, 4))
    rows = []
    for formula in ("kraus", "engel", "exact"):
        v64, _, _ = _loss_and_grad(tau, col, sf, sb, d, F64, formula, 1e-10, w)
        v32, g32, _ = _loss_and_grad(tau, col, sf, sb, d, F32, formula, 1e-10, w)
        ex, _, _ = _loss_and_grad(tau, col, sf, sb, d, F64, "exact", 0.0, w)
        rows.append([formula, float(np.max(np.abs(v32 - v64))), float(np.max(np.abs(v64 - ex))),
                     _bad(v32), _bad(g32)])
    return {"rows": rows}


def _probe_table(s, r):
    rng = np.random.default_rng(s.seed + 3 + r)
    tau = rng.uniform(0, 1e3, (r, r))
    col = rng.uniform(0, 1, (r, r, 3))
    dom = [(0.0, 1.0), (0.0, 1.0)]
    tf32 = jaxvr.TFTable(jnp.asarray(tau, F32), jnp.asarray(tau[..., None] * col, F32), dom)
    build_fn = jax.jit(jaxvr.integral_table)
    jax.block_until_ready(build_fn(tf32).prefix)  # compile
    t0 = time.perf_counter()
    t32 = jax.block_until_ready(build_fn(tf32))
    build = time.perf_counter() - t0
    t64 = jaxvr.integral_table(jaxvr.TFTable(jnp.asarray(tau, F64),
                                             jnp.asarray(tau[..., None] * col, F64), dom))
    n = 4096
    lo = rng.uniform(0, 1, (n, 2))
    hi = np.clip(lo + rng.uniform(0, 0.5, (n, 2)), 0, 1)
    thin = np.clip(lo + rng.uniform(0, 0.01, (n, 2)) / r, 0, 1)
    out = {"r": r, "build_s": build}
    for name, h in (("random", hi), ("thin", thin)):
        m32 = np.asarray(jaxvr.box_mean(t32, jnp.asarray(lo, F32), jnp.asarray(h, F32)),
                         np.float64)
        # float64 truth at the float32-rounded box corners (the error of the table, not of
        # rounding the query)
        m64 = np.asarray(jaxvr.box_mean(t64, jnp.asarray(lo.astype(np.float32), F64),
                                        jnp.asarray(h.astype(np.float32), F64)))
        out[f"{name}_max_rel"] = float(np.max(np.abs(m32 - m64)) / 1e3)
        out[f"{name}_bad"] = _bad(m32)
    return out


def _probe_decades(s):
    ks = np.arange(s.decade_lo * s.points_per_decade, s.decade_hi * s.points_per_decade + 1)
    vals = 10.0 ** (ks / s.points_per_decade)
    tt, dd = np.meshgrid(vals, vals, indexing="ij")  # tau rows, d columns
    c = np.array([0.8, 0.5, 0.2])
    x = tt * dd
    alpha = -np.expm1(-x)
    dalpha = dd * np.exp(-x)  # d alpha / d tau
    out = {"tau": vals.tolist(), "d": vals.tolist()}
    for dt, name in ((F32, "f32"), (F64, "f64")):
        def f(tau_scalar, d, dt=dt):
            tf = jaxvr.Grid(jnp.reshape(tau_scalar, (1,)), jnp.asarray([c], dt), ((0.0, 1.0),),
                            parameterization="bounded")
            rgb, a = jaxvr.preintegrate(tf, jnp.asarray([0.5], dt), jnp.asarray([0.5], dt),
                                        d, formula="kraus")
            return a, rgb
        taus = jnp.asarray(tt.ravel(), dt)
        ds = jnp.asarray(dd.ravel(), dt)
        a, rgb = jax.vmap(f)(taus, ds)
        ga = jax.vmap(jax.grad(lambda t, d: f(t, d)[0]))(taus, ds)
        a = np.asarray(a, np.float64).reshape(tt.shape)
        rgb = np.asarray(rgb, np.float64).reshape(*tt.shape, 3)
        ga = np.asarray(ga, np.float64).reshape(tt.shape)
        with np.errstate(divide="ignore", invalid="ignore"):
            ea = np.abs(a - alpha) / np.maximum(alpha, 1e-300)
            ec = np.max(np.abs(rgb - alpha[..., None] * c) / np.maximum(alpha[..., None] * c,
                                                                        1e-300), axis=-1)
            eg = np.abs(ga - dalpha) / np.maximum(np.abs(dalpha), 1e-300)
        out[f"{name}_alpha_rel"] = ea.tolist()
        out[f"{name}_colour_rel"] = ec.tolist()
        out[f"{name}_grad_rel"] = eg.tolist()
        out[f"{name}_bad"] = [_bad(a) + _bad(rgb), _bad(ga)]
    f32a = np.asarray(out["f32_alpha_rel"])
    out["alpha_max_rel"] = float(np.nanmax(f32a))
    out["colour_max_rel"] = float(np.nanmax(np.asarray(out["f32_colour_rel"])))
    # where alpha underflows in float32 (x < 1e-38 or so) the relative error is 1: report the
    # grad error only where d alpha / d tau is representable in float32
    g = np.asarray(out["f32_grad_rel"])
    ok = (dalpha > 1e-30) & (dalpha < 1e30)
    out["grad_max_rel"] = float(np.nanmax(np.where(ok, g, 0.0)))
    for name in ("f32", "f64"):  # the smallest optical depth where d alpha / d tau is off
        g = np.asarray(out[f"{name}_grad_rel"])
        wrong = x[~(g <= 1e-2)]
        out[f"{name}_grad_fails_at"] = float(wrong.min()) if wrong.size else None
    out["bad_values"] = out["f32_bad"][0] + out["f64_bad"][0]
    out["bad_grads"] = out["f32_bad"][1] + out["f64_bad"][1]
    return out


# ------------------------------------------------------------------------------ report

def _report(ctx, s, eps_rows, deg_rows, prec_rows, table_rows, dec):
    ctx.add_table(Table(
        "eps", "The eps-ratio (Eq. 8) on segments crossing empty (tau = 0) and 1e-9 bins",
        ["eps", "max |err| vs exact (f64)", "max |err| vs exact (f32)", "NaN/Inf values",
         "NaN/Inf grads", "grad rel err vs FD (f64)"], eps_rows,
        note=f"{s.n_segments} random segments, d in [1e-3, 0.05]; errors on RGBA include the "
             "formula's own model error (no self-attenuation inside a segment). eps = 0: "
             "0/0 where a segment lies in empty bins. The FD column sees eps_abs = eps max(tau) "
             "change with tau, which the library's gradient stops (stop_gradient): that is "
             "the large error at eps = 1e-2."),
        headline=True)
    ctx.add_table(Table(
        "degenerate", "Degenerate segments and boxes (float32 unless noted)",
        ["case", "kraus max |err| vs exact", "exact (f32) max |err| vs exact (f64)",
         "NaN/Inf values", "NaN/Inf grads"], deg_rows,
        note="NaN/Inf counted over kraus, engel, exact in float32 and float64; all-zero TF: "
             "max |value| (must be 0)."), headline=True)
    ctx.add_table(Table(
        "precision", "float32 against float64",
        ["formula", "max |f32 - f64|", "max |f64 - exact|", "NaN/Inf values (f32)",
         "NaN/Inf grads (f32)"], prec_rows))
    ctx.add_table(Table(
        "tables", "Integral tables R x R, float32 box means against float64 (relative to "
                  "max tau)",
        ["R", "build (s, f32)", "random boxes", "thin boxes (0.01 bin)", "NaN/Inf"],
        [[r["r"], r["build_s"], r["random_max_rel"], r["thin_max_rel"],
          r["random_bad"] + r["thin_bad"]] for r in table_rows],
        fmt={"build (s, f32)": ".3f"}), headline=True)
    v = np.asarray(dec["tau"])
    ctx.add_table(Table(
        "decades", f"tau and d over 10^{s.decade_lo}..10^{s.decade_hi} ({len(v)}^2 points): "
                   "max relative error",
        ["dtype", "alpha", "colour", "d alpha / d tau", "grad off (> 1%) from tau d =",
         "NaN/Inf values", "NaN/Inf grads"],
        [[name, float(np.nanmax(np.asarray(dec[f"{name}_alpha_rel"]))),
          float(np.nanmax(np.asarray(dec[f"{name}_colour_rel"]))),
          float(np.nanmax(np.asarray(dec[f"{name}_grad_rel"]))),
          dec[f"{name}_grad_fails_at"], *dec[f"{name}_bad"]]
         for name in ("f32", "f64")],
        note="against alpha = -expm1(-tau d), C = alpha c, d alpha/d tau = d exp(-tau d). "
             "A relative gradient error of 1 is a gradient of 0 where the true one is "
             "representable: JAX differentiates expm1 as expm1(x) + 1, which cancels to 0 "
             "for optical depths above ~17 (float32) / ~37 (float64)."),
        headline=True)

    # plots
    fig = figure()
    ax = fig.add_subplot()
    e = [max(r[0], 1e-16) for r in eps_rows]
    ax.loglog(e, [max(r[1], 1e-17) for r in eps_rows], "o-", label="value err f64")
    ax.loglog(e, [max(r[2], 1e-17) for r in eps_rows], "s-", label="value err f32")
    ax.loglog(e, [max(r[5], 1e-17) if np.isfinite(r[5]) else 1e2 for r in eps_rows], "^--",
              label="grad rel err vs FD (f64; 1e2 = NaN)")
    ax.set_xlabel("eps (0 plotted at 1e-16)")
    ax.set_ylabel("error")
    ax.legend(fontsize=7)
    ctx.save_plot("eps", fig, title="eps sweep")

    fig = figure(figsize=(10, 3.4))
    axes = fig.subplots(1, 3)
    ext = [np.log10(v[0]), np.log10(v[-1]), np.log10(v[0]), np.log10(v[-1])]
    for ax, key, title in zip(axes, ("f32_alpha_rel", "f32_colour_rel", "f32_grad_rel"),
                              ("alpha", "colour", "d alpha / d tau"), strict=True):
        z = np.log10(np.maximum(np.nan_to_num(np.asarray(dec[key]), nan=1.0), 1e-17))
        im = ax.imshow(z, origin="lower", extent=ext, vmin=-17, vmax=0, cmap="viridis",
                       aspect="auto")
        ax.set_xlabel("log10 d")
        ax.set_ylabel("log10 tau")
        ax.set_title(f"float32 {title}: log10 rel err", fontsize=8)
    fig.colorbar(im, ax=axes.tolist(), shrink=0.8)
    ctx.save_plot("decades", fig, title="tau x d over 12 decades (float32)")

    fig = figure()
    ax = fig.add_subplot()
    rs = [r["r"] for r in table_rows]
    ax.loglog(rs, [max(r["random_max_rel"], 1e-12) for r in table_rows], "o-", label="random")
    ax.loglog(rs, [max(r["thin_max_rel"], 1e-12) for r in table_rows], "s-", label="thin")
    ax.set_xlabel("R (table R x R)")
    ax.set_ylabel("max |f32 - f64| / max tau")
    ax.legend()
    ctx.save_plot("tables", fig, title="table size vs float32 error")
