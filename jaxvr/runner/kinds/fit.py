"""Kind `fit`: recover a known TF from rendered views with `jaxvr.fit`.

Units: `targets` (training and validation views rendered from the scene's ground-truth TF with
the same method), then one `fit.<solver>` per solver: a `fit_resolution`² softplus grid TF from
a flat start (`initial_tau`, grey), fitted on the training views, validated on held-out views
(PSNR / SSIM), with the TF error against the ground truth. Each fit checkpoints into
`arrays/fit.<solver>.ckpt.npz` every `checkpoint_every` steps, so an interrupted run resumes
*inside* a fit, not only between units.
"""

from __future__ import annotations

import sys

import numpy as np

import jaxvr

from ..rundir import Table
from ..scenes import make_scene
from ._common import display, figure, note_resumed, plot_loss, solver_options, stop_if_interrupted


def _cameras(n_train, n_val, image_size, dt):
    allc = jaxvr.orbit(n_train + n_val, radius=3.0, image_size=(image_size,) * 2, width=2.9,
                       dtype=dt)
    k = n_train + n_val
    val_idx = [int(round((i + 0.5) * k / n_val)) % k for i in range(n_val)] if n_val else []
    train_idx = [i for i in range(k) if i not in val_idx]
    cams = [jaxvr.camera_at(allc, i) for i in range(k)]
    train = jaxvr.stack_cameras([cams[i] for i in train_idx])
    val = jaxvr.stack_cameras([cams[i] for i in val_idx]) if val_idx else None
    # both in one batch, training views first: the targets render in one program
    both = jaxvr.stack_cameras([cams[i] for i in train_idx + val_idx])
    return train, val, both


def run(ctx, cfg):
    from jaxvr.fitting import fit as fit_tf

    sc, fc = cfg.scene, cfg.fit
    scene = make_scene(sc)
    gt = scene.mixture(resolution=sc.tf_resolution)
    train, val, both = _cameras(fc.n_views, fc.validation_views, sc.image_size,
                                scene.volume.dtype)
    kw = {"method": fc.method, "n_slices": fc.n_slices}
    if fc.method != "post":
        kw["formula"] = fc.formula

    def targets():
        imgs = np.asarray(jaxvr.render(scene.volume, gt, both, **kw))
        n = train.eye.shape[0]
        out = {"_arrays": {"targets": imgs[:n]}}
        if val is not None:
            out["_arrays"]["val_targets"] = imgs[n:]
        return out

    ctx.unit("targets", targets)
    tgt = ctx.load_array("targets")
    vtgt = ctx.load_array("val_targets") if val is not None else None
    r = fc.tf_resolution
    tf0 = jaxvr.Grid.constant((r,) * scene.ndim, domain=list(gt.domain), tau=fc.initial_tau,
                              color=(0.5, 0.5, 0.5), dtype=scene.volume.dtype)

    def make(solver):
        uid = f"fit.{solver}"

        def unit():
            opts = solver_options(fc, solver)
            ckpt = ctx.dir / "arrays" / f"{uid}.ckpt.npz"
            res = fit_tf(scene.volume, train, tgt, tf0, solver=solver, loss=fc.loss,
                         regularizers={"laplacian": fc.laplacian} if fc.laplacian else None,
                         max_steps=fc.max_steps, solver_options=opts, checkpoint=ckpt,
                         checkpoint_every=fc.checkpoint_every,
                         resume=ckpt if ckpt.exists() else None,
                         progress=(sys.stderr.isatty() if ctx.progress is None
                                   else bool(ctx.progress)),
                         validation=(val, vtgt) if val is not None else None,
                         ground_truth_tf=gt, **kw)
            stop_if_interrupted(res)
            m = res.metrics
            images = {f"{uid}.view{i}": res.renders[i] for i in range(min(4, len(tgt)))}
            if res.val_renders is not None:
                images.update({f"{uid}.val{i}": res.val_renders[i]
                               for i in range(len(res.val_renders))})
            table = res.tf.table()
            return {"solver": res.solver, "status": res.status, "message": res.message,
                    "resumed": res.resumed,
                    "steps": res.steps, "best_step": res.best_step, "loss": res.loss,
                    "history": {k: np.asarray(v).tolist() for k, v in res.history.items()},
                    "timings": res.timings,
                    "metrics": {k: v for k, v in m.items() if not k.endswith("_per_view")},
                    "tf_error": res.tf_error,
                    "_images": images,
                    "_arrays": {f"{uid}.tau": np.asarray(table.tau)}}
        return uid, unit

    results = ctx.map_units([make(s) for s in fc.solvers], desc="fit")
    note_resumed(ctx, results)
    for i in range(min(4, len(tgt))):
        ctx.save_image(f"target.view{i}", tgt[i])
    if vtgt is not None:
        for i in range(len(vtgt)):
            ctx.save_image(f"target.val{i}", vtgt[i])

    rows = []
    for res in results:
        m, t, e = res["metrics"], res["timings"], res["tf_error"] or {}
        rows.append([res["solver"], res["status"], res["message"], res["steps"], res["loss"],
                     m.get("train_psnr"), m.get("val_psnr"), m.get("val_ssim"),
                     e.get("tau_rmse_occupied", e.get("tau_rmse")), t["compile"],
                     t["run"], t["per_step"]])
    ctx.add_table(Table(
        "fit", f"Fitting a {r}x{r} grid TF to {fc.n_views} views of the {scene.label} "
        f"({sc.image_size}² px, {fc.method}, {fc.n_slices} slices), {fc.validation_views} "
        "held out",
        ["solver", "status", "what happened", "steps", "final loss", "train PSNR", "val PSNR",
         "val SSIM",
         "TF tau RMSE (occupied, / max tau)", "compile (s)", "run (s)", "s/step"], rows,
        fmt={"train PSNR": ".2f", "val PSNR": ".2f", "val SSIM": ".4f", "compile (s)": ".1f",
             "run (s)": ".1f", "s/step": ".3f"},
        note="targets rendered from the ground-truth Gaussian mixture with the same method; "
             f"flat start tau = {fc.initial_tau:g}, grey."), headline=True)

    plot_loss(ctx, results, xlabel="step", ylabel="objective", title="loss history")

    if scene.ndim == 2:
        fig = figure(figsize=(3.0 * (len(results) + 1), 3.0))
        axes = fig.subplots(1, len(results) + 1, squeeze=False)[0]
        gt_tau = np.asarray(gt.table().tau)
        vmax = float(gt_tau.max()) or 1.0
        axes[0].imshow(gt_tau.T, origin="lower", aspect="auto", vmin=0, vmax=vmax)
        axes[0].set_title("ground-truth tau", fontsize=8)
        for ax, res in zip(axes[1:], results, strict=True):
            ax.imshow(ctx.load_array(f"fit.{res['solver']}.tau").T, origin="lower",
                      aspect="auto", vmin=0, vmax=vmax)
            ax.set_title(f"{res['solver']} tau", fontsize=8)
        for ax in axes:
            ax.set_xlabel("field 0 bin")
            ax.set_ylabel("field 1 bin")
        ctx.save_plot("tf", fig, title="TF extinction (value x gradient magnitude)",
                      caption="one colour scale: the ground truth's range")

    n_show = min(4, len(tgt))
    fig = figure(figsize=(2.0 * n_show, 2.0 * (len(results) + 1)))
    axes = fig.subplots(len(results) + 1, n_show, squeeze=False)
    for i in range(n_show):
        axes[0, i].imshow(display(tgt[i]))
        axes[0, i].set_title(f"target {i}", fontsize=8)
        for j, res in enumerate(results, start=1):
            img = jaxvr.io.read_exr(ctx.dir / "images" / f"fit.{res['solver']}.view{i}.exr")
            axes[j, i].imshow(display(img))
            axes[j, i].set_title(res["solver"], fontsize=8)
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    ctx.save_plot("views", fig, title="targets and fitted renders")

    ctx.add_images("Training targets", [(f"target.view{i}", f"target {i}")
                                        for i in range(n_show)])
    for res in results:
        ctx.add_images(f"{res['solver']}: fitted training views",
                       [(f"fit.{res['solver']}.view{i}", f"view {i}") for i in range(n_show)])
    if vtgt is not None:
        ctx.add_images("Held-out views: targets, then each solver",
                       [(f"target.val{i}", f"target (held out) {i}") for i in range(len(vtgt))]
                       + [(f"fit.{res['solver']}.val{i}", f"{res['solver']} {i}")
                          for res in results for i in range(len(vtgt))])
    best = max(results, key=lambda r: r["metrics"].get("val_psnr",
                                                        r["metrics"]["train_psnr"]))
    return {"title": f"{cfg.run_name}: fit a {scene.ndim}-D TF, {scene.label}",
            "summary": {"best solver": best["solver"], "status": best["status"],
                        "validation PSNR (dB)": best["metrics"].get("val_psnr"),
                        "train PSNR (dB)": best["metrics"]["train_psnr"],
                        "fit seconds (compile + run)": best["timings"]["compile"]
                        + best["timings"]["run"]}}
