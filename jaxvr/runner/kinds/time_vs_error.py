"""Kind `time_vs_error`: how much time each method needs to reach an error, against peers.

For each scene: the float64 reference (`render_reference`, the TF tabulated at the scene's
`tf_resolution`), then every method x formula x lookup x TF resolution x slice count, and every
available peer x TF resolution x slice count, each one unit: its image, RMSE / max abs / PSNR
against the reference, and its time (median of `repeats` calls after the first, each waited
for with `block_until_ready`; compile time = first call minus that, reported apart).
Methods use the scene's TF box-averaged to `tf_resolutions` bins per axis, with view-aligned
and/or object-aligned (shear-warp, `slicings`, `oversample`) slices, and each combination of
`empty_tolerances` x `early_terminations` (render's bounded skips; one family per nonzero
combination, labelled `empty<=t` / `stop@t`).

Outputs per scene: a Pareto plot (run time vs RMSE, log-log), the table of the time to reach
RMSE <= E for each method and peer with ratios to the plain JAX marcher and to the fastest, and
the table of all variants.

Peers are the modules of `jaxvr.peers`: `plain_jax`, `volpack` (a C harness built with gcc;
1-D TFs), `vtk_mappers` (`vtk_fixed_point`, VTK's CPU ray caster, 1-D TFs; `vtk_gpu`, VTK's GLSL
ray caster on Mesa llvmpipe, 1-D and 2-D TFs; both offscreen, optional extra `peers`; `vtk` in a
config means both). Each has `NAME`, optional `unavailable(ndim) -> reason | None`, and either
`make_renderer(volume, table, camera, n_slices) -> callable` (timed here) or
`measure(volume, table, camera, n_slices, repeats) -> (image, timing)` (times itself). A module
that holds several peers maps their names to such objects in a dict `PEERS`.
"""

from __future__ import annotations

import itertools
import math
import time

import numpy as np

import jaxvr
from jaxvr import peers as peers_package

from ...metrics import image_errors
from ..rundir import Table
from ..scenes import make_scene
from ._common import figure, timed, valid_combos


def family(r) -> str:
    if r.get("peer"):
        return r["peer"]
    f = "" if r["formula"] == "-" else f" {r['formula']}"
    lk = "" if r["lookup"] == "linear" else f" {r['lookup']}"
    sl = "" if r.get("slicing", "view") == "view" else f" [{r['slicing']}]"
    sk = "".join(f" {tag}{r[k]:g}" for k, tag in (("empty_tolerance", "empty<="),
                                                  ("early_termination", "stop@"))
                 if r.get(k))
    return f"{r['method']}{f}{lk}{sl}{sk}"


def run(ctx, cfg):
    t = cfg.time_vs_error
    peers = {}
    for name in peers_package.names(t.peers):
        mod = peers_package.load(name)
        if isinstance(mod, str):
            ctx.note(mod)
        else:
            peers[name] = mod
    all_rows, summary = [], {}
    names = [sc.name for sc in t.scenes]
    for i, sc in enumerate(t.scenes):
        key = sc.name if names.count(sc.name) == 1 else f"{sc.name}{i}"
        try:
            scene = make_scene(sc)
        except FileNotFoundError as err:
            ctx.note(f"scene {sc.name} skipped: {err}")
            continue
        rows = _scene(ctx, t, key, scene, peers)
        all_rows += rows
        summary.update(_summarise(ctx, t, key, scene, rows))
    ctx.add_table(Table(
        "all_variants", "All variants",
        ["scene", "method / peer", "TF bins", "slices", "RMSE", "max abs", "PSNR (dB)",
         "run (s)", "compile (s)", "NaN/Inf"],
        [[r["scene"], family(r), r["tf_resolution"], r["n_slices"], r["rmse"], r["max_abs"],
          r["psnr_db"], r["run_s"], r["compile_s"], r["non_finite"]] for r in all_rows],
        fmt={"PSNR (dB)": ".1f", "run (s)": ".4f", "compile (s)": ".2f"}))
    return {"title": f"{cfg.run_name}: time vs error", "summary": summary}


def _scene(ctx, t, key, scene, peers):

    def reference():
        t0 = time.perf_counter()
        ref = jaxvr.render_reference(scene.volume, scene.tf(), scene.camera,
                                     subpixels=t.reference_subpixels)
        return {"seconds": time.perf_counter() - t0, "_arrays": {f"{key}.reference": ref},
                "_images": {f"{key}.reference": ref}}

    ctx.unit(f"{key}.reference", reference)
    ref = ctx.load_array(f"{key}.reference")
    items = []
    for res in t.tf_resolutions:
        tf = scene.tf_box_mean(res)
        table = jaxvr.integral_table(tf)
        slicings = [("view", 1)] if "view" in t.slicings else []
        if "object" in t.slicings:
            if scene.camera.projection != "orthographic":
                ctx.note(f"object slicing skipped on {key}: it needs an orthographic camera")
            else:
                slicings += [("object", m) for m in t.oversample]
        for (m, f, lk) in valid_combos(t.methods, t.formulas, t.lookups):
            for sl, os_ in slicings:
                for et, stop in itertools.product(t.empty_tolerances, t.early_terminations):
                    for n in t.n_slices:
                        tag = "" if sl == "view" else f".object{os_}"
                        tag += f".empty{et:g}" if et else ""
                        tag += f".stop{stop:g}" if stop else ""
                        uid = f"{key}.{m}.{'none' if f == '-' else f}.{lk}{tag}.r{res}.s{n}"
                        items.append((uid, _method_unit(scene, table, ref, t.repeats, m, f, lk,
                                                        res, n, key, uid, sl, os_, et, stop)))
        for name, mod in peers.items():
            why = mod.unavailable(scene.ndim) if hasattr(mod, "unavailable") else None
            if why:
                ctx.note(f"peer {name} skipped on {key}: {why}")
                continue
            for n in t.n_slices:
                uid = f"{key}.{name}.r{res}.s{n}"
                items.append((uid, _peer_unit(scene, tf, ref, t.repeats, mod, name, res, n, key,
                                              uid)))
    rows = ctx.map_units(items, desc=f"time_vs_error {key}")
    n_max = max(t.n_slices)
    r_max = max(t.tf_resolutions)
    ctx.add_images(f"{scene.label}: reference and each method at {n_max} slices, "
                   f"{r_max} TF bins",
                   [(f"{key}.reference", "float64 reference")]
                   + [(r["image"], f"{family(r)}: RMSE {r['rmse']:.3g}, {r['run_s']:.3g} s")
                      for r in rows if r["n_slices"] == n_max and r["tf_resolution"] == r_max])
    return rows


def _method_unit(scene, table, ref, repeats, m, f, lk, res, n, key, uid, slicing="view",
                 oversample=1, empty_tolerance=0.0, early_termination=0.0):
    def unit():
        kw = {} if m == "post" else {"formula": f}
        if slicing == "object":
            kw.update(slicing="object", oversample=oversample)
        if empty_tolerance:
            kw["empty_tolerance"] = empty_tolerance
        if early_termination:
            kw["early_termination"] = early_termination
        img, tm = timed(lambda: jaxvr.render(scene.volume, table, scene.camera, method=m,
                                             n_slices=n, lookup=lk, **kw), repeats)
        img = np.asarray(img)
        return {"scene": key, "method": m, "formula": f, "lookup": lk, "peer": None,
                "slicing": slicing if slicing == "view" else f"object m{oversample}",
                "empty_tolerance": empty_tolerance, "early_termination": early_termination,
                "tf_resolution": res, "n_slices": n, **image_errors(img, ref), **tm, "image": uid,
                "_images": {uid: img}}
    return unit


def _peer_unit(scene, tf, ref, repeats, mod, name, res, n, key, uid):
    def unit():
        if hasattr(mod, "measure"):
            img, tm = mod.measure(scene.volume, tf, scene.camera, n, repeats)
        else:
            fn = mod.make_renderer(scene.volume, tf, scene.camera, n)
            img, tm = timed(fn, repeats)
        img = np.asarray(img)
        return {"scene": key, "method": None, "formula": None, "lookup": None, "peer": name,
                "tf_resolution": res, "n_slices": n, **image_errors(img, ref), **tm, "image": uid,
                "_images": {uid: img}}
    return unit


def time_to_error(rows, level):
    """The smallest run time among `rows` with RMSE <= `level` (None if none reaches it)."""
    ok = [r["run_s"] for r in rows if r["rmse"] <= level]
    return min(ok) if ok else None


def _summarise(ctx, t, key, scene, rows):
    fams = list(dict.fromkeys(family(r) for r in rows))
    by = {f: [r for r in rows if family(r) == f] for f in fams}
    # Pareto plot
    fig = figure(figsize=(6.4, 4.6))
    ax = fig.add_subplot()
    markers = "os^vD<>p*hX"
    for k, f in enumerate(fams):
        for res in t.tf_resolutions:
            rs = sorted((r for r in by[f] if r["tf_resolution"] == res),
                        key=lambda r: r["n_slices"])
            if not rs:
                continue
            lbl = f if len(t.tf_resolutions) == 1 else f"{f}, {res} bins"
            ax.loglog([r["run_s"] for r in rs], [max(r["rmse"], 1e-12) for r in rs],
                      marker=markers[k % len(markers)], linestyle="-" if not
                      by[f][0]["peer"] else "--", label=lbl, markersize=4)
    pts = sorted((r["run_s"], r["rmse"]) for r in rows)
    front, best = [], math.inf
    for x, y in pts:
        if y < best:
            front.append((x, y))
            best = y
    ax.step([p[0] for p in front], [p[1] for p in front], where="post", color="k", alpha=0.3,
            linewidth=3, label="Pareto front")
    for level in t.error_levels:
        ax.axhline(level, color="grey", linewidth=0.5, linestyle=":")
    ax.set_xlabel("run time per frame (s, median, compile excluded)")
    ax.set_ylabel("RMSE vs float64 reference")
    ax.set_title(scene.label, fontsize=9)
    ax.legend(fontsize=6, ncol=2)
    ctx.save_plot(f"{key}.pareto", fig, title=f"{key}: Pareto (time vs RMSE)",
                  caption="each line: one method over slice counts")

    base = by.get("plain_jax")
    cols = ["method / peer", "best RMSE"]
    for e in t.error_levels:
        cols += [f"t(RMSE<={e:g}) s", "x plain JAX", "x fastest"]
    table_rows = []
    fastest = {e: min([v for v in (time_to_error(by[f], e) for f in fams) if v is not None],
                      default=None) for e in t.error_levels}
    for f in fams:
        row = [f, min(r["rmse"] for r in by[f])]
        for e in t.error_levels:
            v = time_to_error(by[f], e)
            b = time_to_error(base, e) if base else None
            row += [v, (v / b) if (v is not None and b) else None,
                    (v / fastest[e]) if (v is not None and fastest[e]) else None]
        table_rows.append(row)
    fmt = {c: ".4f" for c in cols if c.startswith("t(")}
    fmt.update({c: ".2f" for c in cols if c.startswith("x ")})
    sc = scene.config
    ctx.add_table(Table(
        f"{key}.time_to_error", f"{scene.label}: time to reach RMSE <= E "
        f"({sc.image_size}² px, {sc.size if sc.name != 'ct_head' else 'CT/' + str(sc.downsample)}"
        f"{'³' if sc.name != 'ct_head' else ''} voxels, reference TF {sc.tf_resolution} bins)",
        cols, table_rows, fmt=fmt,
        note="t = the fastest variant (over slice counts and TF resolutions) whose RMSE is <= E; "
             "'-' = never reached in the sweep; ratios < 1 are faster than the reference "
             "column."), headline=True)
    best = min(rows, key=lambda r: r["rmse"])
    return {f"{key} best": f"{family(best)} {best['n_slices']} slices, RMSE {best['rmse']:.3g}"}
