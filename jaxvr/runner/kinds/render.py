"""Kind `render`: one scene, every method x formula x lookup x slice count against the float64
reference renderer (DESIGN §4): images side by side, error maps, RMSE / max abs / PSNR, times.

Units: `reference` (the float64 ground truth, `render_reference` with S x S sub-pixel rays) and
one per `(method, formula, lookup, n_slices)`.
"""

from __future__ import annotations

import time

import numpy as np

import jaxvr

from ...metrics import image_errors
from ..rundir import Table
from ..scenes import make_scene
from ._common import display, error_image, figure, timed, valid_combos


def variant_id(method, formula, lookup, n) -> str:
    return f"{method}.{'none' if formula == '-' else formula}.{lookup}.s{n}"


def run(ctx, cfg):
    sc, rc = cfg.scene, cfg.render
    scene = make_scene(sc)
    table = jaxvr.integral_table(scene.tf())

    def reference():
        t0 = time.perf_counter()
        ref = jaxvr.render_reference(scene.volume, table, scene.camera,
                                     subpixels=rc.reference_subpixels)
        return {"seconds": time.perf_counter() - t0, "_arrays": {"reference": ref},
                "_images": {"reference": ref}}

    ref_info = ctx.unit("reference", reference)
    ref = ctx.load_array("reference")

    combos = [(m, f, lk, n) for (m, f, lk) in valid_combos(rc.methods, rc.formulas, rc.lookups)
              for n in rc.n_slices]

    def make(m, f, lk, n):
        uid = variant_id(m, f, lk, n)

        def unit():
            kw = {} if m == "post" else {"formula": f}
            img, t = timed(lambda: jaxvr.render(scene.volume, table, scene.camera, method=m,
                                                n_slices=n, lookup=lk, **kw), rc.repeats)
            img = np.asarray(img)
            res = {"method": m, "formula": f, "lookup": lk, "n_slices": n, **image_errors(img, ref),
                   **t}
            return {**res, "_images": {uid: img, f"{uid}.error": error_image(img, ref)}}
        return uid, unit

    results = ctx.map_units([make(*c) for c in combos], desc="render")

    rows = [[r["method"], r["formula"], r["lookup"], r["n_slices"], r["rmse"], r["max_abs"],
             r["psnr_db"], r["run_s"], r["compile_s"]] for r in results]
    ctx.add_table(Table(
        "render_errors", f"{scene.label}: error against the float64 reference "
        f"({sc.image_size}² pixels, {sc.size}³ voxels, {rc.reference_subpixels}² sub-pixel rays)",
        ["method", "formula", "lookup", "slices", "RMSE", "max abs", "PSNR (dB)", "run (s)",
         "compile (s)"], rows, fmt={"PSNR (dB)": ".1f", "run (s)": ".3f", "compile (s)": ".2f"},
        note="RGBA, premultiplied linear; run = median of "
             f"{rc.repeats} calls after the first; compile = first call minus run."),
        headline=True)

    ctx.add_images("Images (reference first; click for EXR)",
                   [("reference", "float64 reference")]
                   + [(variant_id(r["method"], r["formula"], r["lookup"], r["n_slices"]),
                       f"{r['method']} {r['formula']} {r['lookup']} {r['n_slices']} slices, "
                       f"RMSE {r['rmse']:.3g}") for r in results])
    ctx.add_images("Error maps (10 x |image - reference|)",
                   [(variant_id(r["method"], r["formula"], r["lookup"], r["n_slices"])
                     + ".error", f"{r['method']} {r['formula']} {r['n_slices']}")
                    for r in results])

    # side-by-side figure: reference, each variant at the largest slice count, error maps
    n_max = max(rc.n_slices)
    top = [r for r in results if r["n_slices"] == n_max]
    fig = figure(figsize=(2.2 * (len(top) + 1), 4.6))
    axes = fig.subplots(2, len(top) + 1, squeeze=False)
    axes[0, 0].imshow(display(ref))
    axes[0, 0].set_title("reference", fontsize=8)
    axes[1, 0].axis("off")
    for k, r in enumerate(top, start=1):
        uid = variant_id(r["method"], r["formula"], r["lookup"], r["n_slices"])
        img = jaxvr.io.read_exr(ctx.dir / "images" / f"{uid}.exr")
        axes[0, k].imshow(display(img))
        axes[0, k].set_title(f"{r['method']} {r['formula']}\nRMSE {r['rmse']:.3g}", fontsize=8)
        im = axes[1, k].imshow(np.max(np.abs(img - ref), axis=-1), cmap="magma", vmin=0,
                               vmax=max(1e-6, max(t["max_abs"] for t in top)))
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    if top:
        fig.colorbar(im, ax=axes[1, :].tolist(), shrink=0.8, label="|error| (max over RGBA)")
    ctx.save_plot("side_by_side", fig, title="side by side",
                  caption=f"{n_max} slices; bottom: |image - reference|")

    if len(rc.n_slices) > 1:
        fig = figure()
        ax = fig.add_subplot()
        for (m, f, lk) in valid_combos(rc.methods, rc.formulas, rc.lookups):
            rs = sorted((r for r in results if (r["method"], r["formula"], r["lookup"])
                         == (m, f, lk)), key=lambda r: r["n_slices"])
            ax.loglog([r["n_slices"] for r in rs], [r["rmse"] for r in rs], "o-",
                      label=f"{m} {f} {lk}")
        ax.set_xlabel("slices")
        ax.set_ylabel("RMSE vs reference")
        ax.legend(fontsize=7)
        ctx.save_plot("convergence", fig, title="convergence in slice count")

    best = min(results, key=lambda r: r["rmse"])
    return {"title": f"{cfg.run_name}: render, {scene.label}",
            "summary": {"scene": sc.name, "reference seconds": ref_info["seconds"],
                        "best": variant_id(best["method"], best["formula"], best["lookup"],
                                           best["n_slices"]),
                        "best RMSE": best["rmse"]}}
