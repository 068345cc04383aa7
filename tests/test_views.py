"""jaxvr.views: camera files (VTK/ParaView JSON, transforms.json), reference images, load_views.

The VTK tests render a small off-centre blob with `vtkGPUVolumeRayCastMapper` offscreen under a
vtkCamera set the way a VTK script sets it, dump that camera with `vtk_camera_entry`, read it
back with `load_views` and render with `jaxvr.render`: the alpha centroids agree to a fraction
of a pixel (measured: <= 0.03 px, correlation >= 0.996; vtk 9.7.2, Mesa llvmpipe, OSMesa).
"""

import json
import math
import os
import struct
import zlib

import imageio.v3 as iio
import jax.numpy as jnp
import numpy as np
import OpenEXR
import pytest

import jaxvr
from jaxvr import views
from jaxvr.io import write_exr, write_png

from .helpers import vtk_offscreen_unavailable

# --------------------------------------------------------------------------------------------
# helpers


def _srgb_to_linear(c):
    """IEC 61966-2-1, written out independently of the module."""
    c = np.asarray(c, np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def _png16(path, a, trns=None):
    """Write `a` uint16 `(H, W, C)` as a 16-bit PNG, row r filtered with filter type r % 5 (so
    the reader's unfiltering of all five types is exercised), with a `tRNS` chunk holding the
    bytes `trns` if given. Pillow cannot write these."""
    h, w, c = a.shape
    bpp = 2 * c
    raw = np.ascontiguousarray(a, ">u2").view(np.uint8).reshape(h, w * bpp).astype(np.int64)
    rows = []
    for r in range(h):
        x = raw[r]
        up = raw[r - 1] if r else np.zeros_like(x)
        left = np.concatenate([np.zeros(bpp, np.int64), x[:-bpp]])
        upleft = np.concatenate([np.zeros(bpp, np.int64), up[:-bpp]])
        ft = r % 5
        if ft == 0:
            pred = 0
        elif ft == 1:
            pred = left
        elif ft == 2:
            pred = up
        elif ft == 3:
            pred = (left + up) // 2
        else:
            p = left + up - upleft
            pa, pb, pc = abs(p - left), abs(p - up), abs(p - upleft)
            pred = np.where((pa <= pb) & (pa <= pc), left, np.where(pb <= pc, up, upleft))
        rows.append(bytes([ft]) + ((x - pred) % 256).astype(np.uint8).tobytes())

    def chunk(kind, data):
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))

    ctype = {1: 0, 2: 4, 3: 2, 4: 6}[c]
    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n"
                + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 16, ctype, 0, 0, 0))
                + (chunk(b"tRNS", trns) if trns is not None else b"")
                + chunk(b"IDAT", zlib.compress(b"".join(rows)))
                + chunk(b"IEND", b""))


def _write_rgb_exr(path, rgb):
    channels = {k: np.ascontiguousarray(rgb[..., i], np.float32) for i, k in enumerate("RGB")}
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 channels).write(os.fspath(path))


def _vtk_entry(image, size=(20, 10), **kw):
    e = {"image": image, "position": [0.0, -3.0, 0.0], "focal_point": [0.0, 0.0, 0.0],
         "view_up": [0.0, 0.0, 1.0], "view_angle": 30.0, "image_size": list(size)}
    e.update(kw)
    return e


def _dump(path, data):
    with open(path, "w") as f:
        json.dump(data, f)
    return path


def _cam_arrays(cam):
    return {k: np.asarray(getattr(cam, k), np.float64)
            for k in ("eye", "forward", "right", "up", "pixel_size")}


def _assert_same_cameras(a, b, tol=1e-6):
    assert a.image_size == b.image_size and a.projection == b.projection
    for k, v in _cam_arrays(a).items():
        np.testing.assert_allclose(_cam_arrays(b)[k], v, atol=tol, rtol=tol, err_msg=k)


# --------------------------------------------------------------------------------------------
# VTK alignment




N = 32
SPACING = (0.03, 0.032, 0.035)  # anisotropic, origin off zero: VTK's bounds are jaxvr's box
ORIGIN = (-0.4, -0.5, -0.6)
H_SAMPLE, TAU, LEVEL = 0.005, 30.0, 0.4
SIZE = (40, 30)  # (W, H), VTK's order


def _blob():
    """A Gaussian blob off the volume's centre: field `(N, N, N)` and the blob's centre."""
    lo = np.array(ORIGIN)
    hi = lo + (N - 1) * np.array(SPACING)
    c = lo + np.array([0.72, 0.3, 0.62]) * (hi - lo)
    k, j, i = np.meshgrid(*(np.arange(N),) * 3, indexing="ij")
    x = np.stack([lo[0] + i * SPACING[0], lo[1] + j * SPACING[1], lo[2] + k * SPACING[2]], -1)
    return np.exp(-np.sum((x - c) ** 2, -1) / (2 * 0.07**2)).astype(np.float32), c


def _vtk_render(field, setup):
    """VTK's GPU ray caster, offscreen: `(premultiplied RGBA (H, W, 4) top row first, the
    camera's entry from vtk_camera_entry)`. Opacity: a step at LEVEL to extinction TAU."""
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkOSOpenGLRenderWindow")
    import vtkmodules.vtkRenderingOpenGL2  # noqa: F401
    import vtkmodules.vtkRenderingVolumeOpenGL2  # noqa: F401
    from vtkmodules import vtkCommonCore, vtkCommonDataModel, vtkRenderingCore
    from vtkmodules.util import numpy_support
    from vtkmodules.vtkRenderingVolume import vtkGPUVolumeRayCastMapper

    img = vtkCommonDataModel.vtkImageData()
    img.SetDimensions(N, N, N)
    img.SetSpacing(*SPACING)
    img.SetOrigin(*ORIGIN)
    img.GetPointData().SetScalars(numpy_support.numpy_to_vtk(field.ravel(), deep=True))
    otf = vtkCommonDataModel.vtkPiecewiseFunction()
    op = float(-np.expm1(-TAU * H_SAMPLE))  # per sample of H_SAMPLE = the unit distance
    for x, y in ((0.0, 0.0), (LEVEL - 1e-3, 0.0), (LEVEL + 1e-3, op), (1.0, op)):
        otf.AddPoint(x, y)
    ctf = vtkRenderingCore.vtkColorTransferFunction()
    ctf.AddRGBPoint(0.0, 1.0, 1.0, 1.0)
    ctf.AddRGBPoint(1.0, 1.0, 1.0, 1.0)
    prop = vtkRenderingCore.vtkVolumeProperty()
    prop.SetScalarOpacity(otf)
    prop.SetColor(ctf)
    prop.ShadeOff()
    prop.SetInterpolationTypeToLinear()
    prop.SetScalarOpacityUnitDistance(H_SAMPLE)
    mapper = vtkGPUVolumeRayCastMapper()
    mapper.SetInputData(img)
    mapper.AutoAdjustSampleDistancesOff()
    mapper.SetSampleDistance(H_SAMPLE)
    mapper.SetImageSampleDistance(1.0)
    mapper.UseJitteringOff()
    mapper.LockSampleDistanceToInputSpacingOff()
    vol = vtkRenderingCore.vtkVolume()
    vol.SetMapper(mapper)
    vol.SetProperty(prop)
    ren = vtkRenderingCore.vtkRenderer()
    ren.SetBackground(0.0, 0.0, 0.0)
    ren.SetBackgroundAlpha(0.0)
    ren.AddVolume(vol)
    rw = vtkRenderingCore.vtkRenderWindow()
    rw.SetOffScreenRendering(1)
    rw.SetAlphaBitPlanes(1)
    rw.SetMultiSamples(0)
    rw.AddRenderer(ren)
    rw.SetSize(*SIZE)
    cam = ren.GetActiveCamera()
    setup(cam)
    ren.ResetCameraClippingRange()
    rw.Render()
    arr = vtkCommonCore.vtkFloatArray()
    rw.GetRGBAPixelData(0, 0, SIZE[0] - 1, SIZE[1] - 1, 0, arr)
    out = numpy_support.vtk_to_numpy(arr).reshape(SIZE[1], SIZE[0], 4)[::-1].copy()
    entry = views.vtk_camera_entry(cam, rw.GetSize(), "vtk.exr")
    rw.Finalize()
    return out, entry


def _centroid(a):
    r, c = np.mgrid[: a.shape[0], : a.shape[1]]
    return np.array([(a * r).sum(), (a * c).sum()]) / a.sum()


def _perspective(centre):
    def setup(cam):
        cam.SetPosition(*(centre + [1.9, -1.5, 1.2]))
        cam.SetFocalPoint(*(centre + [0.25, 0.1, -0.2]))  # the blob well off the image centre
        cam.SetViewUp(0.2, 0.1, 1.0)  # not orthogonal to the view: VTK orthogonalises it
        cam.SetViewAngle(32.0)
    return setup


def _horizontal(centre):
    def setup(cam):
        _perspective(centre)(cam)
        cam.UseHorizontalViewAngleOn()
        cam.SetViewAngle(40.0)
    return setup


def _parallel(centre):
    def setup(cam):
        cam.SetPosition(*(centre + [-1.2, -2.0, 0.9]))
        cam.SetFocalPoint(*(centre + [0.2, -0.1, -0.15]))
        cam.SetViewUp(0.0, 0.3, 1.0)
        cam.ParallelProjectionOn()
        cam.SetParallelScale(0.55)
    return setup


@pytest.mark.skipif(vtk_offscreen_unavailable() is not None,
                    reason=f"VTK cannot render offscreen: {vtk_offscreen_unavailable()}")
@pytest.mark.parametrize("setup", [_perspective, _horizontal, _parallel])
def test_vtk_camera_lines_up_with_jaxvr(tmp_path, setup):
    field, centre = _blob()
    img, entry = _vtk_render(field, setup(centre))
    assert entry["image_size"] == list(SIZE)
    write_exr(tmp_path / "vtk.exr", img)
    _dump(tmp_path / "cams.json", {"cameras": [entry]})
    vol = jaxvr.Volume(field, spacing=SPACING, origin=ORIGIN)
    v = views.load_views(tmp_path / "cams.json", volume=vol)
    assert v.cameras.image_size == (SIZE[1], SIZE[0]) and v.has_alpha and v.loss == "l2"
    r = 64
    centres = (np.arange(r) + 0.5) / r
    tf = jaxvr.Grid.from_table(np.where(centres > LEVEL, TAU, 0.0).astype(np.float32),
                               np.ones((r, 3), np.float32), domain=[(0.0, 1.0)],
                               parameterization="bounded")
    ours = np.asarray(jaxvr.render(vol, tf, jaxvr.camera_at(v.cameras, 0), method="post",
                                   slice_distance=H_SAMPLE))[..., 3]
    theirs = np.asarray(v.targets[0, ..., 3])
    c_vtk, c_ours = _centroid(theirs), _centroid(ours)
    mid = np.array([SIZE[1], SIZE[0]]) / 2
    assert np.linalg.norm(c_vtk - mid) > 4  # off-centre: a wrong scale or flip would show
    np.testing.assert_allclose(c_ours, c_vtk, atol=0.25)
    assert np.corrcoef(ours.ravel(), theirs.ravel())[0, 1] > 0.99
    assert abs(ours.sum() / theirs.sum() - 1) < 0.1


# --------------------------------------------------------------------------------------------
# VTK camera files


def test_vtk_entry_mapping_by_hand(tmp_path):
    e = _vtk_entry("a.png", size=(20, 10), position=[1.0, -3.0, 0.5], focal_point=[1.0, 0.0, 0.5],
                   view_up=[0.0, 0.5, 2.0], view_angle=60.0)
    h = _vtk_entry("b.png", size=(20, 10), position=[1.0, -3.0, 0.5],
                   focal_point=[1.0, 0.0, 0.5], view_angle=60.0, use_horizontal_view_angle=True)
    for top in ([e], {"cameras": [e]}):
        cams, names = views.read_vtk_cameras(_dump(tmp_path / "c.json", top))
        assert names == ["a.png"] and cams.image_size == (10, 20)
        assert cams.projection == "perspective"
        np.testing.assert_allclose(cams.eye[0], [1.0, -3.0, 0.5], atol=1e-6)
        np.testing.assert_allclose(cams.forward[0], [0, 1, 0], atol=1e-6)
        np.testing.assert_allclose(cams.right[0], [1, 0, 0], atol=1e-6)
        np.testing.assert_allclose(cams.up[0], [0, 0, 1], atol=1e-6)
        np.testing.assert_allclose(cams.pixel_size[0], 2 * math.tan(math.radians(30)) / 10,
                                   rtol=1e-6)
    cams, _ = views.read_vtk_cameras(_dump(tmp_path / "h.json", [h]))
    np.testing.assert_allclose(cams.pixel_size[0], 2 * math.tan(math.radians(30)) / 20, rtol=1e-6)
    p = _vtk_entry("c.png", size=(20, 10), parallel_projection=True, parallel_scale=2.5,
                   use_horizontal_view_angle=True)  # ignored by parallel projection, as in VTK
    cams, _ = views.read_vtk_cameras(_dump(tmp_path / "p.json", [p]))
    assert cams.projection == "orthographic"
    np.testing.assert_allclose(cams.pixel_size[0], 2 * 2.5 / 10, rtol=1e-6)


@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
def test_vtk_cameras_round_trip(tmp_path, projection):
    kw = {"fov_y": 40.0} if projection == "perspective" else {"width": 2.5}
    cams = jaxvr.orbit(3, center=(0.2, -0.1, 0.3), radius=2.5, image_size=(12, 18),
                       projection=projection, **kw)
    views.write_vtk_cameras(tmp_path / "c.json", cams, ["a.png", "b.png", "c.png"])
    back, names = views.read_vtk_cameras(tmp_path / "c.json")
    assert names == ["a.png", "b.png", "c.png"]
    _assert_same_cameras(cams, back)
    back2, names2, fmt = views.read_cameras(tmp_path / "c.json")
    assert fmt == "vtk" and names2 == names
    _assert_same_cameras(cams, back2)


@pytest.mark.parametrize("change, match", [
    ({"image_size": [10]}, "image_size must be"),
    ({"image_size": None}, "image_size must be"),
    ({"window_center": [0.1, 0.0]}, "window_center"),
    ({"position": [0.0, 0.0, 0.0]}, "view direction is zero"),
    ({"view_up": [0.0, 1.0, 0.0]}, "parallel to the view"),
    ({"view_angle": -3}, "view_angle"),
    ({"focal_point": "here"}, "focal_point must be 3"),
    ({"parallel_projection": "yes"}, "parallel_projection must be"),
])
def test_vtk_entry_errors(tmp_path, change, match):
    e = _vtk_entry("a.png", **change)
    if change.get("image_size", 0) is None:
        del e["image_size"]
    with pytest.raises(ValueError, match=match):
        views.read_vtk_cameras(_dump(tmp_path / "c.json", [e]))


def test_vtk_file_errors(tmp_path):
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ValueError, match="bad.json is not valid JSON"):
        views.read_vtk_cameras(tmp_path / "bad.json")
    with pytest.raises(ValueError, match="non-empty list"):
        views.read_vtk_cameras(_dump(tmp_path / "e.json", {"cameras": []}))
    two = [_vtk_entry("a.png"), _vtk_entry("b.png", size=(20, 12))]
    with pytest.raises(ValueError, match="entry 1 .*b.png.* image size"):
        views.read_vtk_cameras(_dump(tmp_path / "two.json", two))


def test_vtk_camera_entry_getters():
    class FakeCamera:  # what vtk_camera_entry needs of a vtkCamera: getters only
        def GetPosition(self): return (1.0, 2.0, 3.0)  # noqa: E704
        def GetFocalPoint(self): return (0.0, 0.0, 0.0)  # noqa: E704
        def GetViewUp(self): return (0.0, 0.0, 1.0)  # noqa: E704
        def GetViewAngle(self): return 25.0  # noqa: E704
        def GetUseHorizontalViewAngle(self): return 0  # noqa: E704
        def GetParallelProjection(self): return 1  # noqa: E704
        def GetParallelScale(self): return 0.75  # noqa: E704
        def GetWindowCenter(self): return (0.0, 0.0)  # noqa: E704

    e = views.vtk_camera_entry(FakeCamera(), (64, 48), "v.png")
    assert e["image"] == "v.png" and e["image_size"] == [64, 48]
    assert e["parallel_projection"] is True and e["parallel_scale"] == 0.75
    json.dumps(e)  # JSON-ready


# --------------------------------------------------------------------------------------------
# transforms.json


def test_transforms_round_trip(tmp_path):
    cams = jaxvr.orbit(4, center=(0.1, 0.2, -0.3), radius=3.0, image_size=(14, 22),
                       projection="perspective", fov_y=35.0)
    names = [f"train/r_{i}" for i in range(4)]
    views.write_transforms_json(tmp_path / "transforms.json", cams, names)
    back, got = views.read_transforms_json(tmp_path / "transforms.json")
    assert got == names
    _assert_same_cameras(cams, back)
    _, _, fmt = views.read_cameras(tmp_path / "transforms.json")
    assert fmt == "transforms"
    ortho = jaxvr.orbit(2, image_size=(8, 8))
    with pytest.raises(ValueError, match="perspective cameras only"):
        views.write_transforms_json(tmp_path / "o.json", ortho, ["a", "b"])
    with pytest.raises(ValueError, match="3 names for 4 cameras"):
        views.write_transforms_json(tmp_path / "t.json", cams, names[:3])


def _hand_transforms(**top):
    # camera at (1, 2, 3); its +x (right) is world +y, +y (up) world +z, +z (back) world +x:
    # it looks along world -x
    m = [[0.0, 0.0, 1.0, 1.0], [1.0, 0.0, 0.0, 2.0], [0.0, 1.0, 0.0, 3.0], [0, 0, 0, 1]]
    return {"camera_angle_x": 2 * math.atan(0.5), **top,
            "frames": [{"file_path": "./img/r_0", "transform_matrix": m}]}


def test_transforms_by_hand(tmp_path):
    (tmp_path / "img").mkdir()
    rgba = np.zeros((10, 20, 4), np.uint8)
    rgba[..., 1], rgba[..., 3] = 200, 255
    iio.imwrite(tmp_path / "img" / "r_0.png", rgba)
    path = _dump(tmp_path / "transforms.json", _hand_transforms())  # no w, h: from the image
    cams, names = views.read_transforms_json(path)
    assert names == ["./img/r_0"] and cams.image_size == (10, 20)
    np.testing.assert_allclose(cams.eye[0], [1, 2, 3], atol=1e-6)
    np.testing.assert_allclose(cams.forward[0], [-1, 0, 0], atol=1e-6)
    np.testing.assert_allclose(cams.right[0], [0, 1, 0], atol=1e-6)
    np.testing.assert_allclose(cams.up[0], [0, 0, 1], atol=1e-6)
    np.testing.assert_allclose(cams.pixel_size[0], 2 * 0.5 / 20, rtol=1e-6)  # 2 tan(ax/2) / W
    v = views.load_views(path)
    assert v.paths == (os.fspath(tmp_path / "img" / "r_0.png"),) and v.has_alpha
    # consistent full intrinsics are accepted
    full = _hand_transforms(w=20, h=10, fl_x=20.0, fl_y=20.0, cx=10.0, cy=5.0,
                            camera_angle_y=2 * math.atan(0.25), k1=0.0)
    cams2, _ = views.read_transforms_json(_dump(tmp_path / "full.json", full))
    _assert_same_cameras(cams, cams2)


@pytest.mark.parametrize("top, match", [
    ({"w": 20, "h": 10, "fl_x": 20.0, "fl_y": 22.0}, "fl_x 20.0 != fl_y 22.0"),
    ({"w": 20, "h": 10, "cx": 10.5}, "principal point cx=10.5 is off the image centre"),
    ({"w": 20, "h": 10, "cy": 4.0}, "principal point cy=4.0"),
    ({"w": 20, "h": 10, "k1": 0.01}, "lens distortion k1"),
    ({"w": 20, "h": 10, "camera_angle_y": 1.0}, "camera_angle_y implies pixel size"),
    ({"w": 20, "h": 10, "camera_model": "OPENCV_FISHEYE"}, "pinholes"),
])
def test_transforms_intrinsics_errors(tmp_path, top, match):
    with pytest.raises(ValueError, match=match):
        views.read_transforms_json(_dump(tmp_path / "t.json", _hand_transforms(**top)))


def test_transforms_file_errors(tmp_path):
    bad = _hand_transforms(w=20, h=10)
    bad["frames"][0]["transform_matrix"][0][0] = 2.0  # not a rotation
    with pytest.raises(ValueError, match="not a rotation"):
        views.read_transforms_json(_dump(tmp_path / "r.json", bad))
    nofov = _hand_transforms(w=20, h=10)
    del nofov["camera_angle_x"]
    with pytest.raises(ValueError, match="no field of view"):
        views.read_transforms_json(_dump(tmp_path / "f.json", nofov))
    with pytest.raises(ValueError, match="no image size .* pass image_size"):
        views.read_transforms_json(_dump(tmp_path / "s.json", _hand_transforms()))
    cams, _ = views.read_transforms_json(tmp_path / "s.json", image_size=(10, 20))
    assert cams.image_size == (10, 20)


# --------------------------------------------------------------------------------------------
# images


@pytest.mark.parametrize("channels", [1, 2, 3, 4])
@pytest.mark.parametrize("bits", [8, 16])
def test_png_decoding(tmp_path, channels, bits):
    rng = np.random.default_rng(channels + bits)
    top = 255 if bits == 8 else 65535
    a = rng.integers(0, top + 1, size=(7, 9, channels))
    a[0, 0] = 0
    a[0, 1] = top
    path = tmp_path / "x.png"
    if bits == 8:
        a = a.astype(np.uint8)
        iio.imwrite(path, a[..., 0] if channels == 1 else a)
    else:
        a = a.astype(np.uint16)
        _png16(path, a)
    v = a.astype(np.float64) / top
    colour = np.repeat(v[..., :1], 3, -1) if channels in (1, 2) else v[..., :3]
    alpha = v[..., -1:] if channels in (2, 4) else np.ones_like(v[..., :1])
    for encoding, lin in (("srgb", _srgb_to_linear(colour)), ("linear", colour)):
        out, has_alpha = views.read_images([path], encoding=encoding)
        assert out.shape == (1, 7, 9, 4) and out.dtype == np.float32
        assert has_alpha.tolist() == [channels in (2, 4)]
        np.testing.assert_allclose(out[0, ..., 3:], alpha, atol=1e-7)
        np.testing.assert_allclose(out[0, ..., :3], lin * alpha, atol=2e-7)  # premultiplied


def test_png16_grey_matches_pillow(tmp_path):
    # Pillow reads 16-bit greyscale exactly: the own decoder must agree
    a = np.random.default_rng(3).integers(0, 65536, size=(6, 11, 1)).astype(np.uint16)
    _png16(tmp_path / "g.png", a)
    np.testing.assert_array_equal(iio.imread(tmp_path / "g.png"), a[..., 0])


def test_palette_png_with_transparency_has_alpha(tmp_path):
    # a palette PNG whose alphas live in a tRNS chunk (as Pillow, GIMP and pngquant write them)
    from PIL import Image

    palette = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 255]], np.uint8)
    alphas = np.array([0, 64, 255, 128], np.uint8)
    index = np.random.default_rng(5).integers(0, 4, size=(5, 6)).astype(np.uint8)
    img = Image.fromarray(index, mode="P")
    img.putpalette(palette.ravel().tolist())
    img.save(tmp_path / "p.png", transparency=alphas.tobytes())
    assert _png_chunk_types(tmp_path / "p.png")[:3] == [b"IHDR", b"PLTE", b"tRNS"]
    out, has_alpha = views.read_images([tmp_path / "p.png"], encoding="linear")
    assert has_alpha.tolist() == [True]
    a = alphas[index][..., None] / 255.0
    np.testing.assert_allclose(out[0, ..., 3:], a, atol=1e-7)
    np.testing.assert_allclose(out[0, ..., :3], palette[index] / 255.0 * a, atol=2e-7)
    cams = {"cameras": [_vtk_entry("p.png", size=(6, 5))]}
    v = views.load_views(_dump(tmp_path / "c.json", cams))
    assert v.has_alpha and v.loss == "l2"


def test_colour_key_pngs_have_alpha(tmp_path):
    from PIL import Image

    rgb = np.random.default_rng(6).integers(0, 3, size=(4, 5, 3)).astype(np.uint8) * 100
    rgb[0, 0] = (100, 0, 200)
    Image.fromarray(rgb).save(tmp_path / "k8.png", transparency=(100, 0, 200))
    keyed = np.all(rgb == (100, 0, 200), axis=-1)[..., None]
    out, has_alpha = views.read_images([tmp_path / "k8.png"], encoding="linear")
    assert has_alpha.tolist() == [True]
    np.testing.assert_array_equal(out[0, ..., 3:], np.where(keyed, 0.0, 1.0))
    np.testing.assert_allclose(out[0, ..., :3], np.where(keyed, 0.0, rgb / 255.0), atol=2e-7)
    # 16-bit grey with a grey colour key (own decoder)
    g = np.random.default_rng(7).integers(0, 3, size=(4, 5, 1)).astype(np.uint16) * 30000
    _png16(tmp_path / "k16.png", g, trns=struct.pack(">H", 30000))
    out, has_alpha = views.read_images([tmp_path / "k16.png"], encoding="linear")
    assert has_alpha.tolist() == [True]
    np.testing.assert_array_equal(out[0, ..., 3:], np.where(g == 30000, 0.0, 1.0))


def _png_chunk_types(path):
    raw, pos, kinds = path.read_bytes(), 8, []
    while pos + 8 <= len(raw):
        n, kind = struct.unpack(">I4s", raw[pos:pos + 8])
        kinds.append(kind)
        pos += 12 + n
    return kinds


def test_srgb_decode_inverts_write_png(tmp_path):
    lin = np.linspace(0, 1, 4 * 5 * 3).reshape(4, 5, 3)
    write_png(tmp_path / "w.png", np.concatenate([lin, np.ones((4, 5, 1))], -1))
    out, has_alpha = views.read_images([tmp_path / "w.png"])
    assert not has_alpha[0]
    np.testing.assert_allclose(out[0, ..., :3], lin, atol=0.5 / 255 * 13)  # 8-bit quantisation
    np.testing.assert_allclose(views.srgb_decode(jaxvr.io.srgb_encode(lin)), lin, atol=1e-12)


def test_exr_images(tmp_path):
    rgba = np.random.default_rng(0).random((5, 6, 4)).astype(np.float32)
    write_exr(tmp_path / "a.exr", rgba)
    _write_rgb_exr(tmp_path / "b.exr", rgba[..., :3])
    out, has_alpha = views.read_images([tmp_path / "a.exr", tmp_path / "b.exr"],
                                       encoding="srgb")  # EXR is linear whatever encoding says
    assert has_alpha.tolist() == [True, False]
    np.testing.assert_array_equal(out[0], rgba)
    np.testing.assert_array_equal(out[1, ..., :3], rgba[..., :3])
    np.testing.assert_array_equal(out[1, ..., 3], 1.0)


def test_read_images_errors(tmp_path):
    iio.imwrite(tmp_path / "a.png", np.zeros((4, 5, 3), np.uint8))
    iio.imwrite(tmp_path / "b.png", np.zeros((4, 6, 3), np.uint8))
    (tmp_path / "c.jpg").write_bytes(b"x")
    (tmp_path / "d.png").write_bytes(b"not a png at all, no")
    with pytest.raises(ValueError, match="different sizes: .*b.png is 6x4"):
        views.read_images([tmp_path / "a.png", tmp_path / "b.png"])
    with pytest.raises(ValueError, match="unsupported image type '.jpg'"):
        views.read_images([tmp_path / "c.jpg"])
    with pytest.raises(ValueError, match="d.png is not a readable PNG"):
        views.read_images([tmp_path / "d.png"])
    with pytest.raises(ValueError, match=r"encoding must be one of \('srgb', 'linear'\)"):
        views.read_images([tmp_path / "a.png"], encoding="gamma")
    with pytest.raises(FileNotFoundError):
        views.read_images([tmp_path / "nope.png"])
    assert views.ENCODINGS == ("srgb", "linear")


# --------------------------------------------------------------------------------------------
# load_views


def _rgb_views(tmp_path, n=2, size=(10, 8), colour=(40, 90, 200)):
    """n RGB PNGs (no alpha) on a plain background with a square in the middle."""
    w, h = size
    entries = []
    for i in range(n):
        img = np.empty((h, w, 3), np.uint8)
        img[:] = colour
        img[3:5, 4:6] = (255, 255, 255)
        iio.imwrite(tmp_path / f"v{i}.png", img)
        entries.append(_vtk_entry(f"v{i}.png", size=size,
                                  position=[0.0, -3.0 - i, 0.0]))
    return _dump(tmp_path / "cams.json", {"cameras": entries})


def test_load_views_rgb_border_background(tmp_path):
    path = _rgb_views(tmp_path)
    v = views.load_views(path)
    assert v.n_views == 2 and not v.has_alpha and v.loss == "l2_over"
    assert v.targets.shape == (2, 8, 10, 4) and v.targets.dtype == jnp.float32
    expect = _srgb_to_linear(np.array([40, 90, 200]) / 255)
    np.testing.assert_allclose(np.asarray(v.background), expect, rtol=1e-6)
    kw = v.fit_kwargs()
    assert kw["loss"] == "l2_over" and kw["targets"] is v.targets
    np.testing.assert_allclose(kw["background"], expect, rtol=1e-6)
    given = views.load_views(path, background=(0.5, 0.5, 0.5))
    np.testing.assert_allclose(np.asarray(given.background), _srgb_to_linear(0.5) * np.ones(3),
                               rtol=1e-6)
    lin = views.load_views(path, background=(0.5, 0.5, 0.5), encoding="linear")
    np.testing.assert_allclose(np.asarray(lin.background), 0.5, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(lin.targets[0, 0, 0, :3]), np.array([40, 90, 200]) / 255,
                               rtol=1e-6)
    with pytest.raises(ValueError, match="background must be"):
        views.load_views(path, background=(2.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="background must be"):
        views.load_views(path, background="corners")


def test_load_views_image_sources(tmp_path):
    path = _rgb_views(tmp_path)
    other = tmp_path / "elsewhere"
    other.mkdir()
    for i in range(2):
        os.replace(tmp_path / f"v{i}.png", other / f"v{i}.png")
    v = views.load_views(path, other)  # a directory for the names
    assert v.paths == tuple(os.fspath(other / f"v{i}.png") for i in range(2))
    v = views.load_views(path, [other / "v1.png", other / "v0.png"])  # explicit paths
    assert v.paths[0].endswith("v1.png")
    data = json.loads(path.read_text())
    for e in data["cameras"]:
        del e["image"]
    v = views.load_views(_dump(other / "anon.json", data))  # no names: the directory's images
    assert [os.path.basename(p) for p in v.paths] == ["v0.png", "v1.png"]


def test_load_views_errors(tmp_path):
    path = _rgb_views(tmp_path)
    with pytest.raises(ValueError, match="2 camera entries but 1 images"):
        views.load_views(path, [tmp_path / "v0.png"])
    data = json.loads(path.read_text())
    for e in data["cameras"]:
        del e["image"]
    iio.imwrite(tmp_path / "extra.png", np.zeros((8, 10, 3), np.uint8))
    with pytest.raises(ValueError, match="2 camera entries without image names.* 3 images"):
        views.load_views(_dump(tmp_path / "anon.json", data))
    data["cameras"][0]["image"] = "v0.png"
    with pytest.raises(ValueError, match="entry 1 has no image name"):
        views.load_views(_dump(tmp_path / "half.json", data))
    os.replace(tmp_path / "v1.png", tmp_path / "moved.png")
    with pytest.raises(ValueError, match="cams.json entry 1: image 'v1.png' not found"):
        views.load_views(path)
    iio.imwrite(tmp_path / "v1.png", np.zeros((8, 12, 3), np.uint8))
    with pytest.raises(ValueError, match="images of different sizes: .*v1.png is 12x8"):
        views.load_views(path)
    data = json.loads(path.read_text())
    for e in data["cameras"]:
        e["image_size"] = [12, 8]
    iio.imwrite(tmp_path / "v0.png", np.zeros((8, 10, 3), np.uint8))
    iio.imwrite(tmp_path / "v1.png", np.zeros((8, 10, 3), np.uint8))
    with pytest.raises(ValueError, match="v0.png is 10x8 .W x H. but .*sized.json entry 0 says "
                                         "12x8"):
        views.load_views(_dump(tmp_path / "sized.json", data))
    with pytest.raises(ValueError, match="is not a directory"):
        views.load_views(path, tmp_path / "v0.png")
    with pytest.raises(ValueError, match="encoding must be one of"):
        views.load_views(path, encoding="sRGB")


def test_load_views_volume_visibility(tmp_path):
    path = _rgb_views(tmp_path)  # cameras at y = -3, -4 looking at the origin along +y
    inside = jaxvr.Volume(np.zeros((4, 4, 4), np.float32), spacing=(0.1, 0.1, 0.1),
                          origin=(-0.15, -0.15, -0.15))
    views.load_views(path, volume=inside)
    far = jaxvr.Volume(np.zeros((4, 4, 4), np.float32), spacing=(0.1, 0.1, 0.1),
                       origin=(5.0, 0.0, 0.0))  # far to the side of every view
    with pytest.raises(ValueError, match="camera of image .*v0.png .*entry 0. sees none"):
        views.load_views(path, volume=far)
    behind = jaxvr.Volume(np.zeros((4, 4, 4), np.float32), spacing=(0.1, 0.1, 0.1),
                          origin=(-0.15, -9.0, -0.15))  # behind both perspective cameras
    with pytest.raises(ValueError, match="sees none of the volume"):
        views.load_views(path, volume=behind)
    # a tiny volume far away, between the sampled rays, is still seen (its centre projects in)
    tiny = jaxvr.Volume(np.zeros((2, 2, 2), np.float32), spacing=(1e-4, 1e-4, 1e-4),
                        origin=(0.031, 40.0, 0.017))
    views.load_views(path, volume=tiny)
    # orthographic: a box behind the eye is still on the line of each ray (jaxvr renders it)
    data = json.loads(path.read_text())
    for e in data["cameras"]:
        e.update(parallel_projection=True, parallel_scale=0.5)
    views.load_views(_dump(tmp_path / "par.json", data), volume=behind)
    with pytest.raises(ValueError, match="sees none"):
        views.load_views(tmp_path / "par.json", volume=far)
