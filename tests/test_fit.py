"""Fitting TFs to target views: the objective (losses, regularisers, residual form) against
finite differences, CGLS against a dense solve, recovery of a known 2-D TF from 8 views, the
kraus fit's gradients finite at every step, checkpoints and resume, clear errors for bad
targets, and the examples as smoke tests.

Heavier versions (32 x 32 grid, 128^2 views, every solver) live in
`experiments/fit_solvers.py`; numbers in docs/fit-solvers.md.
"""

import os
import subprocess
import sys

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxvr
from jaxvr.fitting import (
    CGLS,
    FIT_SCHEDULE,
    SOLVERS,
    FitResult,
    Laplacian,
    Objective,
    Sparsity,
    TotalVariation,
    fit,
    load_checkpoint,
    to_bounded,
)
from jaxvr.fitting._objective import as_regularizers, check_views

from .helpers import assert_close, assert_finite, fd_jvp

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# --------------------------------------------------------------------------------------------
# the recovery problem (CI size): default scene 32^3, 8 views on a sphere at 16^2, 32 slices,
# a 2-component Gaussian-mixture ground truth on (value, gradient magnitude)

N_VOL, SIZE, N_VIEWS, N_SLICES, BINS = 32, 16, 8, 32, 16
RENDER = dict(method="frustum", formula="kraus", n_slices=N_SLICES)


def held_out_cameras(n, size, *, radius=3.0, width=2.4, dtype=jnp.float32):
    """Views between the training lattice's: on a ring tilted 20 degrees."""
    cams = []
    for k in range(n):
        phi = 2 * np.pi * (k + 0.5) / n + 0.4
        d = np.array([np.cos(phi), np.sin(phi), 0.36 * (-1) ** k])
        cams.append(jaxvr.look_at(radius * d / np.linalg.norm(d), (0.0, 0.0, 0.0),
                                  image_size=(size, size), width=width, dtype=dtype))
    return jaxvr.stack_cameras(cams)


def ground_truth(g1, *, dtype=jnp.float32):
    return jaxvr.GaussianMixture(
        [[0.35, 0.45 * g1], [0.7, 0.25 * g1]], [[0.06, 0.15 * g1], [0.06, 0.12 * g1]],
        [6.0, 3.0], [[1.0, 0.5, 0.2], [0.2, 0.6, 1.0]],
        domain=[(0.0, 1.0), (0.0, g1)], resolution=(64, 64), dtype=dtype)


@pytest.fixture(scope="module")
def problem():
    vol = jaxvr.datasets.default_scene(n=N_VOL)
    g1 = float(np.ceil(vol.value_range(field=1)[1] * 10) / 10)
    truth = ground_truth(g1)
    cams = jaxvr.orbit(N_VIEWS, radius=3.0, image_size=(SIZE, SIZE), width=2.4)
    vcams = held_out_cameras(N_VIEWS, SIZE)  # as many as training views: one compiled render
    targets = np.asarray(jaxvr.render(vol, truth, cams, **RENDER, schedule=FIT_SCHEDULE))
    vtargets = np.asarray(jaxvr.render(vol, truth, vcams, **RENDER, schedule=FIT_SCHEDULE))
    domain = truth.domain
    return dict(vol=vol, truth=truth, cams=cams, vcams=vcams, targets=targets,
                vtargets=vtargets, domain=domain)


def flat_start(domain, *, tau=1.0, bins=BINS, parameterization="softplus"):
    return jaxvr.Grid.constant((bins, bins), domain=domain, tau=tau, color=(0.5, 0.5, 0.5),
                               parameterization=parameterization)


# --------------------------------------------------------------------------------------------
# the objective in float64: residual form and gradient against finite differences

F64 = jnp.float64


def small_objective(loss="l2", regularizers=None):
    base = jaxvr.datasets.default_scene(n=10)
    vol = jaxvr.Volume(np.asarray(base.fields, np.float64), spacing=base.spacing,
                       origin=base.origin, names=base.names)
    g1 = vol.value_range(field=1)[1]
    cams = jaxvr.orbit(2, radius=3.0, image_size=(6, 6), width=2.4, dtype=F64)
    rng = np.random.default_rng(0)
    targets = rng.uniform(0.0, 0.6, (2, 6, 6, 4))
    masks = rng.uniform(0.2, 1.0, targets.shape[:3])
    weights = np.array([1.0, 0.5])
    tau = rng.uniform(0.5, 4.0, (5, 5))
    color = rng.uniform(0.1, 0.9, (5, 5, 3))
    tf = jaxvr.Grid.from_table(tau, color, domain=[(0.0, 1.0), (0.0, g1)], dtype=F64)
    obj = Objective.build(vol, cams, targets, tf, masks=masks, weights=weights, loss=loss,
                          background=np.array([0.2, 0.4, 0.9]),
                          regularizers=as_regularizers(regularizers),
                          render_options=dict(method="frustum", formula="kraus", n_slices=8))
    params, _ = eqx.partition(tf, eqx.is_inexact_array)
    return obj, params


REGS = {"tv": 1e-3, "laplacian": 1e-3, "sparsity": 1e-4}


@pytest.mark.parametrize("loss", ["l2", "l2_over"])
def test_residuals_sum_of_squares_is_the_loss(loss):
    obj, p = small_objective(loss, REGS)
    r = obj.residuals(p)
    assert_close(jnp.sum(r * r), obj.loss_value(p), rtol=1e-12, what="sum r^2 vs loss")
    data = obj.data_loss(p)
    regs = obj.regularizer_losses(p)
    assert len(regs) == 3 and all(float(x) > 0 for x in regs)
    assert_close(data + sum(regs), obj.loss_value(p), rtol=1e-12)


def test_l1_has_no_residual_form():
    obj, p = small_objective("l1")
    with pytest.raises(ValueError, match="least-squares"):
        obj.residuals(p)


@pytest.mark.parametrize("loss", ["l2", pytest.param("l1_over", marks=pytest.mark.slow)])
def test_objective_gradient_matches_finite_differences(loss):
    """The whole fit objective (render, masks, weights, loss, three regularisers) in float64:
    reverse-mode gradient and forward-mode JVP against a central finite difference."""
    obj, p = small_objective(loss, REGS)
    v = jax.tree_util.tree_map(
        lambda x: jnp.asarray(np.random.default_rng(1).standard_normal(x.shape), F64), p)
    f = eqx.filter_jit(lambda q: obj.loss_value(q))
    g = jax.grad(obj.loss_value)(p)
    assert_finite(g, what="objective gradient")
    directional = sum(jnp.sum(a * b) for a, b in zip(jax.tree_util.tree_leaves(g),
                                                     jax.tree_util.tree_leaves(v), strict=True))
    fd = fd_jvp(f, p, v, rel_step=1e-6)
    _, jvp = jax.jvp(obj.loss_value, (p,), (v,))
    assert_close(directional, fd, rtol=2e-6, atol=1e-12, what="grad . v vs finite difference")
    assert_close(jvp, directional, rtol=1e-10, what="forward vs reverse")


def test_least_squares_jacobian_matches_finite_differences():
    """J v of the residuals the least-squares solvers linearise, against finite differences."""
    obj, p = small_objective("l2", REGS)
    v = jax.tree_util.tree_map(
        lambda x: jnp.asarray(np.random.default_rng(2).standard_normal(x.shape), F64), p)
    _, jv = jax.jvp(obj.residuals, (p,), (v,))
    fd = fd_jvp(eqx.filter_jit(lambda q: obj.residuals(q)), p, v, rel_step=1e-6)
    scale = float(jnp.max(jnp.abs(fd)))
    assert_close(jv, fd, atol=1e-6 * scale, what="J v vs finite difference")


# --------------------------------------------------------------------------------------------
# pieces


def test_regularizers_on_simple_tables():
    dom = [(0.0, 1.0), (0.0, 1.0)]
    flat = jaxvr.Grid.from_table(np.full((4, 5), 2.0), np.full((4, 5, 3), 0.5), domain=dom,
                                 parameterization="bounded", dtype=F64).table()
    assert_close(Laplacian(weight=1.0).value(flat), 0.0, atol=1e-15)
    assert_close(TotalVariation(weight=1.0, delta=1e-3).value(flat), 1e-3, rtol=1e-12)
    assert_close(Sparsity(weight=1.0, delta=0.0).value(flat), 2.0, rtol=1e-12)
    step = np.zeros((4, 5))
    step[2:] = 1.0
    t = jaxvr.Grid.from_table(step, np.zeros((4, 5, 3)), domain=dom, parameterization="bounded",
                              dtype=F64).table()
    # one jump of 1 in tau between rows 1 and 2 (5 of the 4 * 5 * 4 values), none in colour
    assert_close(TotalVariation(weight=1.0, delta=0.0).value(t), 5 / 80, rtol=1e-12)
    with pytest.raises(ValueError, match="unknown name"):
        as_regularizers({"smooth": 1.0})
    assert as_regularizers({"tv": 0.0}) == ()


def test_cgls_matches_dense_minimum_norm_solution():
    import lineax as lx

    rng = np.random.default_rng(3)
    a = rng.standard_normal((40, 12)) @ np.diag([1.0] * 9 + [0.0] * 3)  # rank 9
    b = rng.standard_normal(40)
    op = lx.MatrixLinearOperator(jnp.asarray(a))
    sol = lx.linear_solve(op, jnp.asarray(b), CGLS(max_steps=50), throw=False)
    assert sol.result == lx.RESULTS.successful
    expected = np.linalg.lstsq(a, b, rcond=None)[0]
    assert_close(sol.value, expected, atol=1e-10, what="CGLS vs lstsq (minimum norm)")
    # truncated: 3 iterations still succeed and reduce the residual
    short = lx.linear_solve(op, jnp.asarray(b), CGLS(max_steps=3), throw=False)
    assert short.result == lx.RESULTS.successful
    assert np.linalg.norm(a @ np.asarray(short.value) - b) < np.linalg.norm(b)


def test_to_bounded_keeps_the_table(problem):
    tf = flat_start(problem["domain"], tau=2.0)
    ramp = jnp.linspace(-1, 1, BINS, dtype=jnp.float32)[:, None]
    tf = eqx.tree_at(lambda m: m.raw_tau, tf, tf.raw_tau + ramp)
    b = to_bounded(tf)
    assert b.parameterization == "bounded"
    assert_close(b.table().tau, tf.table().tau, rtol=1e-6)
    assert_close(b.table().tau_c, tf.table().tau_c, rtol=1e-6, atol=1e-7)
    g = to_bounded(problem["truth"])
    assert_close(g.table().tau, problem["truth"].table().tau, rtol=1e-4, atol=1e-5)


# --------------------------------------------------------------------------------------------
# bad input


def test_bad_targets_raise_clear_errors(problem):
    vol, cams, tgt = problem["vol"], problem["cams"], problem["targets"]
    tf = flat_start(problem["domain"])
    with pytest.raises(ValueError, match=r"targets: .*\(8, 16, 16, 4\).*\(8, 16, 16, 3\)"):
        fit(vol, cams, tgt[..., :3], tf, progress=False)
    with pytest.raises(ValueError, match=r"targets: 5 target views .* cameras has 8 views"):
        fit(vol, cams, tgt[:5], tf, progress=False)
    with pytest.raises(ValueError, match=r"targets: images are \(8, 8\)"):
        fit(vol, cams, tgt[:, :8, :8], tf, progress=False)
    bad = tgt.copy()
    bad[3, 2, 2, 1] = np.nan
    with pytest.raises(ValueError, match=r"targets: 1 NaN/Inf values in views \[3\]"):
        fit(vol, cams, bad, tf, progress=False)
    neg = tgt.copy()
    neg[2, 1, 1, 0] = -0.5
    with pytest.raises(ValueError, match=r"targets: values down to -0.5 \(view 2,.* >= 0"):
        fit(vol, cams, neg, tf, progress=False)
    with pytest.raises(ValueError, match=r"opacity .* reaches 255 \(view 0.*divided by 255"):
        fit(vol, cams, np.concatenate([tgt[..., :3], np.full_like(tgt[..., 3:], 255.0)], -1), tf,
            progress=False)
    noisy = tgt.copy()
    noisy[..., 3] += 5e-4
    noisy[0, 0, 0, 0] = -5e-4  # float noise around [0, 1] is no error
    check_views(cams, noisy)
    with pytest.raises(ValueError, match=r"masks: expected shape \(N, H, W\)"):
        fit(vol, cams, tgt, tf, masks=np.ones((8, 16)), progress=False)
    with pytest.raises(ValueError, match=r"weights: expected shape \(N,\)"):
        fit(vol, cams, tgt, tf, weights=np.ones(3), progress=False)
    with pytest.raises(ValueError, match=r"weights: .* >= 0"):
        fit(vol, cams, tgt, tf, weights=-np.ones(8), progress=False)
    with pytest.raises(ValueError, match=r"validation\[1\] \(targets\): 5 target views"):
        fit(vol, cams, tgt, tf, validation=(problem["vcams"], tgt[:5]), progress=False)
    with pytest.raises(ValueError, match="not a sum of squares"):
        fit(vol, cams, tgt, tf, loss="l1", solver="lm", progress=False)
    with pytest.raises(ValueError, match="solver must be one of"):
        fit(vol, cams, tgt, tf, solver="newton", progress=False)
    with pytest.raises(ValueError, match="cg_steps_typo"):
        fit(vol, cams, tgt, tf, solver_options={"cg_steps_typo": 3}, progress=False)
    with pytest.raises(FileNotFoundError):
        fit(vol, cams, ["/nonexistent/target.exr"] * 8, tf, progress=False)


# --------------------------------------------------------------------------------------------
# recovery of a known TF, and the kraus fit's gradients at every step

# Measured here (see docs/fit-solvers.md): what the CI problem reaches with this budget.
RECOVERY_SOLVER, RECOVERY_STEPS, RECOVERY_OPTIONS = "lm", 12, {"cg_steps": 10}
RECOVERY_MIN_VAL_PSNR = 40.0


@pytest.fixture(scope="module")
def recovered(problem):
    p = problem
    return fit(p["vol"], p["cams"], p["targets"], flat_start(p["domain"]),
               solver=RECOVERY_SOLVER, solver_options=RECOVERY_OPTIONS,
               max_steps=RECOVERY_STEPS, validation=(p["vcams"], p["vtargets"]),
               ground_truth_tf=p["truth"], track_gradients=True, progress=False, **RENDER)


def test_recovery_from_a_flat_start(recovered, problem):
    r = recovered
    print("\n" + r.summary())
    assert isinstance(r, FitResult)
    assert r.status in ("max_steps", "converged"), r.message
    assert r.renders.shape == problem["targets"].shape
    assert r.val_renders.shape == problem["vtargets"].shape
    assert r.metrics["val_psnr"] >= RECOVERY_MIN_VAL_PSNR
    assert r.metrics["val_ssim"] > 0.9
    loss = r.history["loss"]
    assert loss.shape == (r.steps,) and loss[-1] < 0.1 * loss[0]
    # the loss is a weighted MSE: the PSNR of the training renders follows from it
    assert_close(r.metrics["train_psnr"], -10 * np.log10(r.loss), rtol=1e-3)
    assert r.tf_error["tau_rmse_occupied"] < 0.2
    assert r.timings["compile"] > 0 and r.timings["per_step"] > 0
    assert isinstance(r.tf, jaxvr.Grid) and r.tf.shape == (BINS, BINS)


def test_kraus_fit_gradients_are_finite_at_every_step(recovered):
    """The eps-ratio claim: with formula="kraus" every iterate's objective gradient is
    finite (the recovery fit records the gradient norm at each step)."""
    g = recovered.history["grad_norm"]
    assert g.shape == (recovered.steps,)
    assert np.all(np.isfinite(g)), g
    assert np.all(np.isfinite(recovered.history["loss"]))


# --------------------------------------------------------------------------------------------
# checkpoints, resume, Ctrl-C

RESUME = dict(solver="adam", solver_options={"learning_rate": 0.05}, progress=False, **RENDER)


def test_resume_reaches_the_uninterrupted_result(problem, tmp_path):
    p = problem
    args = (p["vol"], p["cams"], p["targets"], flat_start(p["domain"]))
    full = fit(*args, max_steps=6, **RESUME)
    ck = tmp_path / "fit.npz"
    part = fit(*args, max_steps=3, checkpoint=ck, checkpoint_every=2, **RESUME)
    assert part.status == "max_steps" and part.checkpoint == os.fspath(ck)
    assert load_checkpoint(ck)["step"] == 3
    assert [f for f in os.listdir(tmp_path) if f != "fit.npz"] == []  # no temporary files
    rest = fit(*args, max_steps=6, resume=ck, **RESUME)
    assert rest.steps == 6 and "resumed at step 3" in rest.resumed
    assert_close(rest.history["loss"], full.history["loss"], rtol=1e-6, what="loss history")
    for a, b in zip(jax.tree_util.tree_leaves(rest.params),
                    jax.tree_util.tree_leaves(full.params), strict=True):
        assert_close(a, b, rtol=1e-6, atol=1e-7, what="fitted parameters")


def test_interrupt_keeps_the_best_and_a_checkpoint(problem, tmp_path):
    p = problem
    args = (p["vol"], p["cams"], p["targets"], flat_start(p["domain"]))

    def ctrl_c_at_2(step, loss, tf):
        if step == 2:
            raise KeyboardInterrupt

    ck = tmp_path / "ck.npz"
    r = fit(*args, max_steps=6, checkpoint=ck, callback=ctrl_c_at_2, **RESUME)
    assert r.status == "interrupted" and r.steps == 2
    assert r.checkpoint == os.fspath(ck) and os.fspath(ck) in r.message
    assert r.loss == pytest.approx(float(np.min(r.history["loss"])))
    full = fit(*args, max_steps=4, **RESUME)
    rest = fit(*args, max_steps=4, resume=r.checkpoint, **RESUME)
    assert_close(rest.history["loss"], full.history["loss"], rtol=1e-6)
    stopped = fit(*args, max_steps=6, callback=lambda s, l, t: s >= 1, **RESUME)
    assert stopped.status == "stopped" and stopped.steps == 1


# --------------------------------------------------------------------------------------------
# examples: each `examples/*.py --small` runs (in parallel subprocesses)

EXAMPLES = sorted(f for f in os.listdir(os.path.join(ROOT, "examples")) if f.endswith(".py"))
# 45 s even with --small: under -m slow (fit_from_vtk's smoke is tests/test_own_data.py)
SLOW_EXAMPLES = {"fit_2d_ct_head.py", "fit_from_vtk.py"}


@pytest.fixture(scope="module")
def example_runs(tmp_path_factory, request):
    out = tmp_path_factory.mktemp("examples")
    env = dict(os.environ)
    procs = {}
    selected = {item.callspec.params["name"] for item in request.session.items
                if getattr(item, "originalname", None) == "test_example_runs_small"}
    for name in sorted(selected):
        procs[name] = subprocess.Popen(
            [sys.executable, os.path.join(ROOT, "examples", name), "--small", "--out",
             os.fspath(out / name[:-3])], cwd=ROOT, env=env, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True)
    runs = {}
    for name, proc in procs.items():
        try:
            text, _ = proc.communicate(timeout=900)
        except subprocess.TimeoutExpired:
            proc.kill()
            text, _ = proc.communicate()
        runs[name] = (proc.returncode, text, out / name[:-3])
    return runs


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in SLOW_EXAMPLES
                                  else n for n in EXAMPLES])
def test_example_runs_small(example_runs, name):
    rc, text, out = example_runs[name]
    assert rc == 0, text
    if "skipping" in text:
        pytest.skip(text.strip().splitlines()[-1])
    assert any(f.endswith(".png") for f in os.listdir(out)), text


# --------------------------------------------------------------------------------------------
# every solver runs under the strict test configuration (slow: one compile each)


@pytest.mark.slow
@pytest.mark.parametrize("solver", SOLVERS)
def test_every_solver_takes_steps(solver):
    vol = jaxvr.datasets.default_scene(n=12)
    cams = jaxvr.orbit(2, radius=3.0, image_size=(6, 6), width=2.4)
    dom = [(0.0, 1.0), (0.0, 3.2)]
    truth = jaxvr.Grid.constant((4, 4), domain=dom, tau=2.0, color=(0.9, 0.5, 0.2))
    tgt = np.asarray(jaxvr.render(vol, truth, cams, n_slices=8, schedule=FIT_SCHEDULE))
    r = fit(vol, cams, tgt, jaxvr.Grid.constant((4, 4), domain=dom), solver=solver,
            max_steps=4, n_slices=8, progress=False)
    assert r.status in ("max_steps", "converged"), r.message
    assert r.loss < r.history["loss"][0]


@pytest.mark.slow
def test_recovery_32x32_grid_at_64px_reaches_40_db():
    """The issue's recovery claim at a larger size: 64^3 scene, 8 views at 64^2, 64 slices,
    a 32 x 32 grid from the flat start, BFGS 150 steps: held-out PSNR >= 40 dB."""
    vol = jaxvr.datasets.default_scene(n=64)
    g1 = float(np.ceil(vol.value_range(field=1)[1] * 10) / 10)
    truth = ground_truth(g1)
    render = dict(method="frustum", formula="kraus", n_slices=64)
    cams = jaxvr.orbit(8, radius=3.0, image_size=(64, 64), width=2.4)
    vcams = held_out_cameras(8, 64)
    tgt = np.asarray(jaxvr.render(vol, truth, cams, **render, schedule=FIT_SCHEDULE))
    vtgt = np.asarray(jaxvr.render(vol, truth, vcams, **render, schedule=FIT_SCHEDULE))
    r = fit(vol, cams, tgt, flat_start(truth.domain, bins=32), solver="bfgs", max_steps=150,
            validation=(vcams, vtgt), ground_truth_tf=truth, progress=False, **render)
    print("\n" + r.summary())
    assert r.metrics["val_psnr"] >= 40.0
