"""Every solver on the TF-recovery problem, and the eps-ratio comparison; writes
docs/fit-solvers.md.

The problem (issue 4): the default scene (Marschner-Lobb density x gradient magnitude), 8
orthographic views on a sphere (`jaxvr.orbit`), targets rendered with a known 2-component
Gaussian-mixture 2-D TF (frustum method, kraus), a dense grid TF fitted from a flat start
(tau = 1, grey), scored on 4 held-out views between the training ones.

Table 1: each solver with its step budget: steps, status, compile and run time, final loss,
training and held-out PSNR/SSIM, TF error (relative RMS of tau over the bins the data
occupies). Table 2: one solver with `formula="kraus"`, `"engel"` and kraus with `eps=0`, from
the flat start and from an all-zero start, with the objective's gradient recorded at every
iterate (`track_gradients=True`): how many iterates had a non-finite gradient, what the
solver reported, what it reached.

    python experiments/fit_solvers.py --small     # CI-sized: 32^3, 16^2 views, 16 x 16 grid
    python experiments/fit_solvers.py             # 64^3, 128^2 views, 32 x 32 grid (hours)
    python experiments/fit_solvers.py --small --only lm adam --out /tmp/fit-solvers.md
"""

import argparse
import dataclasses
import os
import platform
import sys
import time

import jax
import numpy as np

import jaxvr
from jaxvr.fitting import FIT_SCHEDULE, fit


@dataclasses.dataclass(frozen=True)
class Config:
    name: str
    n_volume: int
    image: int
    n_slices: int
    bins: int
    steps: dict  # solver -> (max_steps, solver_options)
    formula_solver: str
    formula_steps: int


SMALL = Config(
    name="small", n_volume=32, image=16, n_slices=32, bins=16,
    steps={"lm": (30, {"cg_steps": 10}), "gauss_newton": (30, {"cg_steps": 10}),
           "dogleg": (30, {"cg_steps": 10}), "bfgs": (100, {}), "nonlinear_cg": (100, {}),
           "adam": (300, {"learning_rate": 0.05}), "lbfgsb": (60, {}),
           "projected_gradient": (100, {})},
    formula_solver="lm", formula_steps=20)
FULL = Config(
    name="full", n_volume=64, image=128, n_slices=64, bins=32,
    steps={"lm": (40, {"cg_steps": 20}), "gauss_newton": (40, {"cg_steps": 20}),
           "dogleg": (40, {"cg_steps": 20}), "bfgs": (200, {}), "nonlinear_cg": (200, {}),
           "adam": (400, {"learning_rate": 0.05}), "lbfgsb": (150, {}),
           "projected_gradient": (200, {})},
    formula_solver="lm", formula_steps=40)


def ground_truth(g1: float) -> jaxvr.GaussianMixture:
    """The known TF: two Gaussians on (density, gradient magnitude), orange and blue."""
    return jaxvr.GaussianMixture(
        [[0.35, 0.45 * g1], [0.7, 0.25 * g1]], [[0.06, 0.15 * g1], [0.06, 0.12 * g1]],
        [6.0, 3.0], [[1.0, 0.5, 0.2], [0.2, 0.6, 1.0]],
        domain=[(0.0, 1.0), (0.0, g1)], resolution=(64, 64))


def held_out_cameras(n: int, size: int) -> jaxvr.Camera:
    """Views on a tilted ring, between the training lattice's."""
    cams = []
    for k in range(n):
        phi = 2 * np.pi * (k + 0.5) / n + 0.4
        d = np.array([np.cos(phi), np.sin(phi), 0.36 * (-1) ** k])
        cams.append(jaxvr.look_at(3.0 * d / np.linalg.norm(d), (0.0, 0.0, 0.0),
                                  image_size=(size, size), width=2.4))
    return jaxvr.stack_cameras(cams)


def problem(cfg: Config, formula: str = "kraus") -> dict:
    vol = jaxvr.datasets.default_scene(n=cfg.n_volume)
    g1 = float(np.ceil(vol.value_range(field=1)[1] * 10) / 10)
    truth = ground_truth(g1)
    cams = jaxvr.orbit(8, radius=3.0, image_size=(cfg.image, cfg.image), width=2.4)
    vcams = held_out_cameras(4, cfg.image)
    render = dict(method="frustum", formula=formula, n_slices=cfg.n_slices)
    return dict(vol=vol, truth=truth, cams=cams, vcams=vcams, render=render,
                targets=np.asarray(jaxvr.render(vol, truth, cams, **render,
                                                schedule=FIT_SCHEDULE)),
                vtargets=np.asarray(jaxvr.render(vol, truth, vcams, **render,
                                                 schedule=FIT_SCHEDULE)))


def run_fit(p: dict, cfg: Config, solver: str, steps: int, options: dict, *, tau=1.0,
            parameterization="softplus", formula=None, eps=None, track=False):
    start = jaxvr.Grid.constant((cfg.bins, cfg.bins), domain=p["truth"].domain, tau=tau,
                                color=(0.5, 0.5, 0.5), parameterization=parameterization)
    render = dict(p["render"])
    if formula is not None:
        render["formula"] = formula
    if eps is not None:
        render["eps"] = eps
    return fit(p["vol"], p["cams"], p["targets"], start, solver=solver, solver_options=options,
               max_steps=steps, validation=(p["vcams"], p["vtargets"]),
               ground_truth_tf=p["truth"], track_gradients=track, progress=False, **render)


def fmt(x, spec=".3g"):
    if x is None:
        return "-"
    if isinstance(x, float) and not np.isfinite(x):
        return str(x)
    return format(x, spec)


def solver_table(cfg: Config, only) -> list[str]:
    p = problem(cfg)
    rows = ["| solver | steps | status | compile s | run s | s/step | final loss | train PSNR "
            "| held-out PSNR | held-out SSIM | TF err (occupied) |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    for solver, (steps, options) in cfg.steps.items():
        if only and solver not in only:
            continue
        print(f"[{cfg.name}] {solver} ({steps} steps, {options}) ...", flush=True)
        r = run_fit(p, cfg, solver, steps, options)
        print("   " + r.summary().replace("\n", "\n   "), flush=True)
        t, m = r.timings, r.metrics
        opt = ", ".join(f"{k}={v}" for k, v in options.items())
        rows.append(
            f"| {solver}{f' ({opt})' if opt else ''} | {r.steps} | {r.status} | "
            f"{t['compile']:.1f} | {t['run']:.1f} | {t['per_step']:.3f} | {fmt(r.loss)} | "
            f"{m['train_psnr']:.2f} | {m['val_psnr']:.2f} | {m['val_ssim']:.4f} | "
            f"{fmt(r.tf_error['tau_rmse_occupied'])} |")
    return rows


def formula_table(cfg: Config) -> list[str]:
    rows = ["| formula | start | solver | status | steps | non-finite gradients | final loss "
            "| held-out PSNR | message |", "|---|---|---|---|---|---|---|---|---|"]
    main = (cfg.formula_solver, cfg.formula_steps)
    starts = {"flat": ("flat tau=1 (softplus)", 1.0, "softplus"),
              "zero": ("all-zero, softplus (tau floor 1e-6)", 0.0, "softplus"),
              "zero_bounded": ("all-zero, bounded (tau = 0 exactly)", 0.0, "bounded")}
    cases = [("kraus", None, "flat", main), ("engel", None, "flat", main),
             ("kraus", 0.0, "flat", main), ("kraus", None, "zero", main),
             ("engel", None, "zero", main), ("kraus", 0.0, "zero", main),
             ("kraus", None, "zero", ("adam", 3 * cfg.formula_steps)),
             ("kraus", None, "zero_bounded", ("lbfgsb", 3 * cfg.formula_steps)),
             ("engel", None, "zero_bounded", ("lbfgsb", 3 * cfg.formula_steps)),
             ("kraus", 0.0, "zero_bounded", ("lbfgsb", 3 * cfg.formula_steps))]
    problems = {}
    for formula, eps, start, (solver, steps) in cases:
        if formula not in problems:
            problems[formula] = problem(cfg, formula)
        p = problems[formula]
        label = f"{formula}" + (" eps=0" if eps == 0.0 else "")
        text, tau, param = starts[start]
        print(f"[{cfg.name}] {label}, {text}, {solver} ...", flush=True)
        r = run_fit(p, cfg, solver, steps, cfg.steps[solver][1], tau=tau,
                    parameterization=param, formula=formula, eps=eps, track=True)
        g = r.history["grad_norm"]
        bad = int(np.sum(~np.isfinite(g)))
        print("   " + r.summary().replace("\n", "\n   "), flush=True)
        rows.append(f"| {label} | {text} | {solver} | {r.status} | {r.steps} | "
                    f"{bad} of {len(g)} | {fmt(r.loss)} | {r.metrics['val_psnr']:.2f} | "
                    f"{r.message} |")
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--small", action="store_true", help="the CI-sized configuration")
    ap.add_argument("--only", nargs="*", default=None, help="solvers to run (table 1)")
    ap.add_argument("--skip-formulas", action="store_true")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "..", "docs",
                                                  "fit-solvers.md"))
    args = ap.parse_args(argv)
    cfg = SMALL if args.small else FULL
    t0 = time.time()
    table1 = solver_table(cfg, args.only)
    table2 = [] if args.skip_formulas else formula_table(cfg)
    cmd = "python experiments/fit_solvers.py" + (" --small" if args.small else "")
    lines = [
        "# TF fitting: solvers side by side, and the eps-ratio", "",
        f"Generated by `{cmd}` ({cfg.name} configuration) on {platform.node() or 'this machine'}"
        f" ({os.cpu_count()} cores, JAX {jax.__version__} {jax.default_backend()}), "
        f"{time.strftime('%Y-%m-%d')}, {time.time() - t0:.0f} s in all. Times are wall "
        "seconds on a shared machine: compare them within one table.", "",
        f"Problem: default scene {cfg.n_volume}^3 (density x gradient magnitude), 8 views on a "
        f"sphere at {cfg.image}^2, frustum method, {cfg.n_slices} slices, targets from a "
        f"2-Gaussian ground-truth TF; a {cfg.bins} x {cfg.bins} grid TF fitted from a flat "
        "start (tau = 1, grey), PSNR/SSIM on 4 held-out views. Loss: mean squared error on "
        "premultiplied RGBA (so train PSNR = -10 log10 loss). TF error: relative RMS of tau "
        "against the ground truth's bin means, weighted by voxel occupancy.", "",
        "## Solvers", "", *table1, "",
    ]
    if table2:
        lines += [
            "## The eps-ratio (kraus) against Engel's colour and eps = 0", "",
            "The same recovery fit with each colour formula, the gradient of the objective "
            "evaluated at every iterate (`track_gradients=True`). Targets are rendered with "
            "the formula being fitted (each can be matched exactly). All-zero starts: "
            "`Grid.constant(tau=0)`, which a softplus grid floors at tau = 1e-6, and a "
            "bounded grid holding exact zeros (fitted with jaxopt's L-BFGS-B in its box).", "",
            *table2, ""]
    text = "\n".join(lines)
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        f.write(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
