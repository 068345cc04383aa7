"""Kinds `paper_fig5`, `paper_fig6`, `paper_table1`: the paper's §5 (Kraus 2008) reproduced.

- `paper_fig5` (Fig. 5): isolines of constant gradient magnitude (blue) on a semi-transparent
  skin isosurface (light red) of the CT head, through a 2-D TF over (HU, |grad HU|); the ear
  (a 64 x 64 x 93 crop) and the whole head; `post`, `segment`, `frustum` with one slice count
  at one image size, against `render_reference`. Measured per method: coverage of the
  reference's isoline pixels, whether each reference isoline is drawn unbroken (connected
  components along the reference's curves, holes of closed loops kept), RMSE.
- `paper_fig6` (Fig. 6): a 1-D stripe "texture" on the skin isosurface through a 2-D TF over
  (HU, texture coordinate) (`jaxvr.datasets.textured_isosurface`); the three methods at low
  image sizes against an area-averaged reference: RMSE and the spectral energy above the
  texture's frequency (aliasing).
- `paper_table1` (Table 1): 300 slices at 512^2, time per frame of the three methods, measured
  interleaved in one process, and their ratios to `post`, beside the paper's GPU figures.

The measures (`line_strength`, `isoline_coverage`, `isoline_closedness`,
`high_frequency_energy`, `texture_frequency`) are plain NumPy functions on images, tested
against hand-built images in tests/test_paper.py.

Scene notes. The CT (HU) is smoothed with a Gaussian (`smoothing_mm`) before the gradient
magnitude is taken, so the isolines are curves and not noise. The TF's value axis is a narrow
window of `value_bins` bins of `band_hu` HU each around the isovalue, only the middle bin
opaque; values outside the window are clamped by every renderer (the TF's edge bins are clear),
which bounds the bin boundaries the exact reference has to cut at (its cost). For the same
reason the gradient-magnitude field is clipped to the TF's gradient domain (a quantile range of
the gradient on the isosurface); every method and the reference see the same clipped field.
"""

from __future__ import annotations

import statistics
import time

import jax
import numpy as np

import jaxvr

from ...metrics import image_errors
from ..rundir import Table
from ._common import display, figure
from ._paper_scenes import (
    crop,
    high_frequency_energy,
    isoline_closedness,
    isoline_coverage,
    isoline_tf,
    line_strength,
    luminance,
    side_camera,
    smoothed_ct,
    stripe_tf,
    texture_frequency,
    value_window,
    with_clipped_gradient,
)

PAPER_TABLE1 = {"post": 0.019, "segment": 0.066, "frustum": 0.092}  # s per frame, Quadro FX 5600
METHOD_NAMES = {"post": "post (1 sample)", "segment": "segment (front and back)",
                "frustum": "frustum (8 samples)"}

# --------------------------------------------------------------------------------------------
# volumes


# --------------------------------------------------------------------------------------------
# measures


# --------------------------------------------------------------------------------------------
# shared pieces


def _render(volume, tf, camera, method, n_slices):
    img = jaxvr.render(volume, tf, camera, method=method, n_slices=n_slices)
    return jax.block_until_ready(img)


def _reference_unit(name, volume, tf, camera, subpixels, step):
    def unit():
        t0 = time.perf_counter()
        ref = jaxvr.render_reference(volume, tf, camera, subpixels=subpixels, step=step)
        return {"seconds": time.perf_counter() - t0, "subpixels": subpixels, "step": step,
                "_arrays": {name: ref}, "_images": {name: ref}}
    return unit


def _panel_figure(rows, *, titles, row_labels, panel_inches=2.0, nearest=False):
    """A grid figure: `rows` of images (each a list of premultiplied RGBA `(H, W, 4)`)."""
    n_rows, n_cols = len(rows), max(len(r) for r in rows)
    fig = figure(figsize=(panel_inches * n_cols, panel_inches * n_rows + 0.3))
    axes = fig.subplots(n_rows, n_cols, squeeze=False)
    for i, row in enumerate(rows):
        for j, img in enumerate(row):
            ax = axes[i, j]
            ax.imshow(display(img), interpolation="nearest" if nearest else "antialiased")
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(titles[i][j], fontsize=7)
            if j == 0:
                ax.set_ylabel(row_labels[i], fontsize=7)
    return fig


def save_compact_png(ctx, name: str, fig, *, dpi: int = 72, colors: int = 32) -> None:
    """Save a matplotlib figure as `plots/<name>.png`, palette-quantised to `colors` colours
    (a few tens of KB: the copies under docs/img are these)."""
    import io

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from PIL import Image

    from ..rundir import atomic_write_bytes

    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    img = Image.open(io.BytesIO(buf.getvalue())).convert("RGB").quantize(colors=colors)
    out = io.BytesIO()
    img.save(out, format="PNG", optimize=True)
    atomic_write_bytes(ctx.dir / "plots" / f"{name}.png", out.getvalue())


def docs_figure(run_dir, out_png) -> None:
    """Rebuild the compact side-by-side figure of a finished `paper_fig5` / `paper_fig6` run
    directory from its images and unit results and write it to `out_png` (what
    `plots/fig5_small.png` / `fig6_small.png` hold). Command line:
    `python -m jaxvr.runner.kinds.paper RUN_DIR OUT.png`."""
    import json
    import types
    from pathlib import Path

    from ..config import load_config

    run_dir = Path(run_dir)
    cfg = load_config(run_dir / "config.yaml")
    units = {q.stem: json.loads(q.read_text()) for q in (run_dir / "units").glob("*.json")}
    exr = lambda n: jaxvr.io.read_exr(run_dir / "images" / f"{n}.exr")  # noqa: E731
    rows, titles, labels = [], [], []
    if cfg.kind == "paper_fig5":
        p = cfg.paper_fig5
        for which in p.volumes:
            ref = exr(f"{which}.reference")
            ref_mask = line_strength(ref) > p.line_threshold
            row, tt = [ref], ["reference"]
            for m in p.methods:
                img = exr(f"{which}.{m}")
                mask = line_strength(img) > p.line_threshold
                c = isoline_closedness(mask, ref_mask, tolerance=p.tolerance_px,
                                       min_size=p.min_curve_pixels)
                row.append(img)
                tt.append(f"{m}\ncover {isoline_coverage(mask, ref_mask):.2f} · prec. "
                          f"{isoline_coverage(ref_mask, mask, tolerance=p.tolerance_px):.2f} · "
                          f"unbroken {c['unbroken']}/{c['curves']}")
            rows.append(row)
            titles.append(tt)
            labels.append(f"{which} ({p.image_size}², {p.n_slices} slices)")
        fig = _panel_figure(rows, titles=titles, row_labels=labels, panel_inches=2.4)
    elif cfg.kind == "paper_fig6":
        p = cfg.paper_fig6
        for size in p.image_sizes:
            ref = exr(f"s{size}.reference")
            vol, _, cam = fig6_scene(p, size)
            cutoff = p.hf_cutoff * texture_frequency(cam, vol, p.texture_direction, p.periods)
            e_ref = high_frequency_energy(luminance(ref), cutoff)
            row, tt = [ref], ["reference"]
            for m in p.methods:
                u = units[f"s{size}.{m}"]
                row.append(exr(f"s{size}.{m}"))
                tt.append(f"{m}\nRMSE {u['rmse']:.3f} · HF {u['hf_energy'] / e_ref:.2f}x ref.")
            rows.append(row)
            titles.append(tt)
            labels.append(f"{size}²")
        fig = _panel_figure(rows, titles=titles, row_labels=labels, panel_inches=2.0,
                            nearest=True)
    else:
        raise ValueError(f"{run_dir} is a {cfg.kind!r} run, not paper_fig5 / paper_fig6")
    ctx = types.SimpleNamespace(dir=Path(out_png).parent / ".tmp_docs_figure")
    (ctx.dir / "plots").mkdir(parents=True, exist_ok=True)
    save_compact_png(ctx, "figure", fig)
    (ctx.dir / "plots" / "figure.png").replace(out_png)
    (ctx.dir / "plots").rmdir()
    ctx.dir.rmdir()


# --------------------------------------------------------------------------------------------
# Fig. 5


def skin_scene(sc, which: str, image_size: int):
    """Volume `(2, nz, ny, nx)` (HU, clipped gradient magnitude), TF and camera of the Fig. 5
    scene `sc` (a `PaperCTSceneConfig`): `which` is `"ear"` (the crop) or `"head"` (the whole
    head, downsampled); the camera is `image_size`² pixels. Also returns a dict describing it."""
    if which == "ear":
        vol = crop(smoothed_ct(smoothing_mm=sc.smoothing_mm), sc.ear_start, sc.ear_size)
        direction, width = sc.ear_view, sc.ear_width
    else:
        vol = smoothed_ct(smoothing_mm=sc.smoothing_mm, downsample=sc.head_downsample)
        direction, width = sc.head_view, sc.head_width
    vol, gdom, on_iso = with_clipped_gradient(vol, iso_hu=sc.iso_hu,
                                              quantiles=sc.gradient_quantiles)
    lines = [float(np.quantile(on_iso, q)) for q in sc.isoline_quantiles]
    tf = isoline_tf(value_domain=value_window(sc.iso_hu, sc.band_hu, sc.value_bins),
                    value_bins=sc.value_bins, gradient_domain=gdom,
                    gradient_bins=sc.gradient_bins, line_gradients=lines, skin_tau=sc.skin_tau,
                    line_tau=sc.line_tau, skin_color=sc.skin_color, line_color=sc.line_color)
    cam = side_camera(vol, direction, image_size=image_size, width_factor=width)
    info = {"shape_xyz": list(vol.shape[::-1]), "spacing": list(vol.spacing),
            "gradient_domain": list(gdom), "isoline_gradients": lines}
    return vol, tf, cam, info


def run_fig5(ctx, cfg):
    p = cfg.paper_fig5
    rows, panels, panel_titles, labels = [], [], [], []
    for which in p.volumes:
        vol, tf, cam, info = skin_scene(p.scene, which, p.image_size)
        step = p.reference_step * min(vol.spacing)
        ref_info = ctx.unit(f"{which}.reference", _reference_unit(
            f"{which}.reference", vol, tf, cam, p.reference_subpixels, step))
        ref = ctx.load_array(f"{which}.reference")
        ref_mask = line_strength(ref) > p.line_threshold

        def make(m, which=which, vol=vol, tf=tf, cam=cam, ref=ref):
            uid = f"{which}.{m}"

            def unit():
                t0 = time.perf_counter()
                img = np.asarray(_render(vol, tf, cam, m, p.n_slices))
                return {"volume": which, "method": m, "n_slices": p.n_slices,
                        "seconds_incl_compile": time.perf_counter() - t0, **image_errors(img, ref),
                        "_images": {uid: img}}
            return uid, unit

        res = ctx.map_units([make(m) for m in p.methods], desc=f"fig5 {which}")
        imgs = [jaxvr.io.read_exr(ctx.dir / "images" / f"{which}.{r['method']}.exr")
                for r in res]
        for r, img in zip(res, imgs, strict=True):  # the curve measures, from the saved images
            mask = line_strength(img) > p.line_threshold
            r.update(isoline_closedness(mask, ref_mask, tolerance=p.tolerance_px,
                                        min_size=p.min_curve_pixels))
            r["coverage"] = isoline_coverage(mask, ref_mask, tolerance=0)
            r["coverage_tol"] = isoline_coverage(mask, ref_mask, tolerance=p.tolerance_px)
            r["precision_tol"] = isoline_coverage(ref_mask, mask, tolerance=p.tolerance_px)
            r["curve_pixels"], r["curve_pixels_ref"] = int(mask.sum()), int(ref_mask.sum())
            rows.append([which, r["method"], r["n_slices"], r["coverage"], r["coverage_tol"],
                         r["precision_tol"], r["curves"], r["pieces"], r["unbroken_fraction"],
                         r["loops"], r["loops_closed"], r["rmse"]])
        ctx.note(f"{which}: grid {info['shape_xyz']} (x, y, z) voxels, spacing "
                 f"{[round(s, 3) for s in info['spacing']]} mm; gradient domain "
                 f"{[round(g, 1) for g in info['gradient_domain']]} HU/mm; isolines at "
                 f"{[round(g, 1) for g in info['isoline_gradients']]} HU/mm; reference "
                 f"{ref_info['seconds']:.0f} s ({p.reference_subpixels}^2 rays per pixel, step "
                 f"{p.reference_step} voxel).")
        panels.append([ref, *imgs])
        panel_titles.append(["reference"] + [
            f"{r['method']}\ncover {r['coverage']:.2f} · prec. {r['precision_tol']:.2f} · "
            f"unbroken {r['unbroken']}/{r['curves']}"
            for r in res])
        labels.append(f"{which} ({p.image_size}², {p.n_slices} slices)")
        ctx.add_images(f"{which}: reference, then each method (click for EXR)",
                       [(f"{which}.reference", "float64 reference")]
                       + [(f"{which}.{r['method']}", f"{r['method']}: coverage "
                           f"{r['coverage']:.3f}, RMSE {r['rmse']:.3g}") for r in res])
    ctx.add_table(Table(
        "fig5", f"Fig. 5: isolines of constant gradient magnitude on the skin isosurface, "
        f"{p.image_size}², {p.n_slices} slices for every method",
        ["volume", "method", "slices", "coverage", f"coverage ±{p.tolerance_px}px",
         f"precision ±{p.tolerance_px}px", "ref. curves", "pieces", "unbroken", "ref. loops",
         "loops closed", "RMSE"], rows,
        fmt={"coverage": ".3f", f"coverage ±{p.tolerance_px}px": ".3f",
             f"precision ±{p.tolerance_px}px": ".3f", "unbroken": ".2f", "RMSE": ".4f"},
        note=f"Curve pixels: blue minus red > {p.line_threshold} (premultiplied linear). "
             "coverage: fraction of the reference's curve pixels the method shows; precision: "
             "fraction of the method's curve pixels near a reference curve pixel; pieces: "
             f"connected pieces the method shows along the reference's curves of >= "
             f"{p.min_curve_pixels} px (equal to the curve count when nothing is broken); "
             "unbroken: fraction of curves shown as one piece with their holes; loops closed: "
             "closed reference loops that stay closed. RMSE over RGBA."), headline=True)
    fig = _panel_figure(panels, titles=panel_titles, row_labels=labels, panel_inches=2.4)
    ctx.save_plot("side_by_side", fig, title="Fig. 5 side by side",
                  caption="reference, post, segment, frustum")
    save_compact_png(ctx, "fig5_small", fig)
    best = max((r for r in rows), key=lambda r: r[3])
    return {"title": f"{cfg.run_name}: paper Fig. 5 (isolines on an isosurface)",
            "summary": {"best coverage": f"{best[0]} {best[1]} {best[3]:.3f}"}}


# --------------------------------------------------------------------------------------------
# Fig. 6


def fig6_scene(p, image_size: int):
    """Volume `(2, nz, ny, nx)` (HU, texture coordinate), TF and camera of Fig. 6."""
    vol = smoothed_ct(smoothing_mm=p.smoothing_mm, downsample=p.downsample)
    vol = jaxvr.datasets.textured_isosurface(vol, direction=p.texture_direction)
    tf = stripe_tf(value_domain=value_window(p.iso_hu, p.band_hu, p.value_bins),
                   value_bins=p.value_bins, periods=p.periods, tau=p.tau,
                   colors=(p.color_a, p.color_b))
    cam = side_camera(vol, p.view, image_size=image_size, width_factor=p.width_factor)
    return vol, tf, cam


def run_fig6(ctx, cfg):
    p = cfg.paper_fig6
    rows, panels, titles, labels = [], [], [], []
    for size in p.image_sizes:
        vol, tf, cam = fig6_scene(p, size)
        f_tex = texture_frequency(cam, vol, p.texture_direction, p.periods)
        cutoff = p.hf_cutoff * f_tex
        step = p.reference_step * min(vol.spacing)
        ref_info = ctx.unit(f"s{size}.reference", _reference_unit(
            f"s{size}.reference", vol, tf, cam, p.reference_subpixels, step))
        ref = ctx.load_array(f"s{size}.reference")
        e_ref = high_frequency_energy(luminance(ref), cutoff)

        def make(m, size=size, vol=vol, tf=tf, cam=cam, ref=ref, cutoff=cutoff):
            uid = f"s{size}.{m}"

            def unit():
                img = np.asarray(_render(vol, tf, cam, m, p.n_slices))
                y = luminance(img)
                return {"image_size": size, "method": m, "n_slices": p.n_slices,
                        **image_errors(img, ref),
                        "hf_energy": high_frequency_energy(y, cutoff),
                        "hf_energy_error": high_frequency_energy(y - luminance(ref), cutoff),
                        "_images": {uid: img}}
            return uid, unit

        res = ctx.map_units([make(m) for m in p.methods], desc=f"fig6 {size}")
        for r in res:
            rows.append([size, r["method"], r["n_slices"], r["rmse"], r["hf_energy"], e_ref,
                         r["hf_energy"] / e_ref if e_ref > 0 else float("nan"),
                         r["hf_energy_error"]])
        ctx.note(f"{size}²: texture frequency {f_tex:.3f} cycles/pixel, cut-off "
                 f"{cutoff:.3f}; reference {ref_info['seconds']:.0f} s "
                 f"({p.reference_subpixels}^2 rays per pixel, step {p.reference_step} voxel).")
        panels.append([ref] + [jaxvr.io.read_exr(ctx.dir / "images" / f"s{size}.{r['method']}"
                                                 ".exr") for r in res])
        titles.append(["reference"] + [f"{r['method']}\nRMSE {r['rmse']:.3f} · HF "
                                       f"{r['hf_energy'] / e_ref if e_ref > 0 else 0:.2f}x ref."
                                       for r in res])
        labels.append(f"{size}²")
        ctx.add_images(f"{size}²: reference, then each method",
                       [(f"s{size}.reference", "reference")]
                       + [(f"s{size}.{r['method']}", f"{r['method']}: RMSE {r['rmse']:.3g}")
                          for r in res])
    ctx.add_table(Table(
        "fig6", f"Fig. 6: textured skin isosurface ({p.periods} stripe pairs), "
        f"{p.n_slices} slices",
        ["image", "method", "slices", "RMSE", "HF energy", "HF energy (ref.)", "HF / ref.",
         "HF energy of error"], rows,
        fmt={"RMSE": ".4f", "HF energy": ".2e", "HF energy (ref.)": ".2e", "HF / ref.": ".2f",
             "HF energy of error": ".2e"},
        note=f"HF energy: mean square of the luminance above {p.hf_cutoff} x the texture's "
             "frequency (2-D DFT); of error: the same of (method - reference). Reference: "
             f"{p.reference_subpixels}² rays per pixel (area-averaged)."), headline=True)
    fig = _panel_figure(panels, titles=titles, row_labels=labels, panel_inches=2.0,
                        nearest=True)
    ctx.save_plot("side_by_side", fig, title="Fig. 6 side by side",
                  caption="reference, post, segment, frustum (nearest-neighbour enlarged)")
    save_compact_png(ctx, "fig6_small", fig)
    return {"title": f"{cfg.run_name}: paper Fig. 6 (textured isosurface)",
            "summary": {"rows": len(rows)}}


# --------------------------------------------------------------------------------------------
# Table 1


def run_table1(ctx, cfg):
    p = cfg.paper_table1

    def unit():
        vol, tf, cam, info = skin_scene(p.scene, p.volume, p.image_size)
        table = jaxvr.integral_table(tf)
        fns = {m: jax.jit(lambda v, t, m=m: jaxvr.render(
            v, t, cam, method=m, n_slices=p.n_slices, skip_empty=p.skip_empty))
            for m in p.methods}
        first, runs = {}, {m: [] for m in p.methods}
        for m in p.methods:  # compile + first run, apart
            t0 = time.perf_counter()
            jax.block_until_ready(fns[m](vol, table))
            first[m] = time.perf_counter() - t0
        for _ in range(p.repeats):  # interleaved, so load changes hit every method alike
            for m in p.methods:
                t0 = time.perf_counter()
                jax.block_until_ready(fns[m](vol, table))
                runs[m].append(time.perf_counter() - t0)
        med = {m: statistics.median(runs[m]) for m in p.methods}
        return {"first_call_s": first, "runs_s": runs, "median_s": med,
                "compile_s": {m: max(first[m] - med[m], 0.0) for m in p.methods},
                "shape_xyz": list(vol.shape[::-1])}

    r = ctx.unit("timings", unit)
    base = r["median_s"].get("post")
    rows = []
    for m in p.methods:
        t = r["median_s"][m]
        rows.append([METHOD_NAMES[m], t, 1.0 / t, min(r["runs_s"][m]), r["compile_s"][m],
                     t / base if base else float("nan"), PAPER_TABLE1[m],
                     PAPER_TABLE1[m] / PAPER_TABLE1["post"]])
    ctx.add_table(Table(
        "table1", f"Table 1: {p.n_slices} slices at {p.image_size}², {p.volume} "
        f"({'x'.join(map(str, r['shape_xyz']))} voxels), 2-D TF",
        ["method", "time per frame (s)", "fps", "fastest (s)", "compile (s)", "ratio to post",
         "paper (s)", "paper ratio"], rows,
        fmt={"time per frame (s)": ".3f", "fps": ".2f", "fastest (s)": ".3f",
             "compile (s)": ".1f", "ratio to post": ".2f", "paper (s)": ".3f",
             "paper ratio": ".1f"},
        note=f"Median of {p.repeats} calls per method after a first (compiling) call, the "
             "methods interleaved call by call in one process; compile = first call minus "
             "median. Paper: Quadro FX 5600 GPU (Kraus 2008, Table 1)."), headline=True)
    return {"title": f"{cfg.run_name}: paper Table 1 (cost of the three methods)",
            "summary": {f"{m} s": r["median_s"][m] for m in p.methods}}


if __name__ == "__main__":  # python -m jaxvr.runner.kinds.paper RUN_DIR OUT.png
    import sys

    docs_figure(sys.argv[1], sys.argv[2])
