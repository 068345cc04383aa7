"""Faults a demanding user meets (issue 27): Ctrl-C during a run's fit, cameras built by hand,
a checkpoint path that is a folder, two processes contending for a run directory's lock,
requests beyond the machine's memory, unwritable folders, orphaned temporary files, and the
CLI's one-line errors."""

import multiprocessing as mp
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxvr
import jaxvr.fitting
from jaxvr import runner
from jaxvr.runner.config import parse_config
from jaxvr.runner.rundir import RunDirError, RunLock

TINY_FIT = {
    "kind": "fit", "name": "tinyfit",
    "scene": {"name": "default", "size": 8, "image_size": 6, "tf_resolution": 8},
    "fit": {"solvers": ["lm", "adam"], "method": "post", "n_slices": 6, "n_views": 2,
            "validation_views": 0, "tf_resolution": 4, "max_steps": 4, "checkpoint_every": 1},
}


def test_ctrl_c_in_a_fit_stops_the_run_as_interrupted_and_it_resumes(tmp_path, monkeypatch):
    real = jaxvr.fitting.fit

    def interrupted_at_step_2(*args, **kw):
        def cb(step, loss, tf):
            if step == 2:
                raise KeyboardInterrupt  # what Ctrl-C raises in the fit loop
        return real(*args, callback=cb, **kw)

    monkeypatch.setattr(jaxvr.fitting, "fit", interrupted_at_step_2)
    cfg = parse_config(TINY_FIT)
    with pytest.raises(KeyboardInterrupt):
        runner.run(cfg, tmp_path, progress=False)
    (d,) = tmp_path.iterdir()
    assert runner.read_status(d)["state"] == "interrupted"
    # the interrupted solver's unit is not committed; its checkpoint is there; adam never ran
    assert not (d / "units" / "fit.lm.json").exists()
    assert (d / "arrays" / "fit.lm.ckpt.npz").exists()
    assert not (d / "units" / "fit.adam.json").exists()
    monkeypatch.undo()
    assert runner.run(cfg, tmp_path, progress=False) == d  # the same command resumes it
    assert runner.read_status(d)["state"] == "complete"
    lm = runner.rundir.read_json(d / "units" / "fit.lm.json")
    assert lm["steps"] == 4 and lm["status"] != "interrupted"


def cam(**change):
    good = jaxvr.look_at((2.0, -1.3, 1.1), (0, 0, 0), image_size=(4, 4), width=3.0)
    parts = {k: getattr(good, k) for k in ("eye", "forward", "right", "up", "pixel_size")}
    parts.update({k: jnp.asarray(v, jnp.float32) for k, v in change.items()})
    return jaxvr.Camera(**parts, image_size=(4, 4), projection="orthographic")


@pytest.mark.parametrize("change, name", [
    (dict(eye=[np.nan, 0.0, 0.0]), "eye"), (dict(forward=[0.0, 0.0, 0.0]), "forward"),
    (dict(forward=[0.0, 0.0, 5.0]), "forward"), (dict(pixel_size=0.0), "pixel_size"),
    (dict(pixel_size=-1.0), "pixel_size"), (dict(up=[np.inf, 0.0, 0.0]), "up")])
def test_a_camera_built_by_hand_is_value_checked(change, name):
    with pytest.raises(ValueError, match=name):
        cam(**change)


def test_a_camera_whose_axes_are_not_orthogonal_is_refused():
    good = cam()
    with pytest.raises(ValueError, match="orthonormal"):
        cam(up=np.asarray(good.forward))


def test_a_good_camera_passes_and_traced_ones_are_not_checked():
    import jax

    c = cam()
    assert c.image_size == (4, 4)
    # under a trace the values are unknown: no check, no error
    jax.jit(lambda e: jaxvr.Camera(e, c.forward, c.right, c.up, c.pixel_size, (4, 4),
                                   "orthographic").eye)(c.eye)


@pytest.mark.parametrize("kind", ["folder", "folder/", "missing/parent/ck.npz"])
def test_a_checkpoint_path_that_cannot_be_a_file_is_refused_before_the_first_step(tmp_path,
                                                                                kind):
    vol = jaxvr.datasets.default_scene(n=8)
    cams = jaxvr.orbit(1, radius=3.0, image_size=(4, 4), width=2.9)
    tf = jaxvr.Grid.constant((4, 4), domain=[(0, 1), (0, 8)], tau=1.0)
    (tmp_path / "folder").mkdir()
    path = str(tmp_path / kind)
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match="checkpoint"):
        jaxvr.fit(vol, cams, np.zeros((1, 4, 4, 4), np.float32), tf, max_steps=2,
                  checkpoint=path, progress=False, n_slices=4)
    assert time.perf_counter() - t0 < 5.0  # before anything is compiled


def _contend(run_dir, seconds, out):
    """Take the lock again and again for `seconds`; count the times another process's pid was
    in the lock file while this one believed it held it."""
    wrong = held = 0
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            with RunLock(run_dir):
                held += 1
                for _ in range(20):
                    text = (run_dir / ".lock").read_text()
                    if text != str(os.getpid()):
                        wrong += 1
        except RunDirError:
            pass
    out.put((held, wrong))


def test_two_processes_never_hold_the_run_lock_at_once(tmp_path):
    ctx = mp.get_context("spawn")
    out = ctx.Queue()
    procs = [ctx.Process(target=_contend, args=(tmp_path, 3.0, out)) for _ in range(2)]
    for p in procs:
        p.start()
    results = [out.get(timeout=120) for _ in procs]
    for p in procs:
        p.join(timeout=60)
    assert all(held > 0 for held, _ in results), results
    assert sum(wrong for _, wrong in results) == 0, results
    assert not (tmp_path / ".lock").exists()


def _lm_fit(tau, **kw):
    vol = jaxvr.datasets.default_scene(n=8)
    cam = jaxvr.look_at((2.6, -1.8, 1.6), (0, 0, 0), image_size=(6, 6), width=2.9)
    tf = jaxvr.Grid.from_table(np.full((6, 6), tau, "f4"), np.full((6, 6, 3), 0.5, "f4"),
                               domain=[(0, 1), (0, 2)], parameterization="bounded")
    return jaxvr.fit(vol, cam, np.zeros((6, 6, 4), "f4"), tf, solver="lm", method="segment",
                     n_slices=8, max_steps=2, progress=False, **kw)


def test_least_squares_never_reports_a_nan_loss_as_max_steps():
    # a loss that is NaN at every step (eps = 0 over empty bins: the literal Eq. 8's 0/0) says
    # so: "nonfinite", never "max_steps"
    res = _lm_fit(0.0, eps=0.0)
    assert not np.isfinite(res.loss) and res.status == "nonfinite", (res.status, res.loss)


# a second compile of the LM fit (eps is a compile-time constant), ~22 s; the render of such an
# extinction is checked opaque in the default run (below)
@pytest.mark.slow
def test_least_squares_fits_an_extinction_near_the_largest_float():
    # issue 27's reproducer, an extinction near float32's largest: now a finite (opaque) fit
    res = _lm_fit(3e38)
    assert np.isfinite(res.loss) and res.status in ("max_steps", "converged"), res.status


def test_an_extinction_near_the_largest_float_renders_opaque_not_nan():
    # issue 27's reproducers: the summed tables overflowed float32 and the renders were NaN
    vol = jaxvr.datasets.default_scene(n=12)
    cam = jaxvr.look_at((2.6, -1.8, 1.6), (0, 0, 0), image_size=(8, 8), width=2.9)
    g1 = float(vol.value_range(field=1)[1])
    vol1 = jaxvr.Volume(np.asarray(vol.fields[0]), spacing=vol.spacing)
    cases = [(vol, (64, 64), 1e36, [(0, 1), (0, g1)], "segment"),
             (vol, (8, 8), 1e37, [(0, 1), (0, g1)], "frustum"),
             (vol1, (8,), 1e38, [(0, 1)], "post")]
    for v, shape, tau, dom, method in cases:
        tf = jaxvr.Grid.from_table(np.full(shape, tau, "f4"), np.full(shape + (3,), 0.5, "f4"),
                                   domain=dom, parameterization="bounded")
        img = np.asarray(jaxvr.render(v, tf, cam, method=method, n_slices=12))
        assert np.all(np.isfinite(img)), (shape, tau, method)
        assert img[..., 3].max() == pytest.approx(1.0) and img[..., :3].max() <= 0.5 + 1e-6


def test_integer_values_in_preintegrate_name_the_argument():
    tf = jaxvr.Grid.constant((4,), domain=[(0, 4)], tau=1.0)
    with pytest.raises(ValueError, match="s_front must be a float array"):
        jaxvr.preintegrate(tf, np.array([[1]], np.int32), np.array([[2.0]]), np.array([1.0]))


def test_grid_from_a_traced_table_says_what_to_do():
    import jax

    with pytest.raises(ValueError, match="concrete tables"):
        jax.jit(lambda t: jaxvr.Grid.from_table(t, jnp.ones((4, 3)), domain=[(0, 1)]).raw_tau)(
            jnp.ones(4))


@pytest.mark.parametrize("content", [b"not a zip at all", b"PK\x03\x04truncated"])
def test_resuming_from_a_file_that_is_not_a_checkpoint_names_it(tmp_path, content):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(content)
    vol = jaxvr.datasets.default_scene(n=8)
    cams = jaxvr.orbit(1, radius=3.0, image_size=(4, 4), width=2.9)
    tf = jaxvr.Grid.constant((4, 4), domain=[(0, 1), (0, 8)], tau=1.0)
    compiles = []

    def on(event, duration, **kw):
        if event == "/jax/core/compile/backend_compile_duration":
            compiles.append(kw.get("fun_name"))

    jax.monitoring.register_event_duration_secs_listener(on)
    try:
        with pytest.raises(ValueError, match="not a jaxvr fit checkpoint"):
            jaxvr.fit(vol, cams, np.zeros((1, 4, 4, 4), np.float32), tf, max_steps=1,
                      resume=bad, progress=False, n_slices=4)
    finally:
        jax.monitoring.unregister_event_duration_listener(on)
    assert not compiles, compiles  # named before anything compiles


def test_a_negative_standard_deviation_is_refused():
    with pytest.raises(ValueError, match="standard deviations"):
        jaxvr.GaussianMixture([[0.5]], [[-0.1]], [1.0], [[1, 0, 0]], domain=[(0, 1)],
                              resolution=(8,))


def test_one_rgb_tiff_page_is_not_a_volume(tmp_path):
    import tifffile

    tifffile.imwrite(tmp_path / "rgb.tif", np.zeros((8, 8, 3), np.uint8), photometric="rgb")
    with pytest.raises(ValueError, match="colour"):
        jaxvr.io.read_tiff_stack(tmp_path / "rgb.tif")
    tifffile.imwrite(tmp_path / "grey.tif", np.zeros((3, 8, 8), np.uint8), photometric="minisblack")
    assert jaxvr.io.read_tiff_stack(tmp_path / "grey.tif").shape == (3, 8, 8)


# ---- requests too large for the machine, said before anything is allocated (item 7)

@pytest.mark.parametrize("kw, name", [({"slice_distance": 1e-9}, "slice_distance"),
                                      ({"n_slices": 2**40}, "n_slices")])
def test_a_slice_count_beyond_memory_is_refused_naming_it(kw, name):
    """Was XLA's RESOURCE_EXHAUSTED, or the kernel's out-of-memory kill (23 GB resident for
    `slice_distance=1e-9` on this machine before the fix)."""
    vol = jaxvr.datasets.default_scene(n=8)
    tf = jaxvr.Grid.constant((4, 4), domain=[(0.0, 1.0), (0.0, 1.0)], tau=1.0)
    cam = jaxvr.look_at((2.6, -1.8, 1.6), (0, 0, 0), image_size=(4, 4), width=2.9)
    with pytest.raises(ValueError, match=rf"{name}: \d+ slices needs about .* GiB, and this "
                                         r"machine has .* GiB available"):
        jaxvr.render(vol, tf, cam, **kw)


def test_a_grid_beyond_memory_is_refused_naming_it():
    with pytest.raises(ValueError, match=r"n: a 100000\^3 grid needs about"):
        jaxvr.datasets.default_scene(n=100000)


def test_the_memory_check_compares_with_what_is_available(monkeypatch):
    from jaxvr import _checks

    monkeypatch.setattr(_checks, "available_memory", lambda device=None: 2 * 2**30)
    _checks.fits_in_memory(0.9 * 2**30, "a small request", "x")  # under half: passes
    with pytest.raises(ValueError, match=r"x: a big request needs about 1.1 GiB, and this "
                                         r"machine has 2 GiB available"):
        _checks.fits_in_memory(1.1 * 2**30, "a big request", "x")
    monkeypatch.setattr(_checks, "available_memory", lambda device=None: None)  # unknown: no check
    _checks.fits_in_memory(1e30, "anything", "x")


# ---- files: the user's path in every message, no orphans (items 7 and 8)

@pytest.mark.skipif(not os.path.isdir("/proc"),
                    reason="needs /proc, a folder that takes no new file even for root")
def test_writing_into_a_folder_that_takes_no_file_names_the_path_not_the_temporary_file():
    from jaxvr import io

    for write, name in ((io.write_exr, "/proc/jaxvr-test.exr"),
                        (io.write_png, "/proc/jaxvr-test.png")):
        with pytest.raises(OSError) as err:
            write(name, np.ones((4, 4, 4), np.float32))
        assert name in str(err.value) and ".tmp" not in str(err.value)


def test_a_killed_writers_temporary_file_is_swept_by_the_next_write(tmp_path):
    """A SIGKILL during a checkpoint write leaves `.ck.npz.<id>.tmp.npz` (`atomic_write`'s
    temporary name); the next write of the same file removes it once it is older than
    `ORPHAN_SECONDS`, and leaves a young one (another live writer's) alone."""
    from jaxvr import _files

    old = tmp_path / _files.temporary_name("ck.npz", ".npz")
    young = tmp_path / _files.temporary_name("ck.npz", ".npz")
    other = tmp_path / _files.temporary_name("other.npz", ".npz")
    for p in (old, young, other):
        p.write_bytes(b"half a checkpoint")
    stale = time.time() - 2 * _files.ORPHAN_SECONDS
    os.utime(old, (stale, stale))
    os.utime(other, (stale, stale))

    def write(tmp):
        with open(tmp, "wb") as f:
            f.write(b"whole")

    _files.atomic_write(tmp_path / "ck.npz", write)
    assert (tmp_path / "ck.npz").read_bytes() == b"whole"
    assert not old.exists() and young.exists() and other.exists()


def test_taking_a_run_directorys_lock_removes_every_temporary_file_in_it(tmp_path):
    """Under the run directory's lock no other writer is alive: a killed run's temporary files
    go, however young and in whichever subfolder; files that only look alike stay."""
    from jaxvr import _files

    (tmp_path / "units").mkdir()
    partial = [tmp_path / _files.temporary_name("status.json", ".json"),
               tmp_path / "units" / _files.temporary_name("a.json", ".json"),
               tmp_path / "units" / _files.temporary_name("noext", "")]
    kept = [tmp_path / "units" / "a.json", tmp_path / ".notes.tmp",
            tmp_path / ".a.json.0123abcd.tmp.json",
            tmp_path / "a.0123456789abcdef0123456789abcdef.tmp"]
    for p in partial + kept:
        p.write_bytes(b"x")
    with RunLock(tmp_path) as lock:
        assert lock.removed_temporaries == 3
    assert not any(p.exists() for p in partial) and all(p.exists() for p in kept)


# ---- the CLI: one line, not a traceback (item 7)

def test_a_missing_data_package_is_one_line_from_the_cli(tmp_path, monkeypatch, capsys):
    from jaxvr import cli

    monkeypatch.setattr(jaxvr.datasets, "CT_HEAD_PATH", str(tmp_path / "absent.inv3"))
    rc = cli.main(["--compile-cache", "off", "run", "configs/quickstart.yaml", "--out",
                   str(tmp_path), "--no-progress", "--set", "scene.name=ct_head"])
    err = capsys.readouterr().err
    assert rc == 1
    assert err.startswith("error: ct_head: ") and "invesalius-examples" in err
    assert "Traceback" not in err and err.count("\n") == 1


def test_a_run_directory_that_cannot_be_written_is_one_line_from_the_cli(tmp_path, monkeypatch,
                                                                         capsys):
    """As root a read-only folder is writable, so the `PermissionError` that `--resume` met in a
    read-only run directory is raised where the run starts."""
    from jaxvr import cli

    def refused(run_dir, **kw):
        raise PermissionError(13, "Permission denied", os.path.join(run_dir, "status.json"))

    monkeypatch.setattr(runner, "resume", refused)
    rc = cli.main(["--compile-cache", "off", "run", "--resume", str(tmp_path)])
    err = capsys.readouterr().err
    assert rc == 1 and err.startswith("error: ") and "Permission denied" in err
    assert str(tmp_path) in err and "Traceback" not in err


def test_a_deep_piece_still_attenuates_what_is_behind_the_pieces_before_it():
    # found by tests/test_properties.py: the exclusive optical depth was cumsum(x) - x, which
    # cancels to 0 behind a very deep piece (float32: 5e9 after 1), so that piece's emission
    # was not attenuated by the pieces in front of it: colour 1.63 for an opaque white segment
    tau = np.array([3e10, 2, 1, 1, 1, 1], "f4")
    tf = jaxvr.Grid.from_table(tau, np.ones((6, 3), "f4"), domain=[(0.0, 1.0)],
                               parameterization="bounded")
    rgb, alpha = jaxvr.exact_segment(tf, jnp.ones((1, 1), jnp.float32),
                                     jnp.zeros((1, 1), jnp.float32), jnp.ones(1, jnp.float32))
    assert float(alpha[0]) == pytest.approx(1.0) and float(rgb[0, 0]) == pytest.approx(1.0, 1e-6)

    # the same in the reference's own fixed-step segments (float64: 1e17 after 0.5), and in the
    # exact ray splitting: white behind a black bin of depth 0.5 is exp(-0.5)
    f = np.zeros((2, 2, 2))
    f[1] = 1.0  # the field rises from 0 to 1 along z; the bin edge at 0.5 lies inside a step
    vol = jaxvr.Volume(f)
    tf = jaxvr.Grid.from_table(np.array([1.0, 1e17]), np.array([[0.0] * 3, [1.0] * 3]),
                               domain=[(0, 1)], parameterization="bounded")
    cam = jaxvr.look_at((0.5, 0.5, -1), (0.5, 0.5, 2), up=(0, -1, 0), image_size=(1, 1),
                        width=0.1, dtype=jnp.float64)
    for step in (0.3, None):
        img = jaxvr.render_reference(vol, tf, cam, subpixels=1, step=step)
        assert img[0, 0, 3] == pytest.approx(1.0) and img[0, 0, 0] == pytest.approx(
            np.exp(-0.5), rel=1e-9), step


def test_the_attenuated_length_has_a_finite_gradient_where_its_series_would_overflow():
    # found by tests/test_properties.py: the Taylor branch, discarded for x >= 1e-3, was still
    # evaluated at x; at x = 2**64 its x**3 overflowed and 0 * inf made the gradient NaN
    from jaxvr._numerics import attenuated_length

    for x in (np.float32(2.0**64), np.float32(3e38), 1e300):
        assert np.isfinite(float(jax.grad(attenuated_length)(jnp.asarray(x))))


@pytest.mark.parametrize("scale", [1e-25, 1.0, 1e25])
def test_the_gradient_magnitude_and_its_derivative_hold_at_any_scale(scale):
    # found by tests/test_properties.py: the squares of the central differences overflowed
    # float32 above ~1.8e19 (an infinite magnitude of finite data); the derivative w.r.t. the
    # field is checked against the float64 computation of the same differences
    rng = np.random.default_rng(3)
    f64 = rng.uniform(-1, 1, (4, 5, 6)) * scale
    vol = jaxvr.Volume(f64.astype("f4"), spacing=(0.5, 1.0, 2.0))
    mag, grad = jax.value_and_grad(lambda v: jnp.sum(v.gradient_magnitude()))(vol)
    ref = jaxvr.Volume(f64.astype("f4").astype("f8"), spacing=(0.5, 1.0, 2.0))
    rmag, rgrad = jax.value_and_grad(lambda v: jnp.sum(v.gradient_magnitude()))(ref)
    assert np.isfinite(float(mag)) and float(mag) == pytest.approx(float(rmag), rel=1e-5)
    g, rg = np.asarray(grad.fields), np.asarray(rgrad.fields)
    assert np.all(np.isfinite(g)) and np.allclose(g, rg, rtol=1e-4, atol=1e-4 * np.abs(rg).max())


def test_a_gradient_magnitude_beyond_the_dtype_names_the_field():
    f = np.zeros((3, 3, 3), "f4")
    f[1] = 3e38
    vol = jaxvr.Volume(f, spacing=(0.01, 0.01, 0.01), names=["density"])
    with pytest.raises(ValueError, match="field 'density'.*overflows float32.*rescale"):
        vol.with_gradient_magnitude()
