"""Shared pieces of the experiment kinds: timing, error figures, images for plots."""

from __future__ import annotations

import os
import statistics
import time

import jax
import numpy as np

from ..config import valid_combos  # noqa: F401  (the kinds take it from here)


def timed(fn, repeats: int):
    """Call `fn()` once (compile + run), then `repeats` times; every result is waited for
    (`block_until_ready`). Returns `(last result, {"first_call_s", "run_s" (median of the
    repeats), "compile_s" (first call minus the median, >= 0), "runs_s" (all)})`."""
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    runs = []
    for _ in range(int(repeats)):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn())
        runs.append(time.perf_counter() - t0)
    med = statistics.median(runs) if runs else first
    return out, {"first_call_s": first, "run_s": med, "compile_s": max(first - med, 0.0),
                 "runs_s": runs}


def solver_options(fc, solver: str) -> dict:
    """`jaxvr.fit`'s `solver_options` from a `FitConfig`: adam's learning rate, the
    least-squares solvers' CG iterations per step."""
    if solver == "adam":
        return {"learning_rate": fc.learning_rate}
    if solver in ("lm", "gauss_newton", "dogleg"):
        return {"cg_steps": fc.cg_steps}
    return {}


def stop_if_interrupted(result) -> None:
    """Re-raise a fit's Ctrl-C: a `FitResult` with status `"interrupted"` (its checkpoint
    written) stops the run as interrupted, so that its unit is not committed and the next run
    resumes the fit from the checkpoint instead of recording a partial result as done."""
    if result.status == "interrupted":
        raise KeyboardInterrupt(f"{result.solver}: {result.message}")


def note_resumed(ctx, results) -> None:
    """A run note for each fit unit that went on from a checkpoint (its `resumed` sentence, the
    path relative to the run directory): said once, apart from the tables, which read the same
    as an uninterrupted run's."""
    for res in results:
        if res.get("resumed"):
            ctx.note(f"fit {res['solver']}: " + res["resumed"].replace(f"{ctx.dir}{os.sep}", ""))


def display(rgba, background=(1.0, 1.0, 1.0)) -> np.ndarray:
    """sRGB `(H, W, 3)` in [0, 1] of a premultiplied linear image over `background`."""
    import jaxvr.io

    a = np.nan_to_num(np.asarray(rgba, np.float64))
    rgb = a[..., :3] + (1.0 - a[..., 3:4]) * np.asarray(background)
    return jaxvr.io.srgb_encode(np.clip(rgb, 0, 1))


def error_image(img, ref, scale: float = 10.0) -> np.ndarray:
    """`scale x |img - ref|` (max over channels) as an opaque grey RGBA image."""
    d = np.max(np.abs(np.nan_to_num(np.asarray(img, np.float64)) - np.asarray(ref)), axis=-1)
    g = np.clip(scale * d, 0, 1)
    return np.stack([g, g, g, np.ones_like(g)], axis=-1).astype(np.float32)


def figure(*, figsize=(6.0, 4.0)):
    """A matplotlib `Figure` not tied to pyplot (no global backend state)."""
    from matplotlib.figure import Figure

    return Figure(figsize=figsize, layout="constrained")


def plot_loss(ctx, results, *, xlabel: str, ylabel: str, title: str) -> None:
    """Save the objective per step of each fit result (`{"solver", "history": {"loss"}}`) as
    one semilog plot named `loss`."""
    fig = figure()
    ax = fig.add_subplot()
    for res in results:
        h = np.asarray(res["history"]["loss"], np.float64)
        ax.semilogy(np.arange(1, len(h) + 1), h, label=res["solver"])
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend()
    ctx.save_plot("loss", fig, title=title)
