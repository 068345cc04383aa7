"""`fit`: fit a transfer function to target views, step by step, with progress, checkpoints,
resume, Ctrl-C handling, and the metrics a fit is judged by.

The loop runs in Python around two compiled functions (the solver's `init` and one `step`,
compiled ahead of time so compile time is reported apart and reused between fits with the
same static configuration and shapes). After each step the loss is read back (one scalar), the
best iterate is kept, a tqdm bar shows step and loss, and every `checkpoint_every` steps the
parameters *and the solver state* are written atomically (`np.savez` to a temporary file in
the same directory, then `os.replace`), so `resume=` continues with exactly the steps an
uninterrupted run would have taken.
"""

import collections
import dataclasses
import math
import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .. import _checks
from .._render import METHODS, Integration, Schedule, render_values
from ..camera import Camera, camera_at, stack_cameras
from ..integrals import check_fields
from ..sharding import device_mesh
from ..tf._base import AbstractTF, TFTable
from ..volume import Volume
from ._checkpoint import load_checkpoint, restore, save_checkpoint
from ._metrics import image_metrics, tf_error
from ._objective import (
    LEAST_SQUARES_LOSSES,
    LOSSES,
    Objective,
    as_batched_camera,
    as_regularizers,
    check_masks,
    check_views,
    check_weights,
    composite,
    load_targets,
)
from ._solvers import BOUNDED_SOLVERS, CONVERGED, FAILED, make_driver

# The schedule fits render with unless given one: one tile per image and no empty-space
# skipping. A fitted TF (softplus) is never exactly empty, so skipping cannot skip, and it
# renders batched views one after another; tiles pad small images to a whole tile
# (docs/tuning.md).
FIT_SCHEDULE = Schedule(tile=None, skip_empty=False)

STATUSES = ("converged", "max_steps", "failed", "nonfinite", "interrupted", "stopped")


# --------------------------------------------------------------------------------------------
# result


@dataclasses.dataclass(frozen=True, kw_only=True)
class FitResult:
    """The outcome of `fit`.

    - `tf`: the fitted TF (the best iterate: lowest objective seen); `params`: its raw
      parameter arrays (`eqx.partition(tf, eqx.is_inexact_array)[0]`).
    - `status`: one of `STATUSES`: `"converged"` (the solver's own test), `"max_steps"`,
      `"failed"` (the solver reported a failure, see `message`), `"nonfinite"` (NaN/Inf in the
      parameters or loss: the best finite iterate is returned), `"interrupted"` (Ctrl-C; see
      `checkpoint`), `"stopped"` (the callback asked to stop). A failure is a status, never an
      exception. `message`: a sentence saying what happened.
    - `steps`: solver steps taken in total (including those before a resume); `best_step`.
    - `loss`: the objective at `tf`; `history`: `{"loss": (steps,)}` objective per step (and
      `"grad_norm"` `(steps,)` with `track_gradients=True`; NaN/Inf where non-finite). Entry k
      is the objective at the iterate the solver holds after step k + 1: its last accepted
      point for the optimistix trust-region and line-search solvers (whose first step only
      evaluates the start, so entry 0 is the start's loss), the new point for jaxopt, and the
      step's input for adam (optax reports the loss where it took the gradient).
    - `timings`: seconds: `compile` (ahead-of-time compile of init and step, 0 when reused),
      `init`, `run` (all steps), `per_step`, `metrics`, `total`.
    - `renders` `(N, H, W, 4)` at the training views; `val_renders` `(M, H, W, 4)` at the
      validation views (or None), NumPy float32.
    - `metrics`: `train_psnr`, `train_ssim` and, with validation views, `val_psnr`, `val_ssim`
      (dB / SSIM pooled over views; per-view arrays `(N,)` under `*_per_view`), computed with
      scikit-image on the compared channels (RGBA, or RGB over the background for `*_over`).
    - `tf_error`: with `ground_truth_tf`, relative RMS errors of `tau` and `tau*c` against the
      ground truth's exact bin means, over all bins and weighted by how many voxels fall in
      each bin (`*_occupied`: the part of the TF the data can determine); else None.
    - `checkpoint`: the last checkpoint written (path) or None.
    - `resumed`: with `resume`, a sentence saying from which step and file the fit went on
      (kept apart from `message`, which says how the fit ended, the same as an uninterrupted
      fit's); else None.
    """

    tf: AbstractTF
    params: Any
    status: str
    message: str
    solver: str
    steps: int
    best_step: int
    loss: float
    history: dict
    timings: dict
    renders: np.ndarray = dataclasses.field(repr=False)
    val_renders: np.ndarray | None = dataclasses.field(repr=False)
    metrics: dict
    tf_error: dict | None
    checkpoint: str | None
    resumed: str | None = None

    @property
    def converged(self) -> bool:
        """True when the solver's own convergence test stopped the fit."""
        return self.status == "converged"

    def summary(self) -> str:
        """A few lines: status, steps, loss, PSNR/SSIM, TF error and timings."""
        m = self.metrics
        lines = [f"{self.solver}: {self.status} after {self.steps} steps "
                 f"(best {self.best_step}), loss {self.loss:.4g} -- {self.message}"]
        if self.resumed:
            lines.append(self.resumed)
        psnr = [f"train PSNR {m['train_psnr']:.2f} dB, SSIM {m['train_ssim']:.4f}"]
        if "val_psnr" in m:
            psnr.append(f"validation PSNR {m['val_psnr']:.2f} dB, SSIM {m['val_ssim']:.4f}")
        lines.append("; ".join(psnr))
        if self.tf_error:
            lines.append("TF error: " + ", ".join(f"{k} {v:.3g}" for k, v in
                                                   self.tf_error.items()))
        t = self.timings
        lines.append(f"time: compile {t['compile']:.1f} s, run {t['run']:.1f} s "
                     f"({t['per_step']:.3f} s/step), total {t['total']:.1f} s")
        return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# compiled pieces (ahead of time, cached on the static configuration and the shapes)


@eqx.filter_jit
def _init(driver, objective, y):
    return driver.init(objective, y)


@eqx.filter_jit
def _step(driver, objective, y, state):
    return driver.step(objective, y, state)


@eqx.filter_jit
def _value_and_grad_norm(objective, y):
    loss, g = jax.value_and_grad(objective.loss_value)(y)
    leaves = jax.tree_util.tree_leaves(g)
    return loss, jnp.sqrt(sum(jnp.sum(x * x) for x in leaves))


_COMPILED: collections.OrderedDict = collections.OrderedDict()
_COMPILED_MAX = 32


def _cache_key(fn, args):
    dyn, stat = eqx.partition(args, eqx.is_array)
    stat_leaves, stat_def = jax.tree_util.tree_flatten(stat)
    dyn_leaves, dyn_def = jax.tree_util.tree_flatten(dyn)
    avals = tuple((tuple(x.shape), str(x.dtype), bool(getattr(x, "weak_type", False)))
                  for x in dyn_leaves)
    key = (fn, stat_def, tuple(stat_leaves), dyn_def, avals)
    hash(key)
    return key


def _compiled(fn, *args):
    """`(compiled, seconds)`: `fn.lower(*args).compile()`, reused for equal static parts and
    shapes (seconds 0 then)."""
    try:
        key = _cache_key(fn, args)
    except TypeError:  # an unhashable static leaf: compile, do not cache
        key = None
    if key is not None and key in _COMPILED:
        _COMPILED.move_to_end(key)
        return _COMPILED[key], 0.0
    t0 = time.perf_counter()
    compiled = fn.lower(*args).compile()
    dt = time.perf_counter() - t0
    if key is not None:
        _COMPILED[key] = compiled
        while len(_COMPILED) > _COMPILED_MAX:
            _COMPILED.popitem(last=False)
    return compiled, dt


# --------------------------------------------------------------------------------------------
# checkpoints


# --------------------------------------------------------------------------------------------
# metrics


# --------------------------------------------------------------------------------------------
# parameterisation for the bounded solvers


def to_bounded(tf: AbstractTF) -> AbstractTF:
    """The same TF with `parameterization="bounded"` (physical values as raw parameters, box
    bounds from `bounds()`), for jaxopt's box-constrained solvers: the same table `(R..., 4)`.
    Each TF class converts itself (`bounded()`: Grid, GaussianMixture and PiecewiseLinear);
    bounded TFs are returned as they are."""
    try:
        return tf.bounded()
    except ValueError as err:
        raise ValueError(f"solvers {BOUNDED_SOLVERS} need a TF with parameterization="
                         f"'bounded': {err}") from None


# --------------------------------------------------------------------------------------------
# fit


def _status_of(result) -> tuple[str, str]:
    """(status, message) for a failed optimistix step."""
    if result is None:
        return "nonfinite", "the parameters or the loss became NaN/Inf"
    if bool(result == optx.RESULTS.nonfinite):
        return "nonfinite", "the parameters became NaN/Inf: " + optx.RESULTS[result]
    return "failed", optx.RESULTS[result]


def _check_checkpoint_path(checkpoint) -> None:
    """`ValueError` naming `checkpoint` unless it can be written as a file: checked before the
    first step, since a path that is a folder would fail only at the end, losing the fit."""
    text = os.fspath(checkpoint)
    path = Path(text)
    if text.endswith((os.sep, "/")) or path.is_dir():
        raise ValueError(f"checkpoint {text!r} is a folder: give a file path, e.g. "
                         f"{os.path.join(text, 'fit.npz')!r}")
    if not path.parent.is_dir():
        raise ValueError(f"checkpoint {text!r}: its folder {str(path.parent)!r} does not exist")


def _checked_views(cameras, targets, masks, weights, validation):
    """The views of a fit, checked: batched cameras, targets `(N, H, W, C)`, masks
    `(N, H, W)`, weights `(N,)`, and the held-out `(cameras, targets)` or None."""
    cams = as_batched_camera(cameras, "cameras")
    tgt = load_targets(targets, "targets")
    check_views(cams, tgt, name="targets", camera_name="cameras")
    n, h, w = tgt.shape[:3]
    msk = check_masks(masks, (n, h, w), "masks")
    wts = check_weights(weights, n, "weights")
    val = None
    if validation is not None:
        if not (isinstance(validation, (tuple, list)) and len(validation) == 2):
            raise ValueError("validation must be a pair (cameras, targets)")
        vcams = as_batched_camera(validation[0], "validation[0] (cameras)")
        vtgt = load_targets(validation[1], "validation[1] (targets)")
        check_views(vcams, vtgt, name="validation[1] (targets)",
                    camera_name="validation[0] (cameras)")
        val = (vcams, vtgt)
    return cams, tgt, msk, wts, val


def _resumed(resume, ck, y, state, history, solver_name, init):
    """A fit's state from the checkpoint `ck` (`load_checkpoint(resume)`): `(y, state, best_y,
    best_loss, best_step, start, note)`; `history` (a dict of lists) is filled in place. A
    checkpoint of another solver gives its parameters and a fresh solver state (`init(y)`)."""
    y = restore(y, ck["params"], "parameter")
    best_y = restore(y, ck["best_params"], "parameter")
    best_loss, best_step, start = ck["best_loss"], ck["best_step"], ck["step"]
    for k in history:
        history[k] = list(np.asarray(ck["history"].get(k, np.full(start, np.nan))))
    if ck["meta"].get("solver") == solver_name:
        state = restore(state, ck["state"], "solver-state")
        note = f"resumed at step {start} from {os.fspath(resume)}"
    else:
        state = init(y)
        note = (f"resumed at step {start} from {os.fspath(resume)}; its solver "
                f"{ck['meta'].get('solver')!r} differs, so the solver state was re-initialised")
    return y, state, best_y, best_loss, best_step, start, note


def _final_renders(objective, params, val):
    """The renders `(N, H, W, 4)` of the training views at `params`, and of the held-out views
    (or None): in one batch where they can share it (one program to compile, not two)."""
    if val is None:
        return np.asarray(objective.render(params), np.float32), None
    cams, vcams = objective.cameras, val[0]
    if objective.devices is not None or vcams.image_size != cams.image_size or \
            vcams.projection != cams.projection or vcams.eye.dtype != cams.eye.dtype:
        return (np.asarray(objective.render(params), np.float32),
                np.asarray(objective.render(params, cameras=vcams), np.float32))
    both = stack_cameras([camera_at(c, i) for c in (cams, vcams) for i in range(c.eye.shape[0])])
    imgs = np.asarray(objective.render(params, cameras=both), np.float32)
    n = cams.eye.shape[0]
    return imgs[:n], imgs[n:]


def _view_metrics(renders, targets, val, val_renders, background):
    """PSNR/SSIM of the renders `(N, H, W, 4)` against the targets (composited over
    `background` for the `*_over` losses, else as they are), and of the held-out views' renders
    against theirs (`val = (cameras, targets)` or None)."""
    def compared(im):
        if background is None:
            return im
        return np.asarray(composite(jnp.asarray(im), tuple(background)))

    metrics = {}
    tm = image_metrics(compared(renders), compared(targets))
    metrics.update(train_psnr=tm["psnr"], train_ssim=tm["ssim"],
                   train_psnr_per_view=tm["psnr_per_view"],
                   train_ssim_per_view=tm["ssim_per_view"])
    if val is not None:
        vm = image_metrics(compared(val_renders), compared(val[1]))
        metrics.update(val_psnr=vm["psnr"], val_ssim=vm["ssim"],
                       val_psnr_per_view=vm["psnr_per_view"],
                       val_ssim_per_view=vm["ssim_per_view"])
    return metrics


def fit(
    volume: Volume,
    cameras: Camera,
    targets,
    tf: AbstractTF,
    *,
    solver="lm",
    method: str = "frustum",
    n_slices: int | None = None,
    slice_distance: float | None = None,
    integration: Integration | None = None,
    schedule: Schedule | None = None,
    loss: str = "l2",
    background=(1.0, 1.0, 1.0),
    regularizers=None,
    weights=None,
    masks=None,
    max_steps: int = 100,
    rtol: float = 1e-6,
    atol: float = 1e-9,
    solver_options: dict | None = None,
    checkpoint=None,
    checkpoint_every: int = 10,
    resume=None,
    progress: bool = True,
    callback: Callable | None = None,
    track_gradients: bool = False,
    validation=None,
    ground_truth_tf=None,
    devices=None,
    **options,
) -> FitResult:
    """Fit the TF `tf` so that renders of `volume` seen by `cameras` match `targets`.

    **Views.** `cameras`: a batched `Camera` of N views (`jaxvr.orbit`, `stack_cameras`), one
    camera, or a list. `targets`: premultiplied linear RGBA `(N, H, W, 4)` (or `(H, W, 4)` for
    one view), or EXR paths (`jaxvr.io.read_exr`). `masks` `(N, H, W)` in [0, 1] select pixels,
    `weights` `(N,)` weight views. `validation=(cameras, targets)`: held-out views, rendered at
    the end for PSNR/SSIM. Bad targets (wrong shape, NaN/Inf, count not matching the cameras)
    raise `ValueError` naming the argument and the shapes.

    **Rendering.** `method`, `n_slices`/`slice_distance`, `integration` (a `jaxvr.Integration`:
    formula, eps, lookup, surfaceness, shading) and `schedule` (a `jaxvr.Schedule`; default
    `FIT_SCHEDULE`: one tile, no empty-space skipping) are passed to `jaxvr.render` at every
    evaluation; keyword `options` named like their fields (`formula="engel"`, `eps=1e-4`,
    `surfaceness=...`, `skip_empty=True`) replace those fields, as in `render`.

    **Objective.** `loss`: `"l2"` (default; weighted mean squared error on RGBA), `"l1"`, or
    `"l2_over"`/`"l1_over"` (RGB composited over `background`). `regularizers`: `{"tv": w,
    "laplacian": w, "sparsity": w}` or `TotalVariation`/`Laplacian`/`Sparsity` objects, on the
    TF table. Least-squares solvers take residuals whose sum of squares is the objective.

    **Solver.** `solver`: one of `SOLVERS` (`"lm"`, `"gauss_newton"`, `"dogleg"`, `"bfgs"`,
    `"nonlinear_cg"`, `"adam"`, `"lbfgsb"`, `"projected_gradient"`), an optimistix solver, or
    an optax transformation. `solver_options`: `cg_steps` (least squares, default 20),
    `learning_rate` (adam, 0.05), jaxopt's `tol`, `history_size`, `maxls`, `stepsize`, ...
    The bounded jaxopt solvers need `parameterization="bounded"`: a softplus Grid,
    GaussianMixture or PiecewiseLinear is converted (the fitted TF is then bounded).
    `max_steps` counts solver steps in total (a resumed fit continues to the same total);
    `rtol`/`atol` are the solver's termination tolerances.

    **Running.** `progress`: a tqdm bar with step and loss. `checkpoint`: a `.npz` path written
    atomically every `checkpoint_every` steps and at the end; `resume`: a checkpoint path to
    continue from (parameters and solver state, so the steps are those of an uninterrupted
    run). Ctrl-C stops after the current step and returns the best result so far with status
    `"interrupted"`, having written a checkpoint (to `checkpoint`, or a temporary file) whose
    path is in the result. `callback(step, loss, tf)` runs after every step; returning True
    stops with status `"stopped"`. `track_gradients`: also record the norm of the objective's
    gradient at every iterate (one extra gradient per step).

    **Devices.** `devices`: render every evaluation's views split over several devices
    (`jaxvr.render_sharded`, `split="auto"`): `None` (default: one device, plain `render`), an
    int, a list of `jax.Device`, or a 1-D `Mesh` (`jaxvr.device_mesh`); the same fit as on one
    device up to float summation order. Several hosts: `jax.distributed.initialize()` first,
    then every process calls `fit` with the same arguments (see `jaxvr.sharding`).

    `ground_truth_tf`: a TF to report `tf_error` against. Returns a `FitResult`.
    """
    t_start = time.perf_counter()
    if not isinstance(volume, Volume):
        raise ValueError(f"volume must be a jaxvr.Volume, got {type(volume).__name__}")
    if not isinstance(tf, AbstractTF):
        raise ValueError(f"tf must be a jaxvr transfer function (Grid, GaussianMixture, ...), "
                         f"got {type(tf).__name__}")
    integration, schedule = render_values(
        integration, FIT_SCHEDULE if schedule is None else schedule, **options)
    formula = integration.formula
    check_fields(volume, tf, integration.surfaceness)
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if loss not in LOSSES:
        raise ValueError(f"loss must be one of {LOSSES}, got {loss!r}")
    max_steps = _checks.count(max_steps, "max_steps", minimum=0)
    checkpoint_every = _checks.count(checkpoint_every, "checkpoint_every")
    if checkpoint is not None:
        _check_checkpoint_path(checkpoint)
    # read (and so checked) before anything compiles: a file that is not a checkpoint is
    # named at once, not after the compile
    resumed_ck = load_checkpoint(resume) if resume is not None else None
    rtol = _checks.real(rtol, "rtol", lo=0)
    atol = _checks.real(atol, "atol", lo=0)
    if _checks.is_tracer(integration.eps):
        raise ValueError("eps must be a number for fit (it is a compile-time constant of every "
                         "render), not a traced value")
    integration = dataclasses.replace(integration, eps=_checks.real(integration.eps, "eps", lo=0))
    if callback is not None and not callable(callback):
        raise ValueError(f"callback must be callable (step, loss, tf) or None, got "
                         f"{type(callback).__name__}")
    if ground_truth_tf is not None:
        gt_ndim = getattr(ground_truth_tf, "ndim", None)
        if not isinstance(ground_truth_tf, (AbstractTF, TFTable)):
            raise ValueError(f"ground_truth_tf must be a transfer function or TFTable, got "
                             f"{type(ground_truth_tf).__name__}")
        if gt_ndim != volume.n_fields:
            raise ValueError(f"ground_truth_tf has {gt_ndim} dimensions but the volume has "
                             f"{volume.n_fields} fields")
    bg = np.asarray(background, np.float64)
    if bg.shape != (3,) or not np.all(np.isfinite(bg)):
        raise ValueError(f"background must be a finite RGB triple, got {background!r}")

    cams, tgt, msk, wts, val = _checked_views(cameras, targets, masks, weights, validation)

    # solver and parameterisation
    name = solver if isinstance(solver, str) else None
    if name in BOUNDED_SOLVERS:
        tf = to_bounded(tf)
    driver = make_driver(solver, tf=tf, rtol=float(rtol), atol=float(atol),
                         options=solver_options or {})
    if driver.least_squares and loss not in LEAST_SQUARES_LOSSES:
        raise ValueError(f"loss={loss!r} is not a sum of squares: least-squares solver "
                         f"{driver.name!r} needs loss in {LEAST_SQUARES_LOSSES}; use a "
                         f"minimiser ('adam', 'bfgs', 'nonlinear_cg', 'lbfgsb', ...) for L1")

    ropts = dict(method=method, n_slices=n_slices, slice_distance=slice_distance)
    objective = Objective.build(volume, cams, tgt, tf, masks=msk, weights=wts, loss=loss,
                                background=bg, regularizers=as_regularizers(regularizers),
                                render_options=ropts, integration=integration,
                                schedule=schedule,
                                devices=None if devices is None else device_mesh(devices=devices))
    y, _ = eqx.partition(tf, eqx.is_inexact_array)

    # compile (ahead of time, so compile time is apart) and initialise
    init_c, t_ci = _compiled(_init, driver, objective, y)
    t0 = time.perf_counter()
    state = init_c(driver, objective, y)
    jax.block_until_ready(state)
    t_init = time.perf_counter() - t0
    step_c, t_cs = _compiled(_step, driver, objective, y, state)
    grad_c, t_cg = (_compiled(_value_and_grad_norm, objective, y) if track_gradients
                    else (None, 0.0))
    t_compile = t_ci + t_cs + t_cg

    meta = {"solver": driver.name, "loss": loss, "formula": formula, "method": method,
            "params": [[list(x.shape), str(x.dtype)] for x in jax.tree_util.tree_leaves(y)]}
    history = {"loss": []}
    if track_gradients:
        history["grad_norm"] = []
    start, best_y, best_loss, best_step = 0, y, math.inf, 0
    resumed_note = None
    if resume is not None:
        y, state, best_y, best_loss, best_step, start, resumed_note = _resumed(
            resume, resumed_ck, y, state, history, driver.name,
            lambda y: init_c(driver, objective, y))

    status, message = "max_steps", (f"stopped after the step budget (max_steps={max_steps}) "
                                     "before the solver's convergence test was met")
    ckpt_path = os.fspath(checkpoint) if checkpoint is not None else None
    written = None

    def write(path):
        return save_checkpoint(path, y=y, state=state, step=step, history=history,
                               best_y=best_y, best_loss=best_loss, best_step=best_step,
                               meta=meta)

    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=int(max_steps), initial=start, desc=f"fit {driver.name}",
                   unit="step", dynamic_ncols=True)
    step = start
    t_run = 0.0
    try:
        while step < int(max_steps):
            t0 = time.perf_counter()
            out = step_c(driver, objective, y, state)
            loss_k = float(out.loss)
            code = int(out.code)
            t_run += time.perf_counter() - t0
            if track_gradients:
                _, gn = grad_c(objective, out.loss_y)
                history["grad_norm"].append(float(gn))
            history["loss"].append(loss_k)
            if math.isfinite(loss_k) and loss_k < best_loss:
                best_y, best_loss, best_step = out.loss_y, loss_k, step + 1
            step += 1
            if code == FAILED:
                status, message = _status_of(out.result)
                message += f" (at step {step})"
                break
            y, state = out.y, out.state
            if bar is not None:
                bar.update(1)
                bar.set_postfix_str(f"loss={loss_k:.4e}", refresh=False)
            if ckpt_path is not None and step % int(checkpoint_every) == 0:
                written = write(ckpt_path)
            if callback is not None and callback(step, loss_k, objective.tf(y)) is True:
                status, message = "stopped", f"the callback stopped the fit at step {step}"
                break
            if code == CONVERGED:
                status, message = "converged", f"the solver converged at step {step}"
                break
    except KeyboardInterrupt:
        path = ckpt_path or os.path.join(tempfile.gettempdir(),
                                         f"jaxvr-fit-{os.getpid()}-{int(time.time())}.npz")
        written = write(path)
        status = "interrupted"
        message = (f"interrupted after step {step}; checkpoint with the solver state at "
                   f"{written} (continue with resume={written!r})")
    finally:
        if bar is not None:
            bar.close()
    if ckpt_path is not None and status != "interrupted" and step > start:
        written = write(ckpt_path)
    if not math.isfinite(best_loss):  # no finite step at all: keep the start
        best_y, best_step = y if _finite_tree(y) else best_y, step

    # results and metrics
    t0 = time.perf_counter()
    fitted = objective.tf(best_y)
    renders, val_renders = _final_renders(objective, best_y, val)
    final_loss = float(objective.loss_value(best_y)) if not math.isfinite(best_loss) \
        else best_loss
    if not math.isfinite(final_loss) and status in ("max_steps", "converged"):
        # a solver may end its budget (or its test) without ever seeing a finite loss
        status = "nonfinite"
        message = (f"the loss was NaN/Inf at every step ({step} steps) and at the start: a "
                   f"render is not finite (eps=0 over empty bins, say)")
    metrics = _view_metrics(renders, tgt, val, val_renders,
                            bg if loss.endswith("_over") else None)
    err = tf_error(fitted, ground_truth_tf, volume=volume) if ground_truth_tf is not None \
        else None
    t_metrics = time.perf_counter() - t0
    n_run = step - start
    timings = {"compile": t_compile, "init": t_init, "run": t_run,
               "per_step": t_run / n_run if n_run else 0.0, "metrics": t_metrics,
               "total": time.perf_counter() - t_start}
    return FitResult(
        tf=fitted, params=best_y, status=status, message=message, solver=driver.name,
        steps=step, best_step=best_step, loss=final_loss,
        history={k: np.asarray(v, np.float64) for k, v in history.items()},
        timings=timings, renders=renders, val_renders=val_renders, metrics=metrics,
        tf_error=err, checkpoint=written, resumed=resumed_note,
    )


def _finite_tree(tree) -> bool:
    return all(bool(np.all(np.isfinite(np.asarray(x)))) for x in jax.tree_util.tree_leaves(tree))
