"""The exact reference (`render_reference`, analytic ray splitting, jaxvr/_ray_splitting.py)
against independent answers: closed forms, a per-voxel-plane composite written here in numpy
(axis-aligned rays, where the trilinear field is exactly piecewise linear), and the older
fixed-step reference converging to it."""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxvr
from jaxvr import _ray_splitting as rs
from jaxvr.camera import look_at

F64 = jnp.float64


def grid_tf(tau, col, domain):
    return jaxvr.Grid.from_table(jnp.asarray(tau, F64), jnp.asarray(col, F64), domain=domain,
                                 parameterization="bounded")


def rmse(a, b):
    return float(np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2)))


# ------------------------------------------------------------------------------------------
# Closed forms


def test_issue_reproducer_is_exact():
    """Issue 28: a feature thinner than the old reference's step at a voxel plane."""
    f = np.zeros((3, 2, 2))
    f[1] = 0.505
    vol = jaxvr.Volume(f, spacing=(1.2, 1.0, 1.0))
    tf = grid_tf([0.0, 50.0], np.ones((2, 3)), [(0, 1)])
    cam = look_at((0.6, 0.5, -1), (0.6, 0.5, 2), up=(0, -1, 0), image_size=(1, 1), width=0.5,
                  dtype=F64)
    img = jaxvr.render_reference(vol, tf, cam, subpixels=1)
    assert img.shape == (1, 1, 4) and img.dtype == np.float64
    np.testing.assert_allclose(img[0, 0], 1 - np.exp(-50 * 0.01 / 0.505), rtol=0, atol=1e-12)


def diagonal_cell(domain):
    """One cell, the field `x (1 - y)` (constant in z), seen along the diagonal `x = y` at
    `z = 0.5`: along the ray `w (1 - w)`, `w` in `[0, 1]`, maximum 1/4 at `w = 1/2`; chord
    `sqrt(2)`. Bins 0 and 1 of a 4-bin TF over `domain`: tau 2 and 7, colours red and blue."""
    f = np.zeros((2, 2, 2))
    f[:, 0, 1] = 1.0  # (k, j, i): i = 1, j = 0
    vol = jaxvr.Volume(f)
    tau = np.array([2.0, 7.0, 7.0, 7.0])
    col = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, 0, 1.0], [0, 0, 1.0]])
    cam = look_at((-1.0, -1.0, 0.5), (1.0, 1.0, 0.5), up=(0, 0, 1), image_size=(1, 1),
                  width=0.1, dtype=F64)
    return vol, grid_tf(tau, col, domain), cam


def test_extremum_exactly_at_a_bin_edge():
    """A cubic's interior maximum that touches the edge 1/4: the upper bin is met in one point
    only. Exact up to the tangency's own conditioning: a rounding `d` of the maximum opens a
    sliver of length ~ sqrt(d) ~ 1e-8, hence 1e-6."""
    vol, tf, cam = diagonal_cell([(0.0, 1.0)])
    img = jaxvr.render_reference(vol, tf, cam, subpixels=1)[0, 0]
    a = 1 - np.exp(-2.0 * np.sqrt(2))
    assert np.all(np.isfinite(img))
    np.testing.assert_allclose(img, [a, 0, 0, a], rtol=0, atol=1e-6)


def test_crossing_near_an_extremum():
    """The edge 0.248 just under the maximum 1/4: two crossings 0.045 apart in w (a near-double
    root) at `w = (1 -+ s) / 2`, `s = sqrt(1 - 4 e)`; exact to 1e-12."""
    e = 0.248
    vol, tf, cam = diagonal_cell([(e - 0.25, e + 0.75)])
    img = jaxvr.render_reference(vol, tf, cam, subpixels=1)[0, 0]
    s = np.sqrt(1 - 4 * e)
    la, lb = np.sqrt(2) * (1 - s) / 2, np.sqrt(2) * s  # bin 0 before and after, bin 1 between
    ta, tb = np.exp(-2 * la), np.exp(-7 * lb)
    red = (1 - ta) + ta * tb * (1 - ta)
    blue = ta * (1 - tb)
    alpha = 1 - ta * tb * ta
    np.testing.assert_allclose(img, [red, 0, blue, alpha], rtol=0, atol=1e-12)


def box_chord(origin, direction, lo, hi):
    """Length of the rays `(..., 3)` inside the box (numpy slabs; perspective: from t >= 0)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (lo - origin) / direction, (hi - origin) / direction
    t_in = np.max(np.minimum(t0, t1), axis=-1).clip(0)
    t_out = np.min(np.maximum(t0, t1), axis=-1)
    return np.clip(t_out - t_in, 0, None) * np.linalg.norm(direction, axis=-1)


def pixel_rays(cam):
    """`(origin, direction)` `(H, W, 3)` through pixel centres, in numpy (the camera's
    convention: `u = (i + 1/2 - W/2) p` along `right`, `v = (H/2 - 1/2 - j) p` along `up`)."""
    h, w = cam.image_size
    p = float(cam.pixel_size)
    u = (np.arange(w) + 0.5 - w / 2) * p
    v = (h / 2 - 0.5 - np.arange(h)) * p
    right, up, fwd, eye = (np.asarray(x, np.float64) for x in (cam.right, cam.up, cam.forward,
                                                              cam.eye))
    off = u[None, :, None] * right + v[:, None, None] * up
    if cam.projection == "orthographic":
        return eye + off, np.broadcast_to(fwd, off.shape)
    return np.broadcast_to(eye, off.shape), fwd + off


@pytest.mark.parametrize("projection", ["orthographic", "perspective"])
def test_constant_volume_on_a_bin_edge(projection):
    """A constant field exactly on an interior edge takes the upper bin (`floor`), everywhere:
    alpha = 1 - exp(-tau chord), colour c alpha, chord from numpy slabs."""
    vol = jaxvr.Volume(np.full((4, 5, 6), 0.5), spacing=(0.3, 0.25, 0.4), origin=(-1, 0, 0.5))
    tf = grid_tf([1.0, 3.0], [[0, 1.0, 0], [0.2, 0.4, 0.6]], [(0, 1)])
    kw = {"width": 2.5} if projection == "orthographic" else {"fov_y": 60.0}
    cam = look_at((1.3, -1.1, 2.9), np.asarray(vol.center), image_size=(9, 11),
                  projection=projection, dtype=F64, **kw)
    img = jaxvr.render_reference(vol, tf, cam, subpixels=1)
    lo, hi = (np.asarray(b) for b in vol.bounds)
    alpha = 1 - np.exp(-3.0 * box_chord(*pixel_rays(cam), lo, hi))
    assert (alpha > 0).sum() > 10 and (alpha == 0).sum() > 10  # some rays miss
    expect = np.concatenate([alpha[..., None] * np.array([0.2, 0.4, 0.6]), alpha[..., None]],
                            axis=-1)
    np.testing.assert_allclose(img, expect, rtol=0, atol=1e-13)


def test_a_ray_that_misses_is_zero():
    """Rays beside the box, looking away from it, or with the box behind a perspective eye: 0."""
    vol = jaxvr.Volume(np.random.default_rng(0).uniform(size=(4, 5, 6)))
    tf = grid_tf([5.0, 1.0], np.ones((2, 3)), [(0, 1)])
    kw = {"image_size": (9, 11), "dtype": F64}
    cams = [look_at((10, 10, 10), (11, 10, 10), width=1.0, **kw),
            look_at((10, 10, 10), (11, 10, 10), projection="perspective", **kw),
            look_at((9, 1, 1), (9, 1, -5), width=1.0, **kw),
            look_at((2.5, 2.0, 5), (2.5, 2.0, 9), projection="perspective", **kw)]
    for cam in cams:
        assert np.all(jaxvr.render_reference(vol, tf, cam, subpixels=1) == 0)
    # the last camera turned round sees the box
    cam = look_at((2.5, 2.0, 5), (2.5, 2.0, 0), projection="perspective", fov_y=10.0, **kw)
    assert np.all(jaxvr.render_reference(vol, tf, cam, subpixels=1)[..., 3] > 0.5)


# ------------------------------------------------------------------------------------------
# Axis-aligned views: an independent composite, voxel plane by voxel plane


def smooth_volume(rng, shape, n_fields, spacing, origin):
    """Random low-frequency fields `(F, nz, ny, nx)`, about [-0.1, 1.1] (some values outside the
    domain, so the edge bins clamp)."""
    nz, ny, nx = shape
    z, y, x = np.meshgrid(*(np.linspace(0, 1, n) for n in shape), indexing="ij")
    out = []
    for _ in range(n_fields):
        f = np.full(shape, 0.5)
        for _ in range(4):
            k = rng.uniform(0.5, 3.0, 3)
            f += 0.2 * np.sin(2 * np.pi * (k[0] * x + k[1] * y + k[2] * z) + rng.uniform(0, 7))
        out.append(f)
    return jaxvr.Volume(np.stack(out), spacing=spacing, origin=origin)


def plane_composite(fields, spacing, origin, tau, tau_c, domain, ray_o, axis, sign):
    """Numpy: the exact image of rays along grid axis `axis` (0 = x, 1 = y, 2 = z), direction
    `sign`, through the points `ray_o` `(N, 3)`. At each voxel plane the value is the bilinear
    interpolant at the ray's in-plane position; between planes the field is linear, so each
    segment is cut where a field crosses a bin edge and each piece composites in closed form."""
    fields = np.asarray(fields)
    n_f = fields.shape[0]
    arr_axis = 3 - axis  # array axis of (F, nz, ny, nx)
    planes = np.moveaxis(fields, arr_axis, 1)  # (F, n_axis, a, b) with (a, b) the other two
    others = [a for a in (2, 1, 0) if a != axis]  # world axes of the remaining array axes
    n_axis = fields.shape[arr_axis]
    order = range(n_axis) if sign > 0 else range(n_axis - 1, -1, -1)
    bins = np.asarray(tau).shape
    out = np.zeros((len(ray_o), 4))
    for r, o in enumerate(ray_o):
        idx, wts = [], []
        inside = True
        for a, size in zip(others, planes.shape[2:], strict=True):
            u = (o[a] - origin[a]) / spacing[a]
            if not 0 <= u <= size - 1:
                inside = False
                break
            i0 = min(int(np.floor(u)), size - 2)
            idx.append(i0)
            wts.append(u - i0)
        if not inside:
            continue
        (i0, j0), (wa, wb) = idx, wts
        p = planes[:, :, i0:i0 + 2, j0:j0 + 2]
        vals = ((1 - wa) * ((1 - wb) * p[:, :, 0, 0] + wb * p[:, :, 0, 1])
                + wa * ((1 - wb) * p[:, :, 1, 0] + wb * p[:, :, 1, 1]))  # (F, n_axis)
        vals = vals[:, list(order)]
        c, alpha = np.zeros(3), 0.0
        for k in range(n_axis - 1):
            a_v, b_v = vals[:, k], vals[:, k + 1]
            ws = [0.0, 1.0]
            for f in range(n_f):
                lo, hi = domain[f]
                ua = (a_v[f] - lo) * bins[f] / (hi - lo)
                ub = (b_v[f] - lo) * bins[f] / (hi - lo)
                for e in range(1, bins[f]):
                    if min(ua, ub) < e < max(ua, ub):
                        ws.append((e - ua) / (ub - ua))
            ws = np.sort(ws)
            for w0, w1 in zip(ws[:-1], ws[1:], strict=True):
                mid = a_v + 0.5 * (w0 + w1) * (b_v - a_v)
                ix = tuple(int(np.clip(np.floor((mid[f] - domain[f][0]) * bins[f]
                                                / (domain[f][1] - domain[f][0])), 0, bins[f] - 1))
                           for f in range(n_f))
                length = (w1 - w0) * spacing[axis]
                x = tau[ix] * length
                a_seg = -np.expm1(-x)
                c_seg = tau_c[ix] * (a_seg / tau[ix] if tau[ix] > 0 else length)
                c = c + (1 - alpha) * c_seg
                alpha = alpha + (1 - alpha) * a_seg
        out[r] = np.concatenate([c, [alpha]])
    return out


AXIS_VIEWS = [(2, -1, 1, 0), (2, 1, 2, 1), (0, 1, 3, 2), (1, -1, 2, 3), (0, -1, 1, 4)]


@pytest.mark.parametrize(("axis", "sign", "n_fields", "seed"), AXIS_VIEWS)
def test_axis_aligned_views_match_the_plane_composite(axis, sign, n_fields, seed):
    rng = np.random.default_rng(seed)
    vol = smooth_volume(rng, (5, 6, 7), n_fields, spacing=(0.3, 0.35, 0.4),
                        origin=(-0.4, 0.2, 0.1))
    res = {1: (14,), 2: (9, 7), 3: (5, 4, 6)}[n_fields]
    tau = rng.uniform(0, 8, res) * (rng.uniform(size=res) > 0.25)
    col = rng.uniform(0, 1, (*res, 3))
    domain = [(0.0, 1.0), (0.1, 0.9), (-0.2, 1.2)][:n_fields]
    tf = grid_tf(tau, col, domain)
    c = np.asarray(vol.center)
    eye = c.copy()
    eye[axis] -= sign * 5.0
    up = (0, 0, 1) if axis != 2 else (0, 1, 0)
    ext = np.asarray(vol.extent)
    cam = look_at(eye, c, up=up, image_size=(12, 10), width=1.2 * float(np.max(ext)),
                  dtype=F64)
    img = jaxvr.render_reference(vol, tf, cam, subpixels=1)
    ray_o, _ = pixel_rays(cam)
    table = tf.table()
    expect = plane_composite(vol.fields, vol.spacing, vol.origin, np.asarray(table.tau),
                             np.asarray(table.tau_c), domain, ray_o.reshape(-1, 3), axis, sign)
    expect = expect.reshape(img.shape)
    assert (expect[..., 3] > 0).sum() > 40 and (expect[..., 3] == 0).sum() > 10
    assert np.max(np.abs(img - expect)) <= 1e-10


def test_rays_along_voxel_edges_and_faces():
    """Pixel centres exactly on voxel columns (`x`, `y` integers, the box's faces included):
    each ray runs along cell edges, through voxel corners; or along a face (`x` integer only)."""
    rng = np.random.default_rng(5)
    vol = smooth_volume(rng, (5, 6, 7), 1, spacing=(1.0, 1.0, 1.0), origin=(0, 0, 0))
    tau = rng.uniform(0, 2, 14)
    col = rng.uniform(0, 1, (14, 3))
    tf = grid_tf(tau, col, [(0, 1)])
    for eye_y in (2.5, 2.25):
        cam = look_at((3.5, eye_y, 9.0), (3.5, eye_y, 0.0), up=(0, 1, 0), image_size=(12, 10),
                      width=10.0, dtype=F64)
        ray_o, _ = pixel_rays(cam)
        assert np.all(ray_o[..., 0] == np.round(ray_o[..., 0]))
        img = jaxvr.render_reference(vol, tf, cam, subpixels=1)
        expect = plane_composite(vol.fields, vol.spacing, vol.origin, np.asarray(tf.table().tau),
                                 np.asarray(tf.table().tau_c), [(0, 1)], ray_o.reshape(-1, 3),
                                 2, -1).reshape(img.shape)
        on_faces = (ray_o[..., 0] == 0) | (ray_o[..., 0] == 6)
        assert np.all(expect[on_faces & (np.abs(ray_o[..., 1] - 2.5) < 2.5)][..., 3] > 0)
        assert np.max(np.abs(img - expect)) <= 1e-10


def test_a_ray_through_voxel_corners_diagonally():
    """A ray along (1, 1, 1) through voxel corners crosses three planes at once at each corner:
    the same as the same ray displaced by 1e-9 (where the crossings separate), and finite."""
    rng = np.random.default_rng(6)
    vol = smooth_volume(rng, (5, 6, 7), 1, spacing=(1.0, 1.0, 1.0), origin=(0, 0, 0))
    tf = grid_tf(rng.uniform(0, 3, 14), rng.uniform(0, 1, (14, 3)), [(0, 1)])
    imgs = []
    for d in (0.0, 1e-9):
        cam = look_at((-1 + d, -1, -1), (4 + d, 4, 4), image_size=(1, 1), width=1e-3,
                      dtype=F64)
        imgs.append(jaxvr.render_reference(vol, tf, cam, subpixels=1))
    assert np.all(np.isfinite(imgs[0])) and imgs[0][0, 0, 3] > 0.1
    assert np.max(np.abs(imgs[0] - imgs[1])) < 1e-8


# ------------------------------------------------------------------------------------------
# The window size and the chunking do not change the result


def test_windows_and_chunks_do_not_change_the_result():
    """Many crossings per cell (a 40-bin TF, a steep field, values outside the domain), solved
    4 (the default) or 2 at a time, 2048 (the default) or 7 rays in flight: the same image."""
    rng = np.random.default_rng(7)
    vol = smooth_volume(rng, (4, 5, 4), 2, spacing=(0.5, 0.5, 0.5), origin=(0, 0, 0))
    fields = 3.0 * np.asarray(vol.fields) - 1.0
    tau = rng.uniform(0, 3, (40, 6))
    tau_c = tau[..., None] * rng.uniform(0, 1, (40, 6, 3))
    n = 50
    o = np.stack([rng.uniform(-0.2, 1.7, n), rng.uniform(-0.2, 2.2, n), np.full(n, -1.0)], -1)
    d = np.stack([rng.uniform(-0.3, 0.3, n), rng.uniform(-0.3, 0.3, n), np.ones(n)], -1)
    lo, hi = (np.asarray(b) for b in vol.bounds)
    t0, t1 = (lo - o) / d, (hi - o) / d
    t_in = np.max(np.minimum(t0, t1), axis=-1)
    t_out = np.min(np.maximum(t0, t1), axis=-1)
    domain = [(0.0, 1.0), (0.2, 0.8)]
    edges = rs.edges_per_cell(fields, domain, (40, 6))
    assert edges[0] > 2 * rs.WINDOW  # more crossings in a cell than one window takes
    out = [np.asarray(rs.integrate_rays(fields, vol.spacing, vol.origin, tau, tau_c, domain,
                                        o, d, t_in, t_out, window=w, chunk=c))
           for w, c in ((rs.WINDOW, rs.CHUNK), (2, 7))]
    assert np.all(np.isfinite(out[0])) and (out[0][:, 3] > 0).sum() > 20
    for other in out[1:]:
        assert np.max(np.abs(other - out[0])) < 1e-13


def test_derivative_roots_and_crossings():
    """The building blocks on cubics with known roots: `(w - a)(w - b)(w - c)` etc."""
    p = jnp.asarray([[0.0, -0.75, 0.0, 1.0],  # w^3 - 0.75 w: f' = 3 w^2 - 0.75
                     [1.0, 2.0, 0.0, 0.0],  # linear: no root
                     [0.5, 0.0, 0.0, 0.0],  # constant: none
                     [0.0, 0.0, 1.0, 0.0],  # w^2: f' = 2 w, one root
                     [0.0, 0.0, 0.0, 1.0]])  # w^3: f' = 3 w^2, double root at 0
    r = np.sort(np.asarray(rs.derivative_roots(p)), axis=1)
    np.testing.assert_allclose(r[0], [-0.5, 0.5], atol=1e-15)
    assert np.all(np.isinf(r[1])) and np.all(np.isinf(r[2]))
    assert r[3][0] == 0 and np.isinf(r[3][1])
    np.testing.assert_array_equal(r[4], [0.0, 0.0])
    # (w - 0.3)(w - 0.6)(w - 0.9) + 0.1: monotone piece [0.7732, 1]; crossing of level 0.1 at 0.9
    q = np.polynomial.polynomial.polyfromroots([0.3, 0.6, 0.9]) + np.array([0.1, 0, 0, 0])
    q = jnp.asarray(q[None])
    roots = np.sort(np.asarray(rs.derivative_roots(q))[0])
    w = rs.solve_crossings(q, jnp.asarray([0.1]), jnp.asarray([roots[1]]), jnp.asarray([1.0]),
                           jnp.asarray([True]), jnp.asarray([True]))
    np.testing.assert_allclose(np.asarray(w), [0.9], atol=1e-14)


# ------------------------------------------------------------------------------------------
# Oblique and perspective views: the fixed-step reference converges to the exact one


CONVERGENCE = [pytest.param(p, m, marks=marks) for p in ("orthographic", "perspective")
               for m, marks in (((4, 8), ()), ((4, 8, 16, 32), pytest.mark.slow))]


@pytest.mark.parametrize(("projection", "steps"), CONVERGENCE)
def test_fixed_step_reference_converges_to_the_exact_one(projection, steps):
    """The older reference (the field linear within each step) against the exact one, oblique
    views of Marschner-Lobb, a random 16-bin TF: its RMSE falls roughly 4x per halving of the
    step (second order; measured orthographic 4.3, 3.1, 3.1, 2.7 from h/2 to h/32, perspective
    2.5, 3.9, 3.5, 3.0: slower where near-tangent crossings, first order in the step, take
    over), its max abs falls too, and at its finest step its difference is within its own
    change over the last halving. (The exact image agrees with `numpy_exact_ray` to 2e-14 in
    the pixels where the old one is worst.)"""
    vol = jaxvr.datasets.marschner_lobb(13, dtype=F64)
    rng = np.random.default_rng(8)
    tf = grid_tf(rng.uniform(0, 6, 16), rng.uniform(0, 1, (16, 3)), [(0, 1)])
    kw = {"width": 2.8} if projection == "orthographic" else {"fov_y": 45.0}
    cam = look_at((2.5, 1.5, 1.0), (0, 0, 0), image_size=(12, 12), projection=projection,
                  dtype=F64, **kw)
    exact = jaxvr.render_reference(vol, tf, cam, subpixels=1)
    h = 2.0 / 12  # voxel spacing
    old = [jaxvr.render_reference(vol, tf, cam, subpixels=1, step=h / m) for m in steps]
    err = [rmse(o, exact) for o in old]
    worst = [float(np.max(np.abs(o - exact))) for o in old]
    print(f"{projection}: steps h/{steps}: RMSE {err}, max {worst}")
    for coarse, fine in zip(err[:-1], err[1:], strict=True):
        assert coarse / fine > 2.4  # ~4: second order
    for coarse, fine in zip(worst[:-1], worst[1:], strict=True):
        assert fine < coarse
    assert worst[-1] <= 2 * float(np.max(np.abs(old[-2] - old[-1])))


def numpy_trilinear(fields, spacing, origin, p):
    """The trilinear interpolant of `fields` `(F, nz, ny, nx)` at world points `p` `(N, 3)`."""
    fields = np.asarray(fields)
    n = fields.shape[:0:-1]  # (nx, ny, nz)
    u = [np.clip((p[:, a] - origin[a]) / spacing[a], 0, n[a] - 1) for a in range(3)]
    i0 = [np.minimum(np.floor(x).astype(int), n[a] - 2) for a, x in enumerate(u)]
    t = [x - i for x, i in zip(u, i0, strict=True)]
    out = 0.0
    for dz in (0, 1):
        for dy in (0, 1):
            for dx in (0, 1):
                w = ((t[0] if dx else 1 - t[0]) * (t[1] if dy else 1 - t[1])
                     * (t[2] if dz else 1 - t[2]))
                out = out + w * fields[:, i0[2] + dz, i0[1] + dy, i0[0] + dx]
    return out.T  # (N, F)


def numpy_exact_ray(fields, spacing, origin, tau, tau_c, domain, o, d, t_in, t_out):
    """One ray, re-derived in numpy: the parameters where it crosses any voxel plane, sorted;
    on each interval between them the field is a cubic, fitted through 4 of its values
    (`numpy_trilinear`); its bin-edge crossings from `numpy.roots`; each piece composited in
    closed form."""
    fields = np.asarray(fields)
    n = fields.shape[:0:-1]
    ts = [t_in, t_out]
    for a in range(3):
        if d[a] != 0:
            k = (origin[a] + spacing[a] * np.arange(n[a]) - o[a]) / d[a]
            ts += [t for t in k if t_in < t < t_out]
    ts = np.sort(ts)
    bins = np.asarray(tau).shape
    c, alpha = np.zeros(3), 0.0
    for ta, tb in zip(ts[:-1], ts[1:], strict=True):
        if tb <= ta:
            continue
        ws = np.array([0.0, 1 / 3, 2 / 3, 1.0])
        vals = numpy_trilinear(fields, spacing, origin, o + (ta + ws[:, None] * (tb - ta)) * d)
        cuts = [0.0, 1.0]
        for f, ((lo, hi), r) in enumerate(zip(domain, bins, strict=True)):
            coef = np.polyfit(ws, (vals[:, f] - lo) * r / (hi - lo), 3)
            for e in range(1, r):
                for z in np.roots(coef - np.array([0, 0, 0, e])):
                    if abs(z.imag) < 1e-12 and 0 < z.real < 1:
                        cuts.append(z.real)
        cuts = np.sort(cuts)
        mids = 0.5 * (cuts[1:] + cuts[:-1])
        mv = numpy_trilinear(fields, spacing, origin, o + (ta + mids[:, None] * (tb - ta)) * d)
        for (w0, w1), v in zip(zip(cuts[:-1], cuts[1:], strict=True), mv, strict=True):
            ix = tuple(int(np.clip(np.floor((v[f] - lo) * r / (hi - lo)), 0, r - 1))
                       for f, ((lo, hi), r) in enumerate(zip(domain, bins, strict=True)))
            length = (w1 - w0) * (tb - ta) * np.linalg.norm(d)
            a_seg = -np.expm1(-tau[ix] * length)
            c_seg = tau_c[ix] * (a_seg / tau[ix] if tau[ix] > 0 else length)
            c = c + (1 - alpha) * c_seg
            alpha = alpha + (1 - alpha) * a_seg
    return np.concatenate([c, [alpha]])


@pytest.mark.parametrize("projection", ["orthographic", "perspective"])
def test_oblique_rays_match_a_numpy_rederivation(projection):
    """Oblique rays (a 2-D TF) against `numpy_exact_ray`, to 1e-10 in every pixel."""
    rng = np.random.default_rng(9)
    vol = smooth_volume(rng, (5, 6, 7), 2, spacing=(0.3, 0.35, 0.4), origin=(-0.4, 0.2, 0.1))
    tau = rng.uniform(0, 8, (9, 7)) * (rng.uniform(size=(9, 7)) > 0.25)
    col = rng.uniform(0, 1, (9, 7, 3))
    domain = [(0.0, 1.0), (0.1, 0.9)]
    tf = grid_tf(tau, col, domain)
    c = np.asarray(vol.center)
    kw = {"width": 2.6} if projection == "orthographic" else {"fov_y": 35.0}
    cam = look_at(c + np.array([2.1, -1.3, 1.7]), c, image_size=(12, 10), projection=projection,
                  dtype=F64, **kw)
    img = jaxvr.render_reference(vol, tf, cam, subpixels=1)
    ray_o, ray_d = (x.reshape(-1, 3) for x in pixel_rays(cam))
    lo, hi = (np.asarray(b) for b in vol.bounds)
    with np.errstate(divide="ignore"):
        t0, t1 = (lo - ray_o) / ray_d, (hi - ray_o) / ray_d
    t_in = np.max(np.minimum(t0, t1), axis=-1).clip(0)
    t_out = np.min(np.maximum(t0, t1), axis=-1)
    table = tf.table()
    expect = np.zeros((len(ray_o), 4))
    for r in np.flatnonzero(t_out > t_in)[::3]:  # every third ray that meets the box
        expect[r] = numpy_exact_ray(vol.fields, vol.spacing, vol.origin, np.asarray(table.tau),
                                    np.asarray(table.tau_c), domain, ray_o[r], ray_d[r],
                                    t_in[r], t_out[r])
        assert np.max(np.abs(img.reshape(-1, 4)[r] - expect[r])) <= 1e-10, r
    assert (expect[:, 3] > 0.05).sum() >= 10
