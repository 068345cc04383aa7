"""Kind `fit` with a `data` section: fit a TF to your own images of your own volume.

Inputs (`DataConfig`): a volume file (`jaxvr.io.read_volume`), reference images with their
cameras file (`jaxvr.views.load_views`: VTK/ParaView cameras or a transforms.json) and, if
given, a second cameras file of held-out views. The TF's axes are the volume's value and, with
`fields: [value, gradient]`, its gradient magnitude, in data units. Images with alpha are
compared as premultiplied RGBA; RGB images as RGB over their background (`fit.loss` becomes
its `*_over` form).

Units: `start` (the flat start rendered at every view), then one `fit.<solver>` per solver,
checkpointed inside the fit. Every run directory holds each fitted TF in jaxvr's format
(`tf/<solver>.tf.json`, `jaxvr.load_tf`), its ParaView/VTK export (`tf/<solver>.paraview.json`
for 1-D TFs, `tf/<solver>.tf2d.vti` for 2-D ones) and the best solver's as `tf.json`.
"""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np

import jaxvr
from jaxvr import tf as tfs
from jaxvr.views import load_views

from ..rundir import Table, atomic_write_bytes
from ._common import display, figure, note_resumed, plot_loss, solver_options, stop_if_interrupted

# images without alpha are compared as RGB over the background: `fit.loss` + OVER (LOSSES)
OVER = "_over"
# the factor of the error maps (|render - target| x ERROR_SCALE, max over channels)
ERROR_SCALE = 5.0


def load_volume(d) -> tuple[jaxvr.Volume, list[tuple[float, float]]]:
    """The volume of a `DataConfig` and the data ranges its TF is exported over.

    The volume: read (`jaxvr.io.read_volume`), its first field as float32 `(1, nz, ny, nx)`,
    block-averaged by `downsample`, with the gradient magnitude appended when `fields` asks
    for it (`(2, nz', ny', nx')`). The ranges, one `(lo, hi)` per field: of the file as read
    (before `downsample`), since that is what VTK stretches a 2-D TF image over."""
    vol = jaxvr.io.read_volume(os.path.expanduser(d.volume))
    vol = jaxvr.Volume(np.asarray(vol.fields[:1], np.float32), spacing=vol.spacing,
                       origin=vol.origin, names=vol.names[:1])
    if "gradient" in d.fields:
        full = vol.with_gradient_magnitude(field=0)
        ranges = [full.value_range(field=f) for f in range(2)]
    else:
        ranges = [vol.value_range(field=0)]
    if d.downsample > 1:
        vol = vol.downsampled(d.downsample)
    if "gradient" in d.fields:
        vol = vol.with_gradient_magnitude(field=0)
    return vol, ranges


def tf_domain(vol: jaxvr.Volume, d) -> list[tuple[float, float]]:
    """The TF domain in data units, one `(lo, hi)` per field of `vol` `(F, nz, ny, nx)`:
    `value_range` (or the value's min and max), and for the gradient axis 0 to its 99.5th
    percentile (the rest clamps into the last bin)."""
    lo, hi = d.value_range if d.value_range else vol.value_range(field=0)
    if not hi > lo:
        raise ValueError(f"data.volume: {d.volume} is constant ({lo}); a TF needs a range of "
                         "values (set data.value_range)")
    dom = [(float(lo), float(hi))]
    if "gradient" in d.fields:
        g = float(np.quantile(np.asarray(vol.fields[1]), 0.995)) or float(vol.value_range(
            field=1)[1]) or 1.0
        dom.append((0.0, g))
    return dom


def _views(d, cameras: str, images: str | None, vol, background=None):
    """`load_views` with the config's encoding; `background` (linear RGB) overrides the
    config's (the held-out views take the training views')."""
    if background is not None:
        bg = tuple(float(x) for x in np.asarray(background))
        if d.encoding == "srgb":
            bg = tuple(float(x) for x in jaxvr.io.srgb_encode(np.asarray(bg)))
    else:
        bg = tuple(d.background) if d.background else "border"
    return load_views(os.path.expanduser(cameras), images, encoding=d.encoding, background=bg,
                      volume=vol)


def initial_tf(d, fc, vol, domain, unit: float):
    """The fit's start: `data.initial_tf` (a jaxvr TF file, or a ParaView preset imported at
    `fit.tf_resolution` bins over the value axis, constant along the gradient axis of a 2-D
    fit), else a flat grey grid of optical depth `initial_depth` along the diagonal."""
    r = fc.tf_resolution
    if not d.initial_tf:
        return jaxvr.Grid.constant((r,) * vol.n_fields, domain=domain,
                                   tau=d.initial_depth / vol.diagonal, color=(0.5, 0.5, 0.5),
                                   dtype=vol.dtype)
    path = os.path.expanduser(d.initial_tf)
    with open(path, "rb") as f:
        head = f.read(64).lstrip()
    if head.startswith(b"["):  # a ParaView preset list
        tf = tfs.import_paraview(path, unit_distance=unit, resolution=r, domain=domain[:1],
                                 dtype=vol.dtype)
        if vol.n_fields == 2:
            tf = jaxvr.Grid(jnp.repeat(tf.raw_tau[:, None], r, 1),
                            jnp.repeat(tf.raw_color[:, None], r, 1), tuple(domain),
                            parameterization=tf.parameterization)
        return tf
    tf = jaxvr.load_tf(path)
    if tf.ndim != vol.n_fields:
        raise ValueError(f"data.initial_tf: {path} is a {tf.ndim}-D TF; the fit's fields "
                         f"{list(d.fields)} need {vol.n_fields}-D")
    return tf


def export_tf(tf, directory: Path, stem: str, *, field_names, unit_distance, ranges) -> list:
    """Write `tf` as `stem.tf.json` (jaxvr) and its ParaView/VTK export into `directory`;
    returns the paths written."""
    directory.mkdir(parents=True, exist_ok=True)
    out = [directory / f"{stem}.tf.json"]
    tfs.save_tf(tf, out[0], field_names=field_names)
    if tf.ndim == 1:
        out.append(directory / f"{stem}.paraview.json")
        tfs.export_paraview(tf, out[-1], unit_distance=unit_distance, name=stem,
                            field_names=field_names)
    elif tf.ndim == 2 and importlib.util.find_spec("vtk") is not None:
        out.append(directory / f"{stem}.tf2d.vti")
        # the exporter's default texels: VTK filters the image linearly, so bins need many
        # texels each (the zlib-compressed file stays ~1 MB)
        tfs.export_vtk_tf2d(tf, out[-1], unit_distance=unit_distance, ranges=ranges,
                            field_names=field_names)
    return out


def _composite(rgba, background):
    a = np.asarray(rgba, np.float64)
    return a[..., :3] + (1.0 - a[..., 3:4]) * np.asarray(background, np.float64)


def _psnr(img, tgt, background, has_alpha) -> float:
    if has_alpha:
        a, b = np.asarray(img, np.float64), np.asarray(tgt, np.float64)
    else:
        a, b = _composite(img, background), _composite(tgt, background)
    mse = float(np.mean((a - b) ** 2))
    return float(10 * np.log10(1.0 / mse)) if mse > 0 else float("inf")


def _error_map(img, tgt, background, has_alpha) -> np.ndarray:
    if has_alpha:
        d = np.abs(np.asarray(img, np.float64) - np.asarray(tgt, np.float64)).max(-1)
    else:
        d = np.abs(_composite(img, background) - _composite(tgt, background)).max(-1)
    g = np.clip(ERROR_SCALE * d, 0.0, 1.0)
    return np.stack([g, g, g, np.ones_like(g)], -1).astype(np.float32)


def plot_tf(fig, tf, *, field_names, tau_max=None, title=""):
    """Draw `tf` in data units on `fig`: 1-D: extinction per bin as bars in the bin colours;
    2-D: its colour (blended over white by extinction / `tau_max`, so it shows where the TF
    is dense) and its extinction with a colour bar. `tau_max` (default: the TF's largest
    extinction) fixes the scale, so two TFs drawn with one value compare. Returns it."""
    table = tf.table()
    tau = np.asarray(table.tau, np.float64)
    col = np.where(tau[..., None] > 0, np.asarray(table.tau_c, np.float64)
                   / np.where(tau > 0, tau, 1.0)[..., None], 0.5).clip(0, 1)
    vmax = float(tau.max()) if tau_max is None else float(tau_max)
    vmax = vmax if vmax > 0 else 1.0
    if tf.ndim == 1:
        (lo, hi), = table.domain
        edges = np.linspace(lo, hi, tau.shape[0] + 1)
        ax = fig.add_subplot()
        ax.bar(edges[:-1], tau, width=np.diff(edges), align="edge", color=col,
               edgecolor="none")
        ax.set_xlim(lo, hi)
        ax.set_ylim(0, 1.05 * vmax)
        ax.set_xlabel(f"{field_names[0]} (data units)")
        ax.set_ylabel("extinction τ (per world unit)")
        ax.set_title(f"{title}: bars in the TF's colour" if title else "", fontsize=9)
        return vmax
    (x0, x1), (y0, y1) = table.domain[:2]
    if tf.ndim == 3:  # show the mean over the third axis
        tau, col = tau.mean(-1), col.mean(-2)
    alpha = np.clip(tau / vmax, 0.0, 1.0)  # weight by extinction: where the colour shows
    over_white = col * alpha[..., None] + (1 - alpha[..., None])
    axes = fig.subplots(1, 2)
    ext = (x0, x1, y0, y1)
    axes[0].imshow(np.transpose(over_white, (1, 0, 2)), origin="lower", aspect="auto",
                   extent=ext)
    axes[0].set_title(f"{title} colour, over white by τ / {vmax:.3g}", fontsize=8)
    im = axes[1].imshow(tau.T, origin="lower", aspect="auto", extent=ext, vmin=0, vmax=vmax,
                        cmap="magma")
    axes[1].set_title(f"{title} extinction τ (per world unit)", fontsize=8)
    fig.colorbar(im, ax=axes[1], label="τ")
    for ax in axes:
        ax.set_xlabel(f"{field_names[0]} (data units)")
        ax.set_ylabel(f"{field_names[1]} (data units per world unit)")
    return vmax


def run(ctx, cfg):
    """The `fit` kind on a `data` section (see the module docstring)."""
    from jaxvr.fitting import fit as fit_tf

    d, fc = cfg.data, cfg.fit
    vol, ranges = load_volume(d)
    domain = tf_domain(vol, d)
    names = tuple(("value", "gradient magnitude")[: vol.n_fields]) if vol.names[0] in (
        "field0", "value") else (vol.names[0], f"|grad {vol.names[0]}|")[: vol.n_fields]
    train = _views(d, d.cameras, d.images or None, vol)
    has_alpha = bool(train.has_alpha)
    val = None
    if d.validation_cameras:
        val = _views(d, d.validation_cameras, None, vol, background=train.background)
        if val.has_alpha != has_alpha:
            raise ValueError(f"data.validation_cameras: {d.validation_cameras}'s images "
                             f"{'have' if val.has_alpha else 'lack'} alpha, the training "
                             f"images {'do not' if val.has_alpha else 'have it'}: one kind")
    bg = tuple(float(x) for x in np.asarray(train.background))
    loss = fc.loss if has_alpha or fc.loss.endswith(OVER) else fc.loss + OVER
    unit = d.unit_distance or float(min(vol.spacing))
    kw = {"method": fc.method, "n_slices": fc.n_slices}
    if fc.method != "post":
        kw["formula"] = fc.formula
    tf0 = initial_tf(d, fc, vol, domain, unit)
    tgt = np.asarray(train.targets)
    vtgt = np.asarray(val.targets) if val is not None else None
    progress = sys.stderr.isatty() if ctx.progress is None else bool(ctx.progress)

    def start():
        imgs = {f"start.view{i}": im for i, im in enumerate(
            np.asarray(jaxvr.render(vol, tf0, train.cameras, **kw)))}
        if val is not None:
            imgs.update({f"start.val{i}": im for i, im in enumerate(
                np.asarray(jaxvr.render(vol, tf0, val.cameras, **kw)))})
        return {"_images": imgs}

    ctx.unit("start", start)

    def make(solver):
        uid = f"fit.{solver}"

        def unit_fn():
            opts = solver_options(fc, solver)
            ckpt = ctx.dir / "arrays" / f"{uid}.ckpt.npz"
            res = fit_tf(vol, train.cameras, tgt, tf0, solver=solver, loss=loss,
                         background=bg,
                         regularizers={"laplacian": fc.laplacian} if fc.laplacian else None,
                         max_steps=fc.max_steps, solver_options=opts, checkpoint=ckpt,
                         checkpoint_every=fc.checkpoint_every,
                         resume=ckpt if ckpt.exists() else None, progress=progress,
                         validation=(val.cameras, vtgt) if val is not None else None, **kw)
            stop_if_interrupted(res)
            written = export_tf(res.tf, ctx.dir / "tf", solver, field_names=names,
                                unit_distance=unit, ranges=ranges)
            images = {f"{uid}.view{i}": im for i, im in enumerate(res.renders)}
            images.update({f"{uid}.err.view{i}": _error_map(im, tgt[i], bg, has_alpha)
                           for i, im in enumerate(res.renders)})
            per_view = [["train", Path(p).name, _psnr(im, tgt[i], bg, has_alpha)]
                        for i, (im, p) in enumerate(zip(res.renders, train.paths, strict=True))]
            if res.val_renders is not None:
                images.update({f"{uid}.val{i}": im for i, im in enumerate(res.val_renders)})
                images.update({f"{uid}.err.val{i}": _error_map(im, vtgt[i], bg, has_alpha)
                               for i, im in enumerate(res.val_renders)})
                per_view += [["held out", Path(p).name, _psnr(im, vtgt[i], bg, has_alpha)]
                             for i, (im, p) in enumerate(zip(res.val_renders, val.paths,
                                                             strict=True))]
            m = res.metrics
            return {"solver": res.solver, "status": res.status, "message": res.message,
                    "resumed": res.resumed,
                    "steps": res.steps, "loss": res.loss,
                    "history": {k: np.asarray(v).tolist() for k, v in res.history.items()},
                    "timings": res.timings, "per_view": per_view,
                    "metrics": {k: v for k, v in m.items() if not k.endswith("_per_view")},
                    "files": [str(Path(p).relative_to(ctx.dir)) for p in written],
                    "_images": images}
        return uid, unit_fn

    results = ctx.map_units([make(s) for s in fc.solvers], desc="fit")
    note_resumed(ctx, results)
    best = max(results, key=lambda x: x["metrics"].get("val_psnr", x["metrics"]["train_psnr"]))
    # atomic, as every file of a run: a kill never leaves a torn tf.json
    atomic_write_bytes(ctx.dir / "tf.json", (ctx.dir / "tf" / f"{best['solver']}.tf.json")
                       .read_bytes())

    for i in range(len(tgt)):
        ctx.save_image(f"target.view{i}", tgt[i], background=bg)
    for i in range(0 if vtgt is None else len(vtgt)):
        ctx.save_image(f"target.val{i}", vtgt[i], background=bg)

    compared = "RGBA (premultiplied)" if has_alpha else (
        f"RGB over the images' background {tuple(round(c, 3) for c in bg)} (linear)")
    ctx.add_table(Table(
        "fit", f"A {'x'.join(str(k) for k in tf0.shape)}-bin {tf0.ndim}-D grid TF over "
        f"{' x '.join(names)} fitted to {len(tgt)} images ({tgt.shape[2]}x{tgt.shape[1]} px, "
        f"{fc.method}, {fc.n_slices} slices)" + (f", {len(vtgt)} held out" if vtgt is not None
                                                 else ""),
        ["solver", "status", "what happened", "steps", "final loss", "train PSNR (dB)",
         "held-out PSNR (dB)", "fit (s)", "TF files"],
        [[x["solver"], x["status"], x["message"], x["steps"], x["loss"],
          x["metrics"]["train_psnr"], x["metrics"].get("val_psnr"),
          x["timings"]["compile"] + x["timings"]["run"], ", ".join(x["files"])]
         for x in results],
        fmt={"train PSNR (dB)": ".2f", "held-out PSNR (dB)": ".2f", "fit (s)": ".1f"},
        note=f"compared: {compared}, images decoded as {d.encoding}; loss {loss}; start: "
             + (d.initial_tf if d.initial_tf else
                f"flat grey, τ = {d.initial_depth / vol.diagonal:.3g} per world unit (optical "
                f"depth {d.initial_depth:g} along the diagonal)")
             + ". PSNR: peak 1 over the compared channels."), headline=True)
    if vol.n_fields == 2 and importlib.util.find_spec("vtk") is None:
        ctx.note("no VTK 2-D TF image was exported: writing .vti files needs vtk "
                 "(pip install 'jaxvr[vtk]'); tf.json holds the fitted TF")
    ctx.add_table(Table(
        "views", f"Per-view PSNR of {best['solver']} (the best solver)",
        ["set", "image", "PSNR (dB)"], best["per_view"], fmt={"PSNR (dB)": ".2f"}))

    s = best["solver"]
    fig = figure(figsize=(9.0, 3.4) if vol.n_fields > 1 else (6.0, 3.4))
    vmax = plot_tf(fig, jaxvr.load_tf(ctx.dir / "tf.json"), field_names=names,
                   title=f"fitted ({s})")
    ctx.save_plot("tf", fig, title=f"The fitted TF ({s}) in data units",
                  caption=f"exported for ParaView/VTK with opacity unit distance {unit:.4g}")
    fig = figure(figsize=(9.0, 3.4) if vol.n_fields > 1 else (6.0, 3.4))
    plot_tf(fig, tf0, field_names=names, tau_max=vmax, title="start")
    ctx.save_plot("tf_start", fig, title="The flat start", caption="same extinction scale as "
                  "the fitted TF")

    def side_by_side(prefix, n, label):
        fig = figure(figsize=(2.2 * n, 2.2 * 4))
        axes = fig.subplots(4, n, squeeze=False)
        for i in range(n):
            tg = ctx.dir / "images" / f"target.{prefix}{i}.exr"
            rows = [(jaxvr.io.read_exr(tg), "target"),
                    (jaxvr.io.read_exr(ctx.dir / "images" / f"start.{prefix}{i}.exr"), "start"),
                    (jaxvr.io.read_exr(ctx.dir / "images" / f"fit.{s}.{prefix}{i}.exr"),
                     f"fit ({s})")]
            for j, (img, title) in enumerate(rows):
                axes[j, i].imshow(display(img, bg))
                axes[j, i].set_title(f"{title} {i}", fontsize=8)
            err = jaxvr.io.read_exr(ctx.dir / "images" / f"fit.{s}.err.{prefix}{i}.exr")
            axes[3, i].imshow(err[..., 0], cmap="gray", vmin=0, vmax=1)
            axes[3, i].set_title(f"|fit - target| x {ERROR_SCALE:g}", fontsize=8)
        for ax in axes.ravel():
            ax.set_xticks([])
            ax.set_yticks([])
        ctx.save_plot(f"views_{prefix}", fig, title=f"{label}: target, start, fit, error",
                      caption=f"one display for all panels (sRGB over the background); error "
                              f"maps: max over channels of |fit - target| x {ERROR_SCALE:g}, "
                              f"black 0, white >= {1 / ERROR_SCALE:g}")

    side_by_side("view", min(4, len(tgt)), "Training images")
    if vtgt is not None:
        side_by_side("val", min(4, len(vtgt)), "Held-out images")
    plot_loss(ctx, results, xlabel="solver step", ylabel=f"objective ({loss})",
              title="objective per solver step")
    return {"title": f"{cfg.run_name}: a {vol.n_fields}-D TF fitted to "
                     f"{Path(d.cameras).name}'s images of {Path(d.volume).name}",
            "summary": {"best solver": s, "status": best["status"],
                        "what happened": best["message"],
                        "held-out PSNR (dB)": best["metrics"].get("val_psnr"),
                        "train PSNR (dB)": best["metrics"]["train_psnr"],
                        "fitted TF": "tf.json (jaxvr.load_tf)",
                        "ParaView/VTK export": ", ".join(best["files"][1:]) or "none"}}
