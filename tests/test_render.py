"""The slice renderer and the float64 reference renderer."""


import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxvr
from jaxvr import datasets, internals, render
from jaxvr.camera import look_at, orbit, stack_cameras
from jaxvr.internals import renderer
from jaxvr.reference import render_reference

from .helpers import assert_close, assert_finite, fd_jvp

F64 = jnp.float64
TRACES = renderer.TRACES  # the trace counter the retracing guards read


def step_tf(n_bins=32, threshold=0.6, tau=8.0, dtype=F64):
    t = np.where((np.arange(n_bins) + 0.5) / n_bins > threshold, tau, 0.0)
    c = np.stack([np.linspace(0.2, 1, n_bins), np.full(n_bins, 0.5), np.linspace(1, 0.2, n_bins)],
                 -1)
    return jaxvr.Grid.from_table(jnp.asarray(t, dtype), jnp.asarray(c, dtype), domain=[(0, 1)],
                                 parameterization="bounded")


def rmse(a, b):
    return float(np.sqrt(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2)))


# ------------------------------------------------------------------------------------------
# Closed form: a volume constant in x and y, seen orthographically along z


def layered_volume(dtype=F64):
    nz = 9
    zs = np.linspace(0.0, 1.0, nz)
    vals = np.array([0.1, 0.5, 0.9, 0.3, 0.7, 0.2, 0.95, 0.4, 0.6])
    field = np.broadcast_to(vals[:, None, None], (nz, 4, 4)).astype(np.float64)
    h = zs[1] - zs[0]
    vol = jaxvr.Volume(jnp.asarray(field, dtype), spacing=(0.5, 0.5, h), origin=(0, 0, 0))
    return vol, vals, h


def test_layered_volume_matches_closed_form():
    vol, vals, h = layered_volume()
    rng = np.random.default_rng(0)
    tau = rng.uniform(0, 6, 12) * (rng.uniform(size=12) > 0.2)
    col = rng.uniform(0, 1, (12, 3))
    tf = jaxvr.Grid.from_table(jnp.asarray(tau), jnp.asarray(col), domain=[(0, 1)],
                               parameterization="bounded")
    # the exact integral along z through the core: composite exact segments voxel by voxel
    rgb, alpha = jaxvr.exact_segment(tf.table(), jnp.asarray(vals[:-1, None]),
                                     jnp.asarray(vals[1:, None]), jnp.full(8, h))
    c, a = np.zeros(3), 0.0
    for k in range(8):  # front (z = 1, the camera side) to back
        kk = 7 - k
        c = c + (1 - a) * np.asarray(rgb[kk])
        a = a + (1 - a) * float(alpha[kk])
    # exact_segment runs front->back from s_front=vals[k] to vals[k+1]: the camera at z > 1
    # looking down sees layer 7 first, traversed from vals[8] to vals[7]
    rgb_b, alpha_b = jaxvr.exact_segment(tf.table(), jnp.asarray(vals[1:, None]),
                                         jnp.asarray(vals[:-1, None]), jnp.full(8, h))
    c, a = np.zeros(3), 0.0
    for kk in range(7, -1, -1):
        c = c + (1 - a) * np.asarray(rgb_b[kk])
        a = a + (1 - a) * float(alpha_b[kk])
    expect = np.concatenate([c, [a]])
    cam = look_at((0.75, 0.75, 3.0), (0.75, 0.75, 0.0), up=(0, 1, 0), image_size=(4, 4),
                  width=1.0, dtype=F64)
    ref = render_reference(vol, tf, cam, subpixels=1, step=h / 8)
    assert_close(ref, np.broadcast_to(expect, ref.shape), atol=1e-9, what="reference")
    img = render(jaxvr.Volume(vol.fields.astype(jnp.float32), spacing=vol.spacing),
                 jaxvr.Grid.from_table(jnp.asarray(tau, jnp.float32),
                                       jnp.asarray(col, jnp.float32), domain=[(0, 1)],
                                       parameterization="bounded"),
                 look_at((0.75, 0.75, 3.0), (0.75, 0.75, 0.0), up=(0, 1, 0), image_size=(4, 4),
                         width=1.0),
                 method="segment", formula="exact",
                 depths=jnp.asarray(3.0 - np.linspace(1.0, 0.0, 9), jnp.float32))
    assert img.dtype == jnp.float32
    assert_close(img, np.broadcast_to(expect, img.shape), atol=1e-5, what="segment/exact")


# the fixed-step path (the exact reference has its own tests, tests/test_ray_splitting.py)
@pytest.mark.slow
def test_reference_converges_in_step_and_subpixels():
    vol = datasets.marschner_lobb(17, dtype=F64)
    tf = step_tf(24, 0.55, 6.0)
    cam = look_at((2.5, 1.5, 1.0), (0, 0, 0), image_size=(10, 10), width=2.8, dtype=F64)
    h = 2.0 / 16
    coarse = render_reference(vol, tf, cam, subpixels=4, step=h / 32)
    fine_step = render_reference(vol, tf, cam, subpixels=4, step=h / 64)
    assert np.max(np.abs(fine_step - coarse)) < 1e-4
    # sub-pixel rays: RMS change per doubling of S shrinks ~4x (second order); at silhouettes
    # only first order (see reference.py for the measured figures)
    s4 = render_reference(vol, tf, cam, subpixels=4, step=h / 16)
    s8 = render_reference(vol, tf, cam, subpixels=8, step=h / 16)
    s16 = render_reference(vol, tf, cam, subpixels=16, step=h / 16)
    assert rmse(s16, s8) < 1e-3
    assert rmse(s16, s8) < rmse(s8, s4) / 2.5


# ------------------------------------------------------------------------------------------
# Convergence of the three methods as slices are added


@pytest.fixture(scope="module")
def ml_scene():
    vol = datasets.marschner_lobb(24, dtype=F64)
    tf = step_tf(32, 0.6, 10.0)
    cam = look_at((2.5, 1.6, 1.2), (0, 0, 0), image_size=(20, 20), width=2.8, dtype=F64)
    ref1 = render_reference(vol, tf, cam, subpixels=1, step=2.0 / 23 / 4)
    return vol, tf, cam, ref1


# engel and exact share segment's sampling with kraus (test_preintegrate checks exact against
# quadrature and engel's error against exact): under -m slow
@pytest.mark.parametrize(("method", "formula"),
                         [("post", "kraus"), ("segment", "kraus"),
                          pytest.param("segment", "engel", marks=pytest.mark.slow),
                          pytest.param("segment", "exact", marks=pytest.mark.slow)])
def test_ray_methods_converge_to_point_sampled_reference(ml_scene, method, formula):
    vol, tf, cam, ref = ml_scene
    ns = [12, 24, 48, 96]
    errs = [rmse(render(vol, tf, cam, method=method, formula=formula, n_slices=n), ref)
            for n in ns]
    order = -np.polyfit(np.log(ns), np.log(errs), 1)[0]
    print(f"{method}/{formula}: errors {errs}, order {order:.2f}")
    assert errs[-1] < errs[0] / 3
    assert order > 0.6


def test_frustum_error_shrinks_with_slices_and_resolution():
    """The frustum's box covers the pixel footprint, so against an area-averaged reference it
    converges in slices down to an image-space floor that shrinks with the pixel size."""
    vol = datasets.marschner_lobb(24, dtype=F64)
    tf = step_tf(32, 0.6, 10.0)
    out = {}
    for res in (12, 24):
        cam = look_at((2.5, 1.6, 1.2), (0, 0, 0), image_size=(res, res), width=2.8, dtype=F64)
        ref = render_reference(vol, tf, cam, subpixels=4, step=2.0 / 23 / 4)
        out[res] = [rmse(render(vol, tf, cam, method="frustum", n_slices=n), ref)
                    for n in (12, 48)]
    print("frustum errors (res: [12 slices, 48 slices])", out)
    assert out[12][1] < out[12][0] and out[24][1] < out[24][0]
    assert out[24][1] < out[12][1]


# ------------------------------------------------------------------------------------------
# Thin curves (paper Fig. 5): a point-like 2-D peak draws a circle


def thin_curve_scene(dtype=jnp.float32):
    vol = datasets.two_field_circles(25, dtype=dtype)
    r = 40
    tau = np.zeros((r, r))
    dom = [(0.0, 1.8), (-1.0, 1.0)]
    tau[int(0.8 / 1.8 * r), int((0.3 + 1) / 2 * r)] = 300.0
    col = np.zeros((r, r, 3))
    col[..., 2] = 1.0
    tf = jaxvr.Grid.from_table(jnp.asarray(tau, dtype), jnp.asarray(col, dtype), domain=dom,
                               parameterization="bounded")
    cam = look_at((3, -2, 2.5), (0, 0, 0), image_size=(40, 40), width=2.4, dtype=dtype)
    return vol, tf, cam


def test_frustum_covers_thin_curves():
    vol, tf, cam = thin_curve_scene()
    ref = render_reference(vol, tf, cam, subpixels=3)
    curve = ref[..., 3] > 0.05
    assert curve.sum() > 50
    cover = {}
    for m in ("post", "segment", "frustum"):
        img = np.asarray(render(vol, tf, cam, method=m, n_slices=40))
        cover[m] = float(((img[..., 3] > 0.05) & curve).sum() / curve.sum())
    print("coverage of the reference's curve pixels:", cover)
    assert cover["frustum"] >= 0.95


# ------------------------------------------------------------------------------------------
# Gradients, batching, retracing


# post and frustum with a 2-D TF, post with a 1-D one (the box means of segment and frustum
# are checked in test_gradients, segment's render gradient in test_properties), the rest under
# -m slow
@pytest.mark.parametrize(("ndim", "method"), [
    pytest.param(n, m, marks=pytest.mark.slow) if (n == 1 and m != "post") or m == "segment"
    else (n, m) for n in (1, 2) for m in ("post", "segment", "frustum")])
def test_loss_gradient_matches_finite_differences(method, ndim):
    vol = datasets.default_scene(n=10)
    vol = jaxvr.Volume(vol.fields[:ndim].astype(F64), spacing=vol.spacing, origin=vol.origin)
    lo, hi = vol.value_range(field=0), vol.value_range(field=1) if ndim == 2 else None
    dom = [(lo[0], lo[1])] + ([(hi[0], hi[1] * 1.01)] if ndim == 2 else [])
    shape = (12,) if ndim == 1 else (8, 6)
    rng = np.random.default_rng(1)
    tf = jaxvr.Grid.from_table(jnp.asarray(rng.uniform(0.5, 4, shape)),
                               jnp.asarray(rng.uniform(0.1, 0.9, (*shape, 3))), domain=dom)
    cam = look_at((2.0, 1.3, 1.1), (0, 0, 0), image_size=(6, 6), width=2.6, dtype=F64)
    target = jnp.asarray(rng.uniform(0, 0.5, (6, 6, 4)))

    def loss(raw_tau):
        t = jax.tree_util.tree_map(lambda x: x, tf)
        t = type(tf)(raw_tau, tf.raw_color, tf.domain, parameterization=tf.parameterization)
        img = render(vol, t, cam, method=method, n_slices=8)
        return jnp.sum((img - target) ** 2)

    v = jnp.asarray(rng.normal(size=shape))
    _, jvp = jax.jvp(loss, (tf.raw_tau,), (v,))
    fd = fd_jvp(loss, tf.raw_tau, v, rel_step=1e-6)
    g = jax.grad(loss)(tf.raw_tau)
    assert_close(jnp.sum(g * v), jvp, rtol=1e-9)
    assert_close(jvp, fd, rtol=1e-5, atol=1e-10)


def _image_grad_jvp(vol, tf, cam, target, v, **kw):
    """The render of `tf` with its extinction table `tf.raw_tau` as the variable: the image, the
    gradient of the squared error to `target` and its jvp along `v`."""
    def loss(raw_tau):
        t = type(tf)(raw_tau, tf.raw_color, tf.domain, parameterization=tf.parameterization)
        img = render(vol, t, cam, n_slices=10, **kw)
        return jnp.sum((img - target) ** 2), img

    (_, img), g = jax.value_and_grad(loss, has_aux=True)(tf.raw_tau)
    return img, g, jax.jvp(lambda r: loss(r)[0], (tf.raw_tau,), (v,))[1]


# the 48-pixel cases run every batch kind (big, full, small); one batch only, and post's
# 48-pixel case (the frustum's covers the same scheduler), under -m slow
@pytest.mark.parametrize("method, batch_pixels, chunk", [
    pytest.param("post", None, 2, marks=pytest.mark.slow),
    pytest.param("frustum", None, 2, marks=pytest.mark.slow),
    ("frustum", 48, 3), pytest.param("post", 48, 3, marks=pytest.mark.slow)])
def test_scheduled_tiles_give_the_one_tile_image_and_gradient(method, batch_pixels, chunk):
    # tiles in batches, chunk by chunk, skipping the pairs that see no non-empty brick (here the
    # tiles whose rays miss the volume and the TF's empty bins): image, jvp and gradient w.r.t.
    # the nonzero TF entries equal the one-tile render without skipping. 20 x 18 px in 4-px
    # tiles (the last column padded); with 48 pixels per batch (3 tiles) and eighths in any
    # image (here batches of one tile), full batches run beside the small ones, and for post
    # big batches (BIG_BATCHES x 3 tiles) before them
    sizes = {} if batch_pixels is None else dict(batch_pixels=batch_pixels, eighths_min_tiles=1)
    vol = datasets.marschner_lobb(12, dtype=F64)
    rng = np.random.default_rng(5)
    tau = np.where(np.arange(16) >= 7, rng.uniform(0.5, 4, 16), 0.0)
    tf = jaxvr.Grid.from_table(jnp.asarray(tau), jnp.asarray(rng.uniform(0.1, 0.9, (16, 3))),
                               domain=[(0, 1)], parameterization="bounded")
    cam = look_at((2.0, -1.3, 1.1), (0, 0, 0), image_size=(20, 18), width=4.0, dtype=F64)
    target = jnp.asarray(rng.uniform(0, 0.5, (20, 18, 4)))

    def run(**kw):
        return _image_grad_jvp(vol, tf, cam, target, jnp.asarray(tau > 0, F64), method=method,
                               chunk=chunk, **kw)

    img0, g0, j0 = run(tile=None, skip_empty=False)
    img1, g1, j1 = run(tile=4, skip_empty=True, **sizes)
    assert float(img0[..., 3].max()) > 0.3 and float(img0[..., 3].min()) == 0.0
    assert_close(img1, img0, atol=1e-12)
    nonzero = jnp.asarray(tau > 0)
    assert float(jnp.max(jnp.abs(g0))) > 0
    assert_close(jnp.where(nonzero, g1, 0.0), jnp.where(nonzero, g0, 0.0), rtol=1e-10,
                 atol=1e-12)
    assert_close(j1, j0, rtol=1e-10)


# post and frustum (bands sharing a row of corners); segment's bands split pixel-centre rays as
# post's do, under -m slow
@pytest.mark.parametrize("method", ["post", pytest.param("segment", marks=pytest.mark.slow),
                                    "frustum"])
def test_bands_of_rows_give_the_one_piece_image_and_gradient(method):
    # without skipping, an image of more than BAND_PIXELS runs in bands of whole rows one after
    # another (frustum bands share their edge row of corners): 20 x 18 px in 3 bands of 7 rows
    # (the last one padded by a row) give the image, jvp and gradient of the one-piece render
    vol = datasets.marschner_lobb(12, dtype=F64)
    rng = np.random.default_rng(6)
    tf = jaxvr.Grid.from_table(jnp.asarray(rng.uniform(0.0, 4, 16)),
                               jnp.asarray(rng.uniform(0.1, 0.9, (16, 3))),
                               domain=[(0, 1)], parameterization="bounded")
    cam = look_at((2.0, -1.3, 1.1), (0, 0, 0), image_size=(20, 18), width=4.0, dtype=F64)
    target = jnp.asarray(rng.uniform(0, 0.5, (20, 18, 4)))
    v = jnp.asarray(rng.normal(size=16))

    def run(band_pixels=None):  # a field of render's Schedule: a static argument of its jit
        return _image_grad_jvp(vol, tf, cam, target, v, method=method, chunk=3, tile=None,
                               skip_empty=False, band_pixels=band_pixels)

    # one piece: render's own BAND_PIXELS exceed these 360 px. The scene, tile=None and chunk 3
    # are the scheduled-tiles test's reference, whose compiled programs this one reuses when
    # both run in one process
    assert min(internals.tiling.BAND_PIXELS.values()) > 20 * 18
    img0, g0, j0 = run()
    traces = TRACES["render"]
    img1, g1, j1 = run(126)
    assert TRACES["render"] > traces  # a trace of its own (with the bands)
    assert float(img0[..., 3].max()) > 0.3
    assert_close(img1, img0, atol=1e-12)
    assert float(jnp.max(jnp.abs(g0))) > 0
    assert_close(g1, g0, rtol=1e-10, atol=1e-12)
    assert_close(j1, j0, rtol=1e-10)


def test_gradient_wrt_volume_values_is_finite_and_matches_fd():
    vol = jaxvr.Volume(datasets.marschner_lobb(8, dtype=F64).fields, spacing=(2 / 7,) * 3,
                       origin=(-1, -1, -1))
    tf = step_tf(16, 0.5, 3.0)
    tf = jaxvr.Grid.from_table(jnp.asarray(np.linspace(0.2, 4, 16)),
                               jnp.full((16, 3), 0.5), domain=[(0, 1)])
    cam = look_at((2.0, 1.3, 1.1), (0, 0, 0), image_size=(5, 5), width=2.6, dtype=F64)

    def loss(fields):
        return jnp.sum(render(jaxvr.Volume(fields, spacing=vol.spacing, origin=vol.origin), tf,
                              cam, method="frustum", n_slices=8)[..., 3])

    v = jnp.asarray(np.random.default_rng(2).normal(size=vol.fields.shape))
    _, jvp = jax.jvp(loss, (vol.fields,), (v,))
    fd = fd_jvp(loss, vol.fields, v, rel_step=1e-7)
    assert_close(jvp, fd, rtol=1e-4)


@pytest.mark.parametrize("method", ["frustum", pytest.param("segment", marks=pytest.mark.slow)])
def test_jitted_camera_gradient_matches_fd(method):
    """`jax.jit(jax.grad)` w.r.t. the eye and the pixel size against central differences: the
    ray-box test and the slab lengths use selections, not `jnp.maximum`/`clip`, whose jitted
    derivative went silently to 0 on a recomputed operand (a jitted gradient 4.6x the eager
    one). The ray-box test and slab lengths are shared by every view-aligned method."""
    n = 10
    z, y, x = np.meshgrid(*(np.linspace(-1, 1, n),) * 3, indexing="ij")
    density = 0.5 + 0.3 * np.sin(2 * x + 0.3) * np.cos(1.7 * y - 0.2) + 0.1 * z
    grad_mag = 1.0 + 0.6 * np.cos(1.3 * x + 2 * z) + 0.05 * y
    vol = jaxvr.Volume([density, grad_mag], spacing=(2 / (n - 1),) * 3, origin=(-1, -1, -1))
    rng = np.random.default_rng(0)
    tf = jaxvr.Grid.from_table(jnp.asarray(rng.uniform(0.5, 3, (4, 4))),
                               jnp.asarray(rng.uniform(0.1, 0.9, (4, 4, 3))),
                               domain=[(0, 1), (0, 2)])
    cam = look_at((2.6, -1.8, 1.6), (0, 0, 0), image_size=(6, 6), width=2.4, dtype=F64)
    w = jnp.asarray(rng.normal(size=(6, 6, 4)))

    @jax.jit
    def loss(eye, pixel_size):
        c = eqx.tree_at(lambda q: (q.eye, q.pixel_size), cam, (eye, pixel_size))
        return jnp.sum(w * render(vol, tf, c, method=method, n_slices=10))

    g_eye, g_px = jax.jit(jax.grad(loss, argnums=(0, 1)))(cam.eye, cam.pixel_size)
    h = 1e-6
    fd_eye = [(loss(cam.eye + h * e, cam.pixel_size) - loss(cam.eye - h * e, cam.pixel_size))
              / (2 * h) for e in np.eye(3)]
    fd_px = (loss(cam.eye, cam.pixel_size + h) - loss(cam.eye, cam.pixel_size - h)) / (2 * h)
    assert float(jnp.max(jnp.abs(g_eye))) > 0.1
    assert_close(g_eye, jnp.stack(fd_eye), rtol=1e-6, atol=1e-8)
    assert_close(g_px, fd_px, rtol=1e-6, atol=1e-8)


def test_render_runs_in_the_volumes_dtype():
    """A float64 TF (the default dtype under x64) on a float32 volume renders in float32, as
    the same TF in float32 does (it failed inside `lax.scan` on mixed carries), and its gradient
    comes back in float64; a float64 volume renders in float64 whatever the TF's dtype."""
    fields = datasets.marschner_lobb(8, dtype=jnp.float32).fields
    vol32 = jaxvr.Volume(fields, spacing=(2 / 7,) * 3, origin=(-1, -1, -1))
    vol64 = jaxvr.Volume(fields.astype(F64), spacing=vol32.spacing, origin=vol32.origin)
    tau = np.linspace(0.2, 4, 16)
    tf64 = jaxvr.Grid.from_table(jnp.asarray(tau, F64), jnp.full((16, 3), 0.5, F64),
                                 domain=[(0, 1)])
    tf32 = jaxvr.Grid.from_table(jnp.asarray(tau, jnp.float32),
                                 jnp.full((16, 3), 0.5, jnp.float32), domain=[(0, 1)])
    cam = look_at((2.0, 1.3, 1.1), (0, 0, 0), image_size=(5, 5), width=2.6)
    for method in ("post", "frustum"):
        img = render(vol32, tf64, cam, method=method, n_slices=8)
        assert img.dtype == jnp.float32
        assert_close(img, render(vol32, tf32, cam, method=method, n_slices=8), atol=1e-6)
        assert render(vol64, tf32, cam, method=method, n_slices=8).dtype == F64
    g = jax.grad(lambda t: jnp.sum(render(vol32, t, cam, n_slices=8)))(tf64)
    assert g.raw_tau.dtype == F64 and float(jnp.max(jnp.abs(g.raw_tau))) > 0


def test_vmap_over_cameras_equals_loop():
    vol = datasets.marschner_lobb(12, dtype=F64)
    tf = step_tf(16, 0.5, 5.0)
    cams = orbit(4, radius=3.0, image_size=(8, 8), width=2.6, dtype=F64)
    batched = render(vol, tf, cams, method="frustum", n_slices=12)
    assert batched.shape == (4, 8, 8, 4)
    from jaxvr.camera import camera_at
    for i in range(4):
        one = render(vol, tf, camera_at(cams, i), method="frustum", n_slices=12)
        assert_close(batched[i], one, atol=1e-12)
    explicit = jax.vmap(lambda c: render(vol, tf, c, method="frustum", n_slices=12))(cams)
    assert_close(explicit, batched, atol=1e-12)


def test_render_traces_once_per_configuration():
    vol = datasets.marschner_lobb(10)
    tf = step_tf(16, 0.5, 5.0, dtype=jnp.float32)
    cam = look_at((3, 1, 1), (0, 0, 0), image_size=(6, 6))
    cam2 = look_at((1, 3, 1), (0, 0, 0), image_size=(6, 6))
    render(vol, tf, cam, n_slices=9, method="segment")
    before = TRACES["render"]
    tf2 = jaxvr.Grid(tf.raw_tau * 2, tf.raw_color, tf.domain, parameterization="bounded")
    render(vol, tf2, cam2, n_slices=9, method="segment")
    render(vol, tf, cam2, n_slices=9, method="segment")
    assert TRACES["render"] == before
    render(vol, tf, cam, n_slices=10, method="segment")
    assert TRACES["render"] == before + 1


# ------------------------------------------------------------------------------------------
# Robustness


# the frustum (corners, eye-space gradients) in the default run; post and segment, whose finite
# values and gradients the property tests also check, under -m slow
@pytest.mark.parametrize("method", [pytest.param("post", marks=pytest.mark.slow),
                                    pytest.param("segment", marks=pytest.mark.slow), "frustum"])
def test_no_nan_in_degenerate_scenes(method):
    ml = datasets.marschner_lobb(10, dtype=F64)
    # a constant field (zero gradient everywhere) on the same grid: the same compiled programs
    const = jaxvr.Volume(jnp.full(ml.shape, 0.5, F64), spacing=ml.spacing, origin=ml.origin,
                         names=ml.names)
    single = np.zeros(16)
    single[9] = 5.0
    tfs = {
        "empty": jaxvr.Grid.from_table(jnp.zeros(16, F64), jnp.zeros((16, 3), F64),
                                       domain=[(0, 1)], parameterization="bounded"),
        "opaque": jaxvr.Grid.from_table(jnp.full(16, 1e6, F64), jnp.full((16, 3), 0.7, F64),
                                        domain=[(0, 1)], parameterization="bounded"),
        "single": jaxvr.Grid.from_table(jnp.asarray(single), jnp.full((16, 3), 0.7, F64),
                                        domain=[(0, 1)], parameterization="bounded"),
    }
    cams = [look_at((2.5, 1.0, 1.0), (0, 0, 0), image_size=(6, 6), width=2.5, dtype=F64),
            look_at((0.1, 0.05, 0.0), (1, 0.5, 0.2), image_size=(6, 6), projection="perspective",
                    fov_y=60, dtype=F64)]  # the second camera sits inside the volume
    for vol in (ml, const):
        for name, tf in tfs.items():
            for cam in cams:
                def image(raw, tf=tf, vol=vol, cam=cam):
                    t = jaxvr.Grid(raw, tf.raw_color, tf.domain, parameterization="bounded")
                    return render(vol, t, cam, method=method, n_slices=8)
                img, vjp = jax.vjp(image, tf.raw_tau)
                (grad,) = vjp(jnp.ones_like(img))  # the gradient of the image's sum
                assert_finite((img, grad), what=f"{name} {method}")
                assert float(img.min()) >= 0 and float(img[..., 3].max()) <= 1 + 1e-12
    img = render(ml, tfs["opaque"], cams[0], method=method, n_slices=8)
    assert float(img[..., 3].max()) == pytest.approx(1.0)


@pytest.mark.parametrize("method", ["post", "segment", "frustum"])
def test_axis_aligned_camera_with_rays_missing_the_volume(method):
    """Rays parallel to a face and outside the box have an infinite slab interval: they must
    render transparent black, not NaN."""
    vol = datasets.marschner_lobb(10)
    tf = step_tf(16, 0.3, 5.0, dtype=jnp.float32)
    cam = look_at((0.0, -4.0, 0.0), (0, 0, 0), image_size=(12, 12), width=4.0)
    img = np.asarray(render(vol, tf, cam, method=method, n_slices=12))
    assert np.all(np.isfinite(img))
    assert np.all(img[:, :2] == 0) and np.all(img[:, -2:] == 0)  # left/right of the box
    assert img[..., 3].max() > 0.5


def test_background_makes_the_image_opaque():
    vol = datasets.marschner_lobb(10)
    tf = step_tf(16, 0.5, 5.0, dtype=jnp.float32)
    cam = look_at((3, 1, 1), (0, 0, 0), image_size=(6, 6), width=4.0)
    plain = render(vol, tf, cam, n_slices=9)
    bg = render(vol, tf, cam, n_slices=9, background=(1.0, 0.0, 0.5))
    assert_close(bg[..., 3], np.ones((6, 6)), atol=0)
    p = np.asarray(plain, np.float64)
    assert_close(bg[..., :3], p[..., :3] + (1 - p[..., 3:]) * np.array([1.0, 0.0, 0.5]),
                 atol=1e-6)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"n_slices": 0}, "n_slices must be an integer >= 2"),
        ({"method": "raycast"}, "method must be one of"),
        ({"formula": "exact", "method": "frustum"}, "use method='segment'"),
        ({"n_slices": 4, "slice_distance": 0.1}, "exactly one of n_slices and slice_distance"),
        ({"background": (1.0, 0.0)}, "background must be an RGB triple"),
    ],
)
def test_bad_render_arguments(kwargs, match):
    vol = datasets.marschner_lobb(8)
    tf = step_tf(16, dtype=jnp.float32)
    cam = look_at((3, 1, 1), (0, 0, 0), image_size=(4, 4))
    with pytest.raises(ValueError, match=match):
        render(vol, tf, cam, **kwargs)


def test_tf_dimension_must_match_fields():
    vol = datasets.default_scene(n=8)
    with pytest.raises(ValueError, match="tf has 1 dimensions but the volume has 2 fields"):
        render(vol, step_tf(16, dtype=jnp.float32), look_at((3, 1, 1), (0, 0, 0),
                                                           image_size=(4, 4)))


def test_camera_with_zero_size_image_raises():
    with pytest.raises(ValueError, match="image_size entries must be an integer >= 1"):
        look_at((3, 1, 1), (0, 0, 0), image_size=(0, 4))


def test_stack_cameras_requires_one_image_size():
    a = look_at((3, 1, 1), (0, 0, 0), image_size=(4, 4))
    b = look_at((3, 1, 1), (0, 0, 0), image_size=(5, 4))
    with pytest.raises(ValueError, match="share image_size"):
        stack_cameras([a, b])


# ------------------------------------------------------------------------------------------
# 2-D TFs, surfaceness, shading, real data


@pytest.mark.slow  # 22 s; the thin-curve coverage test below renders the same scene by default
def test_methods_converge_on_two_field_scene_with_2d_tf():
    """All three methods approach the reference as slices are added (2-D TF, smooth Gaussian
    mixture over (r, z)); frustum against the area-averaged reference, the others against the
    point-sampled one."""
    vol = datasets.two_field_circles(17, dtype=F64)
    tf = jaxvr.GaussianMixture(jnp.asarray([[0.8, 0.2], [0.5, -0.4]]),
                               np.array([[0.08, 0.3], [0.1, 0.2]]), [6.0, 4.0],
                               [[0.9, 0.4, 0.1], [0.1, 0.5, 0.9]], domain=[(0, 1.8), (-1, 1)],
                               resolution=(24, 20)).table()
    cam = look_at((2.5, -1.6, 1.5), (0, 0, 0), image_size=(14, 14), width=2.6, dtype=F64)
    ref1 = render_reference(vol, tf, cam, subpixels=1)
    ref3 = render_reference(vol, tf, cam, subpixels=3)
    errs = {}
    for method, ref in (("post", ref1), ("segment", ref1), ("frustum", ref3)):
        errs[method] = [rmse(render(vol, tf, cam, method=method, n_slices=n), ref)
                        for n in (8, 32)]
    print("two-field 2-D TF errors [8, 32 slices]:", errs)
    for method, (coarse, fine) in errs.items():
        assert fine < coarse, method
    assert errs["segment"][1] < errs["segment"][0] / 2


def test_surfaceness_on_a_linear_field_scales_extinction_by_gradient():
    """For s = a x (constant |grad s| = a) and chi = 1 the frustum's optical depth is multiplied
    by a / g0 (paper Eq. 9): equal to a plain render with tau scaled by a / g0."""
    n = 9
    x = np.linspace(0, 1, n)
    a = 0.6
    field = np.broadcast_to((a * x)[None, None, :], (n, n, n)).astype(np.float64)
    vol = jaxvr.Volume(jnp.asarray(field), spacing=(1 / (n - 1),) * 3)
    tau = np.linspace(0.5, 3.0, 10)
    col = np.tile([[0.8, 0.5, 0.2]], (10, 1))
    tf = jaxvr.Grid.from_table(jnp.asarray(tau), jnp.asarray(col), domain=[(0, 0.6)],
                               parameterization="bounded")
    tf_scaled = jaxvr.Grid.from_table(jnp.asarray(tau * a / 2.0), jnp.asarray(col),
                                      domain=[(0, 0.6)], parameterization="bounded")
    surf = jaxvr.Surfaceness(jnp.ones(4, F64), domain=[(0, 0.6)], g0=2.0)
    cam = look_at((0.5, -3.0, 0.5), (0.5, 0.5, 0.5), image_size=(6, 6), width=0.9, dtype=F64)
    with_surf = render(vol, tf, cam, method="frustum", n_slices=12, surfaceness=surf)
    plain = render(vol, tf_scaled, cam, method="frustum", n_slices=12)
    assert_close(with_surf, plain, atol=1e-10)
    off = jaxvr.Surfaceness(jnp.zeros(4, F64), domain=[(0, 0.6)], g0=2.0)
    assert_close(render(vol, tf, cam, method="frustum", n_slices=12, surfaceness=off),
                 render(vol, tf, cam, method="frustum", n_slices=12), atol=1e-12)


def test_phong_shading_with_gradient_along_the_view():
    """Gradient parallel to the view direction: |n.l| = 1, so shading gives
    C (ambient + diffuse) + specular alpha; ambient = 1, diffuse = specular = 0 is a no-op."""
    n = 9
    z = np.linspace(0, 1, n)
    field = np.broadcast_to(z[:, None, None] * 0.8, (n, n, n)).astype(np.float64)
    vol = jaxvr.Volume(jnp.asarray(field), spacing=(1 / (n - 1),) * 3)
    tf = step_tf(16, 0.2, 2.0)
    cam = look_at((0.5, 0.5, 3.0), (0.5, 0.5, 0.5), up=(0, 1, 0), image_size=(5, 5), width=0.8,
                  dtype=F64)
    plain = np.asarray(render(vol, tf, cam, method="frustum", n_slices=16))
    unit = render(vol, tf, cam, method="frustum", n_slices=16,
                  shading=jaxvr.Phong(ambient=1.0, diffuse=0.0, specular=0.0))
    assert_close(unit, plain, atol=1e-12)
    lit = np.asarray(render(vol, tf, cam, method="frustum", n_slices=16,
                            shading=jaxvr.Phong(ambient=0.2, diffuse=0.5, specular=0.3)))
    # per segment C' = 0.7 C + 0.3 alpha; composited, the same linear map of (C, A)
    assert_close(lit[..., :3], 0.7 * plain[..., :3] + 0.3 * plain[..., 3:], atol=1e-12)


def test_ct_head_png(tmp_path):
    """Render the real CT head (Debian invesalius-examples) to a PNG: skin and bone."""
    try:
        vol = datasets.ct_head(downsample=4)
    except FileNotFoundError as err:
        pytest.skip(str(err))
    vol = vol.normalized(0, -1024.0, 2000.0)
    s = (np.arange(96) + 0.5) / 96 * 3024 - 1024
    tau = np.where((s > -300) & (s < 100), 0.05, 0.0) + np.where(s > 400, 2.0, 0.0)
    col = np.where((s > 400)[:, None], [0.95, 0.93, 0.85], [0.85, 0.55, 0.45])
    tf = jaxvr.Grid.from_table(jnp.asarray(tau, jnp.float32), jnp.asarray(col, jnp.float32),
                               domain=[(0, 1)], parameterization="bounded")
    c = np.asarray(vol.center)
    cam = look_at(c + np.array([0.0, -2.0, 0.3]) * vol.diagonal, c, image_size=(96, 96),
                  width=vol.diagonal * 0.85)
    img = np.asarray(render(vol, tf, cam, method="frustum", n_slices=96,
                            shading=jaxvr.Phong(), surfaceness=None))
    assert np.all(np.isfinite(img))
    assert 0.2 < float((img[..., 3] > 0.5).mean()) < 0.9  # the head fills part of the frame
    path = tmp_path / "ct_head.png"
    jaxvr.io.write_png(path, img, background=(1, 1, 1))
    back = jaxvr.io.read_png(path)
    assert back.shape[:2] == (96, 96)


# ------------------------------------------------------------------------------------------
# Skipping what a scene does not need: exact (empty space) or bounded (early termination)


def _ct_or_ml():
    try:
        vol = datasets.ct_head(downsample=4).normalized(0, -1024.0, 2000.0)
        name = "ct_head"
    except FileNotFoundError:
        vol, name = datasets.marschner_lobb(24), "marschner_lobb"
    return vol, name


@pytest.mark.parametrize("method", ["post", "segment", "frustum"])
def test_empty_space_skipping_leaves_the_image_unchanged(method):
    vol, _ = _ct_or_ml()
    s = (np.arange(64) + 0.5) / 64
    tau = np.where(s > 0.5, 3.0, 0.0)  # bone only: most bricks are empty
    col = np.tile([[0.9, 0.8, 0.7]], (64, 1))
    tf = jaxvr.Grid.from_table(jnp.asarray(tau, jnp.float32), jnp.asarray(col, jnp.float32),
                               domain=[(0, 1)], parameterization="bounded")
    c = np.asarray(vol.center)
    cam = look_at(c + np.array([0.3, -2.0, 0.5]) * vol.diagonal, c, image_size=(40, 40),
                  width=vol.diagonal * 0.9)
    plain = render(vol, tf, cam, method=method, n_slices=40, tile=None, skip_empty=False)
    skipped = render(vol, tf, cam, method=method, n_slices=40, tile=16, skip_empty=True,
                     chunk=4)
    assert float(plain[..., 3].max()) > 0.5
    assert_close(skipped, plain, atol=1e-6)
    # and something was skipped: some (tile, chunk) pairs see no non-empty brick
    from jaxvr import slice_depths
    from jaxvr._skipping import active_chunks
    from jaxvr.integrals import integral_table

    z = slice_depths(vol, cam, n_slices=40)
    active = active_chunks(vol, integral_table(tf), cam, 16, 3, 3, z[0:36:4], z[4:40:4],
                            jnp.float32)
    assert 0 < float(jnp.mean(active)) < 0.9


@pytest.mark.parametrize(("method", "formula", "slicing", "projection"), [
    # view-aligned orthographic skipping is the perspective case's with parallel rays
    pytest.param("post", "kraus", "view", "orthographic", marks=pytest.mark.slow),
    pytest.param("frustum", "kraus", "view", "orthographic", marks=pytest.mark.slow),
    ("segment", "engel", "view", "perspective"), ("segment", "kraus", "object", "orthographic")])
def test_empty_tolerance_skips_a_faint_haze_within_its_bound(method, formula, slicing,
                                                            projection):
    # bone plus a haze that is nowhere 0: exact skipping finds no empty brick; a tolerance just
    # above the haze's whole-box optical depth skips it (within the bound, and by about the
    # haze's depth along the longest rays), one just below it keeps it. A ball in air, 32^3
    g = (np.arange(32) - 15.5) / 15.5
    r = np.sqrt(g[:, None, None] ** 2 + g[None, :, None] ** 2 + g[None, None, :] ** 2)
    vol = jaxvr.Volume(np.clip(1.1 - 1.5 * r, 0.0, 1.0).astype(np.float32))  # > 0.5 in r < 0.4
    diag = vol.diagonal  # of the box of voxel centres
    t = 4e-3
    haze = 0.95 * t / diag  # a ray along the whole diagonal gathers 0.95 t
    s = (np.arange(64) + 0.5) / 64
    tau = np.where(s > 0.5, 3.0, haze)
    col = np.where((s > 0.5)[:, None], [0.9, 0.8, 0.7], [0.3, 0.6, 0.9])
    tf = jaxvr.Grid.from_table(jnp.asarray(tau, jnp.float32), jnp.asarray(col, jnp.float32),
                               domain=[(0, 1)], parameterization="bounded")
    c = np.asarray(vol.center)
    view = dict(image_size=(40, 40), projection=projection)
    if projection == "orthographic":
        view["width"] = vol.diagonal * 0.9
    cam = look_at(c + np.array([0.3, -2.0, 0.5]) * vol.diagonal, c, **view)
    kw = dict(method=method, n_slices=40, slicing=slicing, chunk=4)
    if method != "post":
        kw["formula"] = formula
    if slicing == "view":
        kw["tile"] = 8
    plain = np.asarray(render(vol, tf, cam, skip_empty=False, **kw))
    exact = np.asarray(render(vol, tf, cam, **kw))
    fast = np.asarray(render(vol, tf, cam, empty_tolerance=t, **kw))
    assert float(plain[..., 3].max()) > 0.5
    np.testing.assert_allclose(exact, plain, atol=1e-6)
    diff = np.abs(fast - plain)
    assert float(diff[..., 3].max()) <= -np.expm1(-t) + 1e-6
    assert np.all(diff[..., :3] <= t * 0.9 + np.expm1(t) * plain[..., :3] + 1e-6)
    # the haze was skipped along a good part of some rays, not just somewhere (measured: 0.32 t
    # orthographic, 0.20 t perspective, 0.22 t object-aligned)
    assert float(diff[..., 3].max()) > 0.1 * t
    # a tolerance below the haze's whole-box depth keeps it: the image unchanged
    kept = np.asarray(render(vol, tf, cam, empty_tolerance=0.9 * haze * diag, **kw))
    np.testing.assert_allclose(kept, plain, atol=1e-6)
    from jaxvr._skipping import nonempty_bricks
    from jaxvr.integrals import integral_table

    table = integral_table(tf)
    assert bool(jnp.all(nonempty_bricks(vol, table, jnp.float32)[0]))
    assert float(jnp.mean(nonempty_bricks(vol, table, jnp.float32, t)[0])) < 0.9


def test_empty_tolerance_is_checked():
    vol = datasets.marschner_lobb(12)
    cam = look_at((2.0, -1.5, 1.0), (0, 0, 0), image_size=(8, 8))
    tf = jaxvr.Grid.from_table(jnp.ones((8,)), jnp.ones((8, 3)), domain=[(0, 1)],
                               parameterization="bounded")
    for bad in (-1e-3, 1.0, float("nan")):
        with pytest.raises(ValueError, match="empty_tolerance"):
            render(vol, tf, cam, empty_tolerance=bad)
    chi = jaxvr.Surfaceness(jnp.full((1, 8), 0.5), domain=[(0, 1)])
    with pytest.raises(ValueError, match="empty_tolerance"):
        render(vol, tf, cam, surfaceness=chi, empty_tolerance=1e-3)


@pytest.mark.parametrize("BRICK", [8, 4])
@pytest.mark.parametrize("shape", [(16, 16, 16), (9, 17, 33), (20, 7, 8), (2, 3, 2)])
def test_brick_value_ranges_match_a_loop_over_the_bricks(shape, BRICK):  # noqa: N803
    # brick b covers voxels [e b, min(e b + e, n - 1)] per axis (overlapping by one voxel)
    from jaxvr._skipping import brick_ranges

    f = np.random.default_rng(sum(shape)).normal(size=(2, *shape)).astype(np.float32)
    lo, hi, box_lo, box_hi = brick_ranges(jaxvr.Volume(f, spacing=(0.5, 1.0, 2.0)), BRICK)
    nb = [max(1, -(-(n - 1) // BRICK)) for n in shape]
    assert lo.shape == hi.shape == (2, *nb)
    for idx in np.ndindex(*nb):
        sl = tuple(slice(BRICK * i, min(BRICK * i + BRICK, n - 1) + 1)
                   for i, n in zip(idx, shape, strict=True))
        block = f[(slice(None), *sl)].reshape(2, -1)
        np.testing.assert_array_equal(np.asarray(lo)[(slice(None), *idx)], block.min(1))
        np.testing.assert_array_equal(np.asarray(hi)[(slice(None), *idx)], block.max(1))
    b = np.ravel_multi_index((nb[0] - 1, nb[1] - 1, nb[2] - 1), nb)  # the last brick's box
    np.testing.assert_allclose(box_hi[b], [(shape[2] - 1) * 0.5, shape[1] - 1.0,
                                           (shape[0] - 1) * 2.0])


def test_bricks_are_fine_in_small_volumes_and_coarse_in_large_ones():
    from jaxvr._skipping import brick_edge

    assert brick_edge((27, 64, 64)) == 4  # the CT head /4: 7 x 16 x 16 bricks of 4^3
    assert brick_edge((54, 128, 128)) == 4  # /2: 14 x 32 x 32 = 14336
    assert brick_edge((128, 128, 128)) == 8  # 32^3 = 32768 bricks of 4^3 would be too many


def test_default_tile_follows_the_image_size_and_bad_tiles_are_refused():
    from jaxvr._tiling import auto_tile

    assert [auto_tile((n, n)) for n in (64, 256, 512, 1024, 2048)] == [16, 16, 16, 32, 64]
    assert auto_tile((300, 700)) == 22
    vol = datasets.marschner_lobb(12)
    cam = look_at((2.0, -1.5, 1.0), (0, 0, 0), image_size=(8, 8))
    for bad in ("big", 0):
        with pytest.raises(ValueError, match="tile"):
            render(vol, jaxvr.Grid.from_table(jnp.ones((8,)), jnp.ones((8, 3)), domain=[(0, 1)],
                                              parameterization="bounded"), cam, tile=bad)


def test_early_termination_error_is_bounded_by_its_threshold():
    vol, _ = _ct_or_ml()
    tf = jaxvr.Grid.from_table(jnp.asarray(np.where(np.arange(32) > 12, 8.0, 0.0), jnp.float32),
                               jnp.full((32, 3), 0.6, jnp.float32), domain=[(0, 1)],
                               parameterization="bounded")
    c = np.asarray(vol.center)
    cam = look_at(c + np.array([0.0, -2.0, 0.2]) * vol.diagonal, c, image_size=(32, 32),
                  width=vol.diagonal * 0.6)
    plain = render(vol, tf, cam, method="frustum", n_slices=48, skip_empty=False)
    diffs = []
    for thr in (1e-2, 1e-4):
        fast = render(vol, tf, cam, method="frustum", n_slices=48, tile=8, chunk=4,
                      early_termination=thr)
        diffs.append(float(jnp.max(jnp.abs(fast - plain))))
        assert diffs[-1] <= thr
    assert diffs[0] > 0  # it did terminate early somewhere


# segment shares frustum's box means; post (15 s) under -m slow
@pytest.mark.parametrize("method", [pytest.param("post", marks=pytest.mark.slow), "frustum"])
def test_3d_tf_constant_along_the_third_field_equals_the_2d_render(method):
    vol2 = datasets.default_scene(n=12)
    third = jnp.asarray(np.random.default_rng(3).uniform(0, 1, vol2.shape), jnp.float32)
    vol3 = vol2.with_field(third, name="noise")
    gmax = vol2.value_range(field=1)[1]
    rng = np.random.default_rng(4)
    tau2 = rng.uniform(0, 4, (6, 5))
    col2 = rng.uniform(0, 1, (6, 5, 3))
    dom2 = [(0.0, 1.0), (0.0, gmax)]
    tf2 = jaxvr.Grid.from_table(jnp.asarray(tau2, jnp.float32), jnp.asarray(col2, jnp.float32),
                                domain=dom2, parameterization="bounded")
    tf3 = jaxvr.Grid.from_table(jnp.asarray(np.repeat(tau2[..., None], 4, -1), jnp.float32),
                                jnp.asarray(np.repeat(col2[:, :, None], 4, 2), jnp.float32),
                                domain=dom2 + [(0.0, 1.0)], parameterization="bounded")
    cam = look_at((2.5, 1.5, 1.0), (0, 0, 0), image_size=(10, 10), width=2.8)
    a = render(vol2, tf2, cam, method=method, n_slices=12)
    b = render(vol3, tf3, cam, method=method, n_slices=12)
    assert float(a[..., 3].max()) > 0.1
    assert_close(b, a, atol=2e-6)


# ------------------------------------------------------------------------------------------
# Trace-time specialisation: a TF of one colour looks up its extinction alone


def test_constant_colour_is_detected_on_concrete_tables_only():
    from jaxvr.integrals import integral_table

    one = jaxvr.Grid.from_table(jnp.asarray([0.0, 2.0, 0.0, 5.0]), jnp.tile(
        jnp.asarray([[0.9, 0.5, 0.1]]), (4, 1)), domain=[(0, 1)], parameterization="bounded")
    assert integral_table(one).constant_color
    assert not integral_table(step_tf()).constant_color  # a colour ramp
    seen = []

    @jax.jit
    def traced(tf):
        t = integral_table(tf)
        seen.append(t.constant_color)
        return t.tau_scale

    traced(one)
    assert seen == [False]


# each method once, and each slicing; the other three pairs under -m slow
@pytest.mark.parametrize(("method", "slicing"), [
    (m, s) if (m, s) in {("post", "view"), ("segment", "object"), ("frustum", "view")}
    else pytest.param(m, s, marks=pytest.mark.slow)
    for m in ("post", "segment", "frustum") for s in ("view", "object")])
def test_constant_colour_path_leaves_the_image_unchanged(method, slicing):
    from jaxvr.integrals import IntegralTable, integral_table

    vol = datasets.marschner_lobb(16, dtype=F64)
    s = (np.arange(32) + 0.5) / 32
    tf = jaxvr.Grid.from_table(jnp.asarray(np.where(s > 0.45, 6.0 * s, 0.0)),
                               jnp.tile(jnp.asarray([[0.8, 0.6, 0.2]]), (32, 1)),
                               domain=[(0, 1)], parameterization="bounded")
    fast = integral_table(tf)
    assert fast.constant_color
    general = IntegralTable(fast.prefix, fast.tau_scale, fast.domain, fast.shape,
                            constant_color=False)
    cam = look_at((2.0, -1.5, 1.2), (0, 0, 0), image_size=(20, 20), width=2.2)
    kw = dict(method=method, n_slices=24, slicing=slicing)
    a, b = render(vol, fast, cam, **kw), render(vol, general, cam, **kw)
    assert float(b[..., 3].max()) > 0.3
    assert_close(a, b, atol=1e-12)
