"""Bad input raises `ValueError` naming the argument, before anything is traced or rendered.

Each case is a call a user could plausibly make by mistake, which before these checks returned
a NaN or silently wrong image (a negative `eps`, NaN depths, an unknown `lookup` rendered as
linear, a NaN TF, an integer camera dtype truncating the view direction, ...) or failed deep
inside NumPy/JAX with a message naming no argument. The match is on the argument's name.
"""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxvr
from jaxvr import datasets, io

VOL = jaxvr.Volume(np.random.default_rng(0).random((4, 4, 4), np.float32))
TF1 = jaxvr.Grid.constant((8,), domain=[(0, 1)], tau=2.0)
CAM = jaxvr.look_at((3, -2, 2), (1.5, 1.5, 1.5), image_size=(8, 8), width=5.0)
CAMS = jaxvr.orbit(3, image_size=(4, 4))
R = dict(method="post", n_slices=4, tile=None, skip_empty=False)


def render(**kw):
    return jaxvr.render(VOL, kw.pop("tf", TF1), kw.pop("camera", CAM), **{**R, **kw})


def seg(**kw):
    f32 = np.float32
    args = dict(tf=TF1, s_front=np.full((2, 1), 0.2, f32), s_back=np.full((2, 1), 0.6, f32),
                d=np.ones(2, f32))
    args.update(kw)
    return jaxvr.preintegrate(args.pop("tf"), args.pop("s_front"), args.pop("s_back"),
                              args.pop("d"), **args)


def gm(**kw):
    args = dict(means=[[0.5]], covariances=[[0.1]], amplitudes=[1.0], colors=[[1.0, 0.0, 0.0]])
    args.update(kw)
    return jaxvr.GaussianMixture(args.pop("means"), args.pop("covariances"),
                                 args.pop("amplitudes"), args.pop("colors"), domain=[(0, 1)],
                                 resolution=8)


def pl(**kw):
    args = dict(positions=[0.1, 0.5], tau=[1.0, 1.0], colors=np.ones((2, 3)), resolution=8)
    args.update(kw)
    return jaxvr.PiecewiseLinear(args.pop("positions"), args.pop("tau"), args.pop("colors"),
                                 domain=[(0, 1)], **args)


CASES = {
    # render
    "render lookup unknown": (lambda: render(lookup="foo"), "lookup"),
    "render lookup unknown, segment": (lambda: render(method="segment", lookup="cubic"), "lookup"),
    "render eps negative": (lambda: render(method="segment", eps=-1.0), "eps"),
    "render eps NaN": (lambda: render(method="segment", eps=np.nan), "eps"),
    "render eps string": (lambda: render(method="segment", eps="x"), "eps"),
    "render n_slices fractional": (lambda: render(n_slices=2.5), "n_slices"),
    "render n_slices string": (lambda: render(n_slices="8"), "n_slices"),
    "render slice_distance inf": (lambda: render(n_slices=None, slice_distance=np.inf),
                                  "slice_distance"),
    "render depths NaN": (lambda: render(n_slices=None, depths=jnp.array([1.0, np.nan, 3.0])),
                          "depths"),
    "render depths decreasing": (lambda: render(n_slices=None, depths=jnp.array([8.0, 5.0, 2.0])),
                                 "depths"),
    "render background NaN": (lambda: render(background=(np.nan, 0, 0)), "background"),
    "render chunk fractional": (lambda: render(chunk=2.5), "chunk"),
    "render tile negative": (lambda: render(tile=-3, skip_empty=True), "tile"),
    "render oversample fractional": (lambda: render(slicing="object", oversample=2.5),
                                     "oversample"),
    "render float16 volume": (lambda: jaxvr.render(
        jaxvr.Volume(np.ones((4, 4, 4), np.float16)), TF1, CAM, **R), "float16"),
    "render shading not a Phong": (lambda: render(method="frustum", shading="phong"), "shading"),
    "render surfaceness not a Surfaceness": (lambda: render(method="frustum", surfaceness="s"),
                                             "surfaceness"),
    "render Phong field out of range": (lambda: render(method="frustum",
                                                       shading=jaxvr.Phong(field=5)), "field"),
    "slice_depths batched camera": (lambda: jaxvr.slice_depths(VOL, CAMS, n_slices=4),
                                    "one camera"),
    # TFs
    "Grid raw NaN": (lambda: jaxvr.Grid(jnp.full((8,), jnp.nan), jnp.zeros((8, 3)),
                                        ((0.0, 1.0),)), "raw_tau"),
    "Grid.constant empty": (lambda: jaxvr.Grid.constant((0,), domain=[(0, 1)]), "shape"),
    "Grid.constant negative size": (lambda: jaxvr.Grid.constant((-1,), domain=[(0, 1)]), "shape"),
    "Grid.constant color pair": (lambda: jaxvr.Grid.constant((4,), domain=[(0, 1)],
                                                             color=(1, 1)), "color"),
    "Grid.constant tau array": (lambda: jaxvr.Grid.constant((4,), domain=[(0, 1)],
                                                            tau=np.ones(3)), "tau"),
    "Grid.constant integer dtype": (lambda: jaxvr.Grid.constant((8,), domain=[(0, 1)], tau=0.5,
                                                                dtype=jnp.int32), "dtype"),
    "Grid.from_table tau_floor NaN": (lambda: jaxvr.Grid.from_table(
        np.ones(4), np.ones((4, 3)), domain=[(0, 1)], tau_floor=np.nan), "tau_floor"),
    "TFTable negative tau": (lambda: jaxvr.TFTable(-jnp.ones(8), jnp.zeros((8, 3)),
                                                   ((0.0, 1.0),)), "tau"),
    "TFTable NaN tau": (lambda: jaxvr.TFTable(jnp.full((8,), jnp.nan), jnp.zeros((8, 3)),
                                              ((0.0, 1.0),)), "tau"),
    "TFTable reversed domain": (lambda: jaxvr.TFTable(jnp.ones(8), jnp.zeros((8, 3)),
                                                      ((1.0, 0.0),)), "domain"),
    "GaussianMixture NaN mean": (lambda: gm(means=[[np.nan]]), "means"),
    "GaussianMixture NaN amplitude": (lambda: gm(amplitudes=[np.nan]), "amplitudes"),
    "GaussianMixture infinite amplitude": (lambda: gm(amplitudes=[np.inf]), "amplitudes"),
    "GaussianMixture NaN colour": (lambda: gm(colors=[[np.nan, 0.0, 0.0]]), "colors"),
    "PiecewiseLinear NaN position": (lambda: pl(positions=[0.1, np.nan]), "positions"),
    "PiecewiseLinear infinite tau": (lambda: pl(tau=[1.0, np.inf]), "tau"),
    "PiecewiseLinear fractional resolution": (lambda: pl(resolution=2.7), "resolution"),
    "Surfaceness g0 NaN": (lambda: jaxvr.Surfaceness(np.full(4, 0.5), domain=[(0, 1)],
                                                     g0=np.nan), "g0"),
    "Surfaceness g0 per field, wrong count": (lambda: jaxvr.Surfaceness(
        np.full((2, 4), 0.5), domain=[(0, 1), (0, 1)], g0=(1, 1, 1)), "g0"),
    "Surfaceness no bins": (lambda: jaxvr.Surfaceness(np.zeros((1, 0)), domain=[(0, 1)]), "chi"),
    "Phong NaN ambient": (lambda: jaxvr.Phong(ambient=np.nan), "ambient"),
    "Phong negative shininess": (lambda: jaxvr.Phong(shininess=-1.0), "shininess"),
    # cameras
    "look_at integer dtype": (lambda: jaxvr.look_at((3, 0, 0), (0, 0, 0), dtype=jnp.int32),
                              "dtype"),
    "look_at infinite width": (lambda: jaxvr.look_at((3, 0, 0), (0, 0, 0), width=np.inf),
                               "width"),
    "look_at eye overflows float32": (lambda: jaxvr.look_at((1e39, 0, 0), (0, 0, 0)), "eye"),
    "look_at eye of 2": (lambda: jaxvr.look_at((1, 0), (0, 0, 0)), "eye"),
    "look_at fractional image_size": (lambda: jaxvr.look_at((3, 0, 0), (0, 0, 0),
                                                            image_size=(8.7, 8)), "image_size"),
    "orbit center of 2": (lambda: jaxvr.orbit(2, center=(0, 0)), "center"),
    "orbit radius 0": (lambda: jaxvr.orbit(2, radius=0), "radius"),
    "orbit fractional count": (lambda: jaxvr.orbit(2.5), "n"),
    "camera_at out of range": (lambda: jaxvr.camera_at(CAMS, 10), "i must be"),
    "camera_at fractional": (lambda: jaxvr.camera_at(CAMS, 1.5), "i must be"),
    "camera_at single camera": (lambda: jaxvr.camera_at(CAM, 0), "batched"),
    "stack_cameras of batches": (lambda: jaxvr.stack_cameras([CAMS, CAMS]), "already a batch"),
    "stack_cameras of numbers": (lambda: jaxvr.stack_cameras([1, 2]), "cameras"),
    "Camera eye of 2": (lambda: jaxvr.Camera(jnp.zeros(2), CAM.forward, CAM.right, CAM.up,
                                             CAM.pixel_size, (8, 8), "orthographic"), "eye"),
    "Camera unknown projection": (lambda: jaxvr.Camera(CAM.eye, CAM.forward, CAM.right, CAM.up,
                                                       CAM.pixel_size, (8, 8), "fisheye"),
                                  "projection"),
    "Camera empty image": (lambda: jaxvr.Camera(CAM.eye, CAM.forward, CAM.right, CAM.up,
                                                CAM.pixel_size, (0, 0), "orthographic"),
                           "image_size"),
    # reference renderer
    "render_reference 2-D TF, 1 field": (lambda: jaxvr.render_reference(
        VOL, jaxvr.Grid.constant((4, 4), domain=[(0, 1), (0, 1)]), CAM), "dimensions"),
    "render_reference infinite step": (lambda: jaxvr.render_reference(VOL, TF1, CAM,
                                                                      step=np.inf), "step"),
    "render_reference surfaceness not a Surfaceness": (lambda: jaxvr.render_reference(
        VOL, TF1, CAM, surfaceness="yes"), "surfaceness"),
    "render_reference fractional subpixels": (lambda: jaxvr.render_reference(
        VOL, TF1, CAM, subpixels=1.7), "subpixels"),
    # pre-integration
    "preintegrate d of another shape": (lambda: seg(d=np.ones(3)), "d"),
    "preintegrate negative d": (lambda: seg(d=-np.ones(2, np.float32)), "d"),
    "preintegrate NaN d": (lambda: seg(d=np.full(2, np.nan, np.float32)), "d"),
    "preintegrate NaN values": (lambda: seg(s_front=np.full((2, 1), np.nan, np.float32)),
                                "s_front"),
    "preintegrate negative eps": (lambda: seg(eps=-1.0), "eps"),
    "preintegrate exact, d of another shape": (lambda: seg(formula="exact", d=np.ones(3)), "d"),
    "exact_segment d of another shape": (lambda: jaxvr.exact_segment(
        TF1, np.full((2, 1), 0.2), np.full((2, 1), 0.6), np.ones(3)), "d"),
    "color_from_means 3 channels": (lambda: jaxvr.color_from_means(jnp.ones((2, 3)),
                                                                     jnp.ones(2)), "mean"),
    "box_integral mismatched corners": (lambda: jaxvr.box_integral(
        TF1, jnp.zeros((3, 1)), jnp.ones((2, 1))), "s_lo"),
    "Volume.sample NaN points": (lambda: VOL.sample(np.full((5, 3), np.nan)), "points"),
    # data
    "marschner_lobb integer dtype": (lambda: datasets.marschner_lobb(8, dtype=jnp.int32),
                                     "dtype"),
    "two_field_circles integer dtype": (lambda: datasets.two_field_circles(4, dtype=np.int8),
                                        "dtype"),
    "textured_isosurface of an array": (lambda: datasets.textured_isosurface(np.zeros((4, 4, 4))),
                                        "volume"),
    "read_raw fractional shape": (lambda: io.read_raw(__file__, shape=(4, 4, 4.5),
                                                      dtype=np.uint8), "shape"),
    "read_raw fractional offset": (lambda: io.read_raw(__file__, shape=(2, 2, 2), dtype=np.uint8,
                                                       offset=1.5), "offset"),
    "read_volume oblique unknown": (lambda: io.read_volume(__file__, oblique="rotate"),
                                    "oblique"),
    "read_volume unknown extension": (lambda: io.read_volume(__file__), "path"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_input_raises_a_value_error_naming_the_argument(case):
    call, needle = CASES[case]
    with pytest.raises(ValueError, match=needle):
        call()


def test_corrupt_files_raise_value_errors_naming_the_path(tmp_path):
    """A file that is not what its reader expects (here: text) gives a `ValueError` naming the
    path, whichever library reads it; a missing file stays a `FileNotFoundError`."""
    junk = tmp_path / "junk.bin"
    junk.write_bytes(b"not an image, volume or project at all")
    readers = {
        "read_exr": lambda p: io.read_exr(p),
        "read_png": lambda p: io.read_png(p),
        "read_npy": lambda p: io.read_npy(p),
        "read_tiff_stack": lambda p: io.read_tiff_stack(p),
        "read_inv3": lambda p: io.read_inv3(p),
        "read_netcdf": lambda p: io.read_netcdf(p, "t"),
        "read_nifti": lambda p: io.read_nifti(p),
    }
    for name, read in readers.items():
        with pytest.raises(ValueError, match="junk.bin") as info:
            read(junk)
        assert "not a readable" in str(info.value), (name, info.value)
    with pytest.raises(FileNotFoundError):
        io.read_exr(tmp_path / "missing.exr")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        io.write_exr(os.fspath(tmp_path / "no_such_dir" / "a.exr"), np.zeros((2, 2, 4),
                                                                           np.float32))


def test_fit_checks_its_scalars_before_compiling():
    """`fit`'s tolerances, `eps`, step counts, callback and ground truth are checked up front
    (a NaN `rtol` or a negative learning rate used to run, the latter climbing the loss)."""
    cams = jaxvr.orbit(2, image_size=(4, 4))
    tgt = np.zeros((2, 4, 4, 4), np.float32)
    base = dict(method="post", n_slices=4, max_steps=1, progress=False, solver="adam")
    bad = {
        "rtol": dict(rtol=np.nan), "atol": dict(atol=-1.0), "eps": dict(eps=np.nan),
        "max_steps": dict(max_steps=2.5), "checkpoint_every": dict(checkpoint_every=0),
        "callback": dict(callback=3),
        "learning_rate": dict(solver_options={"learning_rate": -1.0}),
        "ground_truth_tf": dict(ground_truth_tf=jaxvr.Grid.constant((4, 4),
                                                                    domain=[(0, 1), (0, 1)])),
    }
    for needle, kw in bad.items():
        with pytest.raises(ValueError, match=needle):
            jaxvr.fit(VOL, cams, tgt, TF1, **{**base, **kw})


def test_valid_edge_values_still_pass():
    """The checks reject only what is invalid: integral floats, `eps = 0` (the literal ratio),
    numpy integers, a negative index into a batch, HDR backgrounds above 1."""
    assert jaxvr.orbit(np.int64(2), image_size=(4, 4)).eye.shape == (2, 3)
    assert jaxvr.camera_at(CAMS, -1).eye.shape == (3,)
    assert jaxvr.Grid.constant(np.array([4]), domain=[(0, 1)]).shape == (4,)
    rgb, alpha = seg(eps=0.0, d=2.0)
    assert rgb.shape == (2, 3) and np.all(np.isfinite(np.asarray(rgb)))
    lo, hi = jaxvr.Surfaceness(np.full(4, 0.5), domain=[(0, 1)]).bounds()
    assert float(lo.raw_chi.max()) == 0.0 and float(hi.raw_chi.min()) == 1.0
    img = render(n_slices=4.0, background=(2.0, 2.0, 2.0))
    assert img.shape == (8, 8, 4) and np.all(np.isfinite(np.asarray(img)))
    assert jaxvr.Grid.constant((4,), domain=[(0, 1)], color=0.5).shape == (4,)  # grey
    assert jaxvr.camera_at(CAMS, slice(0, 2)).eye.shape == (2, 3)  # a sub-batch
    assert jaxvr.Phong(ambient=jnp.array([0.1, 0.2])).ambient.shape == (2,)  # to vmap over


def test_traced_arguments_pass_the_checks():
    """Traced values are not checked (they cannot be) and do not trip the checks: `eps` and a
    camera index traced by `jit`, and a concrete array `eps` stays a dynamic argument (one
    compile for two values)."""
    f = jax.jit(lambda e, i: jaxvr.render(VOL, TF1, jaxvr.camera_at(CAMS, i), eps=e,
                                          **{**R, "method": "segment"}))
    img = f(1e-3, 1)
    assert img.shape == (4, 4, 4) and np.all(np.isfinite(np.asarray(img)))
    rgb, _ = jax.jit(lambda e: seg(eps=e))(1e-3)
    assert np.all(np.isfinite(np.asarray(rgb)))
    compiles = []

    def count(event, duration, **kw):
        if event == "/jax/core/compile/backend_compile_duration":
            compiles.append(kw.get("fun_name"))

    seg(eps=jnp.asarray(1e-3, jnp.float32))
    jax.monitoring.register_event_duration_secs_listener(count)
    try:
        seg(eps=jnp.asarray(2e-3, jnp.float32))
    finally:
        jax.monitoring.unregister_event_duration_listener(count)
    assert "_preintegrate" not in compiles, compiles
