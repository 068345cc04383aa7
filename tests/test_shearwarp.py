"""Object-aligned slicing (`render(..., slicing="object")`, jaxvr.shearwarp) against the float64
reference, the view-aligned renderer, finite differences and its own skipping switches."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxvr
from jaxvr import datasets, render
from jaxvr.camera import look_at, stack_cameras
from jaxvr.reference import render_reference

from .helpers import assert_close, fd_jvp
from .test_render import layered_volume, rmse

F64 = jnp.float64
METHODS = ("post", "segment", "frustum")


def ramp_tf(vol, n_bins=32, dtype=F64):
    lo, hi = vol.value_range()
    tau = np.clip(np.linspace(-2.0, 6.0, n_bins), 0, None)
    col = np.stack([np.linspace(0.1, 1, n_bins), np.full(n_bins, 0.5),
                    np.linspace(1, 0.1, n_bins)], -1)
    return jaxvr.Grid.from_table(jnp.asarray(tau, dtype), jnp.asarray(col, dtype),
                                 domain=[(lo, hi)], parameterization="bounded")


@pytest.fixture(scope="module")
def ml():
    return datasets.marschner_lobb(20, dtype=F64)


def camera(vol, direction, size=24):
    c = np.asarray(vol.center)
    d = np.asarray(direction, np.float64)
    return look_at(c + 3 * d / np.linalg.norm(d), c, image_size=(size, size),
                   width=1.3 * vol.diagonal, dtype=F64)


def test_axis_aligned_layers_match_the_closed_form():
    """Seen along z, every ray of the layered volume is the same: the image is the reference's
    closed form, to float64 precision, inside the box."""
    vol, _, _ = layered_volume()
    rng = np.random.default_rng(0)
    tau = rng.uniform(0, 6, 12) * (rng.uniform(size=12) > 0.2)
    col = rng.uniform(0, 1, (12, 3))
    tf = jaxvr.Grid.from_table(jnp.asarray(tau), jnp.asarray(col), domain=[(0, 1)],
                               parameterization="bounded")
    c = np.asarray(vol.center)
    cam = look_at(c + np.array([0.0, 0.0, 3.0]), c, up=(0, 1, 0), image_size=(8, 8), width=1.0,
                  dtype=F64)
    ref = render_reference(vol, tf, cam, subpixels=1)
    img = np.asarray(render(vol, tf, cam, method="segment", formula="exact", slicing="object"))
    inner = ref[..., 3] > 0  # pixels whose rays meet the box of voxel centres
    assert inner.sum() >= 16
    assert np.abs(img - ref)[inner].max() < 1e-9


# measured: RMSE vs the reference 0.0005-0.003 for both slicings on these views (20^3, 24^2)
DIRECTIONS = [(1, 0.3, 0.2), (-1, 0.4, -0.3), (0.2, 1, 0.5), (0.3, -1, 0.1), (0.4, 0.2, 1),
              (-0.1, 0.5, -1)]
# each axis and sign once with one method by default; every method on every one under -m slow
AXIS_CASES = [pytest.param(d, METHODS[j], marks=() if j == i % 3 else pytest.mark.slow)
              for i, d in enumerate(DIRECTIONS) for j in range(3)]


@pytest.mark.parametrize("direction, method", AXIS_CASES)
def test_every_principal_axis_matches_the_reference(ml, direction, method):
    """Both signs of all three principal axes: object slicing is as close to the float64
    reference as view-aligned slicing at one slice per voxel (within 1.5x + 1e-3)."""
    tf = ramp_tf(ml)
    cam = camera(ml, direction)
    ref = render_reference(ml, tf, cam, subpixels=2)
    obj = render(ml, tf, cam, method=method, slicing="object")
    view = render(ml, tf, cam, method=method)
    e_obj, e_view = rmse(obj, ref), rmse(view, ref)
    assert e_obj <= 1.5 * e_view + 1e-3, (e_obj, e_view)


@pytest.mark.slow  # ~33 s; the default run matches the reference along every principal axis
def test_error_falls_with_slices_and_oversampling(ml):
    """More slices along the principal axis (supersampled between voxel slices) converge to the
    point-sampled reference down to an image-space floor (the warp of the intermediate image)
    that falls with `oversample`. Measured (20^3, 32^2): m = 4, 8/16/32 slices: 0.0112, 0.0035,
    0.0018; at 64 slices m = 1/2/4: 0.0176, 0.0056, 0.0014 (view slicing 0.00085). Asserted
    at the ends of each sweep: 5x from 8 to 32 slices, 10x from m = 1 to 4."""
    tf = ramp_tf(ml)
    cam = camera(ml, (1, 0.45, 0.3), size=32)
    ref = render_reference(ml, tf, cam, subpixels=1)

    def err(m, n):
        return rmse(render(ml, tf, cam, method="segment", slicing="object", oversample=m,
                           n_slices=n), ref)

    e = [err(4, n) for n in (8, 32)]
    assert e[0] > 5 * e[1], e
    f = [err(m, 64) for m in (1, 4)]
    assert f[0] > 10 * f[1], f


def test_traced_camera_uses_the_runtime_axis_and_matches_the_concrete_call(ml):
    """Under jit the principal axis is chosen at run time (lax.switch over all three): the
    result equals the concrete-camera render."""
    tf = ramp_tf(ml)
    traced = jax.jit(lambda c: render(ml, tf, c, method="frustum", slicing="object"))
    for direction in [(1, 0.3, 0.2), (0.1, -1, 0.3), (0.3, 0.2, -1)]:
        cam = camera(ml, direction)
        a = render(ml, tf, cam, method="frustum", slicing="object")
        assert_close(traced(cam), a, atol=1e-12)


def test_batched_cameras_equal_a_loop(ml):
    tf = ramp_tf(ml)
    cams = [camera(ml, d) for d in [(1, 0.3, 0.2), (0.1, 1, 0.3), (0.3, 0.2, -1)]]
    batch = render(ml, tf, stack_cameras(cams), method="segment", slicing="object")
    assert batch.shape == (3, 24, 24, 4)
    for i, c in enumerate(cams):
        assert_close(batch[i], render(ml, tf, c, method="segment", slicing="object"), atol=1e-12)


# segment's object-aligned samples are post's, paired, and the frustum's corners are the
# view-aligned frustum's (its gradient in tests/test_render.py): both under -m slow
@pytest.mark.parametrize("method", [pytest.param(m, marks=pytest.mark.slow) if m != "post"
                                    else m for m in METHODS])
def test_gradients_match_finite_differences(method):
    """d loss / d (raw TF extinction) and d loss / d (volume values) vs central differences
    (float64), on an oblique view through all three methods. The Marschner-Lobb grid is mirror
    symmetric (equal neighbouring voxels give exactly tied frustum corners, where min/max have
    kinks), so it is perturbed by noise."""
    ml = datasets.marschner_lobb(10, dtype=F64)
    rng = np.random.default_rng(1)
    vol = jaxvr.Volume(ml.fields + jnp.asarray(rng.uniform(0, 0.05, ml.fields.shape)),
                       spacing=ml.spacing, origin=ml.origin)
    tf = jaxvr.Grid.from_table(jnp.asarray(rng.uniform(0.5, 4, 12)),
                               jnp.asarray(rng.uniform(0.1, 0.9, (12, 3))),
                               domain=[vol.value_range()])
    cam = camera(vol, (1, 0.4, 0.25), size=8)
    target = jnp.asarray(rng.uniform(0, 0.5, (8, 8, 4)))

    def loss(raw_tau, fields):
        t = type(tf)(raw_tau, tf.raw_color, tf.domain, parameterization=tf.parameterization)
        v = jaxvr.Volume(fields, spacing=vol.spacing, origin=vol.origin)
        img = render(v, t, cam, method=method, slicing="object", n_slices=12, oversample=2)
        return jnp.sum((img - target) ** 2)

    g_tau, g_vol = jax.grad(loss, argnums=(0, 1))(tf.raw_tau, vol.fields)
    assert np.all(np.isfinite(g_tau)) and np.all(np.isfinite(g_vol))
    u = jnp.asarray(rng.normal(size=tf.raw_tau.shape))
    fd = fd_jvp(lambda t: loss(t, vol.fields), tf.raw_tau, u)
    assert_close(jnp.sum(g_tau * u), fd, rtol=1e-5, atol=1e-10)
    u = jnp.asarray(rng.normal(size=vol.fields.shape))
    fd = fd_jvp(lambda f: loss(tf.raw_tau, f), vol.fields, u, rel_step=1e-7)
    assert_close(jnp.sum(g_vol * u), fd, rtol=1e-4)


@pytest.mark.parametrize("method", METHODS)
def test_slab_skipping_leaves_the_image_unchanged(method):
    """A TF that is empty below the top of the value range: chunks of slices with no non-empty
    brick are skipped, the image is unchanged."""
    vol = datasets.marschner_lobb(24, dtype=F64)
    lo, hi = vol.value_range()
    n = 32
    tau = np.where(np.arange(n) > 26, 5.0, 0.0)
    tf = jaxvr.Grid.from_table(jnp.asarray(tau), jnp.full((n, 3), 0.7), domain=[(lo, hi)],
                               parameterization="bounded")
    cam = camera(vol, (1, 0.3, 0.6), size=20)
    on = render(vol, tf, cam, method=method, slicing="object", chunk=2, skip_empty=True)
    off = render(vol, tf, cam, method=method, slicing="object", chunk=2, skip_empty=False)
    assert float(jnp.max(on[..., 3])) > 0.05
    assert float(jnp.max(jnp.abs(on - off))) <= 1e-12


def test_early_termination_error_is_bounded(ml):
    tau = np.full(32, 40.0)
    tf = jaxvr.Grid.from_table(jnp.asarray(tau), jnp.full((32, 3), 0.5),
                               domain=[ml.value_range()], parameterization="bounded")
    cam = camera(ml, (0.3, 1, 0.2), size=20)
    full = render(ml, tf, cam, method="post", slicing="object", chunk=2)
    t = 1e-3
    cut = render(ml, tf, cam, method="post", slicing="object", chunk=2, early_termination=t)
    assert float(jnp.max(jnp.abs(cut - full))) <= t


@pytest.mark.parametrize("kwargs, match", [
    (dict(projection="perspective"), "orthographic cameras only"),
    (dict(surfaceness=True), "surfaceness and shading"),
    (dict(depths=jnp.linspace(0, 1, 4)), "not depths"),
    (dict(oversample=0), "oversample must be an integer"),
    (dict(oversample=1.5), "oversample must be an integer"),
    (dict(n_slices=1), "n_slices must be an integer >= 2"),
    (dict(slicing="sheared"), "slicing must be one of"),
])
def test_bad_object_slicing_arguments(ml, kwargs, match):
    tf = ramp_tf(ml)
    kwargs = dict(kwargs)
    proj = kwargs.pop("projection", "orthographic")
    c = np.asarray(ml.center)
    cam = look_at(c + np.array([3.0, 1.0, 0.5]), c, image_size=(8, 8), projection=proj,
                  dtype=F64)
    if kwargs.pop("surfaceness", False):
        kwargs["surfaceness"] = jaxvr.Surfaceness(jnp.ones(4), domain=[ml.value_range()])
        kwargs["method"] = "frustum"
    kwargs.setdefault("slicing", "object")
    with pytest.raises(ValueError, match=match):
        render(ml, tf, cam, **kwargs)
