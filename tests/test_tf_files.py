"""TF files (jaxvr/tf/_files.py): bit-exact save/load, ParaView presets, VTK's 2-D TF image.

The tau <-> opacity mapping is checked through VTK itself: the exported preset is applied the
way ParaView applies one (AddPoint per node), its values are read back with GetValue, and a
homogeneous slab is rendered with vtkGPUVolumeRayCastMapper (offscreen) to compare VTK's alpha
with `1 - exp(-tau L)`. The VTK tests skip where vtk or offscreen OpenGL is missing.
"""

import importlib.util
import json
import os

import jax.numpy as jnp
import numpy as np
import pytest

from jaxvr.tf import (
    GaussianMixture,
    Grid,
    PiecewiseLinear,
    Surfaceness,
    TFTable,
    export_paraview,
    export_vtk_tf2d,
    import_paraview,
    load_tf,
    save_tf,
    to_vtk_volume_property,
    vtk_tf2d_image,
)

from .helpers import vtk_offscreen_unavailable

HAS_VTK = importlib.util.find_spec("vtk") is not None
needs_vtk = pytest.mark.skipif(not HAS_VTK, reason="needs vtk (pip install -e '.[peers]')")
_WHY = vtk_offscreen_unavailable()
needs_gl = pytest.mark.skipif(_WHY is not None, reason=f"VTK cannot render offscreen: {_WHY}")


def _random(rng, shape, dtype):
    """Random values spanning many magnitudes, with denormals, zeros and large values."""
    x = rng.standard_normal(shape) * np.exp(rng.uniform(-30, 30, shape))
    flat = x.reshape(-1)
    tiny = np.finfo(dtype).smallest_subnormal
    extras = [0.0, -0.0, tiny, -3 * tiny, np.finfo(dtype).max / 3, 1 / 3, 0.1]
    flat[: min(len(extras), flat.size)] = extras[: flat.size]
    return x.astype(dtype)


def _same(a, b):
    a, b = np.asarray(a), np.asarray(b)
    assert a.dtype == b.dtype and a.shape == b.shape
    assert a.tobytes() == b.tobytes()  # bit for bit (signed zeros and denormals included)


def _leaves_same(tf, back):
    assert type(back) is type(tf)
    for name in ("raw_tau", "raw_color", "means", "raw_scale_tril", "raw_amplitude",
                 "raw_positions", "raw_chi", "tau", "tau_c"):
        if hasattr(tf, name):
            _same(getattr(tf, name), getattr(back, name))
    for name in ("domain", "parameterization", "resolution", "g0"):
        if hasattr(tf, name):
            assert getattr(back, name) == getattr(tf, name)


# --------------------------------------------------------------------------------------------
# save / load


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("ndim", [1, 2, 3])
@pytest.mark.parametrize("parameterization", ["softplus", "bounded"])
def test_grid_round_trip_bit_exact(tmp_path, dtype, ndim, parameterization):
    rng = np.random.default_rng(ndim)
    shape = (5, 3, 2)[:ndim]
    raw_tau = _random(rng, shape, dtype)
    raw_color = _random(rng, (*shape, 3), dtype)
    if parameterization == "bounded":
        raw_tau, raw_color = np.abs(raw_tau), np.clip(np.abs(raw_color), 0, 1)
    dom = [(-1.5, 2.0), (0.0, 1e-3), (1e5, 1e5 + 7)][:ndim]
    tf = Grid(jnp.asarray(raw_tau), jnp.asarray(raw_color), tuple(dom),
              parameterization=parameterization)
    path = tmp_path / "g.json"
    assert save_tf(tf, path) == path
    back = load_tf(path)
    _leaves_same(tf, back)
    doc = json.loads(path.read_text())
    assert doc["field_names"] == [f"field{f}" for f in range(ndim)]
    assert doc["dtype"] == np.dtype(dtype).name and doc["kind"] == "Grid"


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_table_mixture_piecewise_surfaceness_round_trip(tmp_path, dtype):
    rng = np.random.default_rng(7)
    table = TFTable(jnp.asarray(np.abs(_random(rng, (4, 3), dtype))),
                    jnp.asarray(_random(rng, (4, 3, 3), dtype)), ((0.0, 1.0), (-2.0, 2.0)))
    gm = GaussianMixture([[0.3, 0.1], [0.7, -0.4]], [[[0.01, 0.002], [0.002, 0.03]],
                                                      [[0.02, 0.0], [0.0, 0.01]]],
                         [3.0, 1e-3], [[0.1, 0.2, 0.3], [0.9, 0.5, 0.0]],
                         domain=[(0.0, 1.0), (-1.0, 1.0)], resolution=(6, 5), dtype=dtype)
    gm_b = GaussianMixture([[0.3]], [[0.1]], [2.0], [[0.5, 0.5, 0.5]], domain=[(0.0, 1.0)],
                           resolution=(9,), parameterization="bounded", dtype=dtype)
    pw = PiecewiseLinear([0.1, 0.5, 0.9], [0.0, 2.0, 1.0], [[0, 0, 0], [1, 0.5, 0], [1, 1, 1]],
                         domain=[(0.0, 1.0)], resolution=17, dtype=dtype)
    pw_b = PiecewiseLinear([0.1, 0.9], [1.0, 2.0], [[0, 0, 0], [1, 1, 1]], domain=[(0.0, 1.0)],
                           resolution=8, parameterization="bounded", dtype=dtype)
    sf = Surfaceness(np.linspace(0, 1, 12).reshape(2, 6), domain=[(0, 1), (-1, 1)],
                     g0=(1.0, 0.25), parameterization="softplus", dtype=dtype)
    for k, tf in enumerate((table, gm, gm_b, pw, pw_b, sf)):
        path = tmp_path / f"tf{k}.json"
        save_tf(tf, path, field_names=[f"f{i}" for i in range(tf.ndim)])
        _leaves_same(tf, load_tf(path))  # same raw arrays and statics: the same table


def test_save_is_atomic_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "t.json"
    tf = Grid.constant((3,), domain=[(0, 1)])
    save_tf(tf, path)
    first = path.read_text()
    with pytest.raises(ValueError, match="field_names"):
        save_tf(tf, path, field_names=["a", "b"])  # fails before writing
    assert path.read_text() == first
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.json"]


def test_bad_tf_files(tmp_path):
    good = tmp_path / "good.json"
    save_tf(Grid.constant((3, 2), domain=[(0, 1), (0, 2)]), good)
    doc = json.loads(good.read_text())

    def bad(mutate, match, text=None):
        p = tmp_path / "bad.json"
        if text is None:
            d = json.loads(json.dumps(doc))
            mutate(d)
            text = json.dumps(d)
        p.write_text(text)
        with pytest.raises(ValueError, match=match) as info:
            load_tf(p)
        assert str(p) in str(info.value)

    bad(None, "not a JSON file", text="{not json")
    bad(None, "non-finite", text=good.read_text().replace("\"version\": 1", "\"version\": NaN"))
    bad(lambda d: d.update(format="other"), "not a jaxvr TF file")
    bad(lambda d: d.update(version=99), "newer")
    bad(lambda d: d.update(kind="Spline"), "kind must be one of")
    bad(lambda d: d.update(domain=[[0, 1]]), "domain")
    bad(lambda d: d["arrays"].pop("raw_color"), "missing")
    bad(lambda d: d["arrays"]["raw_tau"].update(shape=[4, 2]), "needs 8 numbers")
    bad(lambda d: d["arrays"]["raw_tau"].update(dtype="int32"), "dtype")
    bad(lambda d: d["arrays"]["raw_tau"]["data"].__setitem__(0, 0.1), "not exactly a float32")
    bad(lambda d: d["arrays"]["raw_tau"]["data"].__setitem__(0, "x"), "list of numbers")
    bad(lambda d: d.update(parameterization="relu"), "parameterization")
    with pytest.raises(ValueError, match="non-finite"):
        save_tf(Grid(jnp.full((2,), jnp.inf), jnp.zeros((2, 3)), ((0.0, 1.0),),
                     parameterization="bounded"), tmp_path / "inf.json")


# --------------------------------------------------------------------------------------------
# ParaView presets


def _tf1d(dtype=jnp.float64):
    tau = jnp.asarray([1.0, 3.0, 6.0, 2.0, 0.0], dtype)
    col = jnp.asarray([[0.9, 0.2, 0.1], [0.2, 0.8, 0.3], [0.1, 0.3, 0.9], [0.7, 0.7, 0.2],
                       [0.5, 0.5, 0.5]], dtype)
    return Grid.from_table(tau, col, domain=[(0.0, 1.25)], parameterization="bounded")


def test_export_paraview_format_and_exact_import(tmp_path):
    tf, u = _tf1d(), 0.1
    path = export_paraview(tf, tmp_path / "p.json", unit_distance=u, name="fit")
    doc = json.loads(path.read_text())
    assert isinstance(doc, list) and len(doc) == 1
    p = doc[0]
    assert p["Name"] == "fit" and p["ColorSpace"] == "RGB" and p["Creator"] == "jaxvr"
    pts, rgb = np.reshape(p["Points"], (-1, 4)), np.reshape(p["RGBPoints"], (-1, 4))
    assert pts.shape == (10, 4) and np.array_equal(pts[:, 0], rgb[:, 0])
    assert np.all(np.diff(pts[:, 0]) > 0) and pts[0, 0] == 0.0 and pts[-1, 0] == 1.25
    assert np.all(pts[:, 2] == 0.5) and np.all(pts[:, 3] == 0.0)
    tau = np.asarray(tf.table().tau)
    np.testing.assert_allclose(pts[::2, 1], 1 - np.exp(-tau * u), rtol=1e-15)
    assert p["jaxvr"]["unit_distance"] == u
    # exact: the same grid comes back bit for bit (tau) through the embedded data
    back = import_paraview(path, unit_distance=u, resolution=5, parameterization="bounded",
                           dtype=jnp.float64)
    _same(back.table().tau, tf.table().tau)
    np.testing.assert_allclose(back.table().tau_c, tf.table().tau_c, rtol=1e-15)
    _leaves_same(tf, load_tf(path))
    # resampled through the points at another resolution: the bins' values, by the mapping
    fine = import_paraview(path, unit_distance=u, resolution=20, parameterization="bounded",
                           dtype=jnp.float64)
    np.testing.assert_allclose(fine.table().tau, np.repeat(tau, 4), rtol=1e-12, atol=1e-12)
    # another unit distance reads the same opacities as a different extinction
    half = import_paraview(path, unit_distance=2 * u, resolution=5, dtype=jnp.float64,
                           parameterization="bounded")
    np.testing.assert_allclose(half.table().tau, tau / 2, rtol=1e-12, atol=1e-12)


def test_import_handwritten_paraview_preset(tmp_path):
    # as ParaView's File > Export Presets writes one (styled JSON, a list of one object)
    text = """[
    {
        "ColorSpace" : "RGB",
        "Creator" : "Kitware",
        "Name" : "hand",
        "NanColor" : [ 1, 1, 0 ],
        "Points" : [ 0, 0, 0.5, 0, 10, 0.5, 0.5, 0, 20, 0.5, 0.5, 0 ],
        "RGBPoints" : [ 0, 0, 0, 1, 20, 1, 0, 0 ]
    }
]"""
    path = tmp_path / "hand.json"
    path.write_text(text)
    g = import_paraview(path, unit_distance=2.0, resolution=4, parameterization="bounded",
                        dtype=jnp.float64)
    assert g.domain == ((0.0, 20.0),) and g.shape == (4,)
    x = np.asarray([2.5, 7.5, 12.5, 17.5])
    a = np.minimum(x / 10, 1.0) * 0.5
    np.testing.assert_allclose(g.table().tau, -np.log1p(-a) / 2.0, rtol=1e-12)
    c = np.asarray(g.raw_color)
    np.testing.assert_allclose(c[:, 0], x / 20, rtol=1e-12)
    np.testing.assert_allclose(c[:, 2], 1 - x / 20, rtol=1e-12)
    # RGBPoints only: a constant opacity; another domain; softplus by default
    rgb_only = tmp_path / "rgb.json"
    rgb_only.write_text(json.dumps([{"Name": "c", "RGBPoints": [0, 1, 1, 1, 1, 0, 0, 0]}]))
    with pytest.raises(ValueError, match="opacity="):
        import_paraview(rgb_only, unit_distance=1.0)
    g2 = import_paraview(rgb_only, unit_distance=0.5, opacity=0.25, resolution=8,
                         domain=[(-1.0, 2.0)])
    assert g2.parameterization == "softplus" and g2.raw_tau.dtype == jnp.float32
    np.testing.assert_allclose(g2.table().tau, -np.log(0.75) / 0.5, rtol=1e-5)


def test_paraview_bad_input(tmp_path):
    tf2 = Grid.constant((3, 3), domain=[(0, 1), (0, 1)])
    with pytest.raises(ValueError, match="use export_vtk_tf2d"):
        export_paraview(tf2, tmp_path / "x.json", unit_distance=1.0)
    with pytest.raises(ValueError, match="VTK has no 3-D"):
        export_paraview(Grid.constant((2, 2, 2), domain=[(0, 1)] * 3), tmp_path / "x.json",
                        unit_distance=1.0)
    for u in (0.0, -1.0, float("nan"), float("inf"), "a"):
        with pytest.raises(ValueError, match="unit_distance"):
            export_paraview(_tf1d(), tmp_path / "x.json", unit_distance=u)
    assert not (tmp_path / "x.json").exists()
    cases = {"{": "not a JSON file", "[1, 2]": "list of objects",
             '{"a": 1}': "not a ParaView preset",
             '[{"RGBPoints": [0, 1, 1]}]': "4 per node",
             '[{"RGBPoints": [0, 1, 1, 1], "Points": [0, 1, 0.5, 0]}]': "span no range",
             '[{"RGBPoints": [0, 1, 1, 1, 1, 0, 0, 0], "Points": [0, 2, 0.5, 0, 1, 1, 0.5, 0]}]':
             r"\[0, 1\]"}
    for k, (text, match) in enumerate(cases.items()):
        p = tmp_path / f"bad{k}.json"
        p.write_text(text)
        with pytest.raises(ValueError, match=match):
            import_paraview(p, unit_distance=1.0)
    with pytest.raises(ValueError, match="unit_distance"):
        import_paraview(p, unit_distance=0)


# --------------------------------------------------------------------------------------------
# through VTK


def _preset_to_vtk(path):
    """A vtkVolumeProperty set up from a preset file the way ParaView applies one."""
    from vtkmodules.vtkCommonDataModel import vtkPiecewiseFunction
    from vtkmodules.vtkRenderingCore import vtkColorTransferFunction, vtkVolumeProperty

    p = json.loads(path.read_text())[0]
    otf, ctf = vtkPiecewiseFunction(), vtkColorTransferFunction()
    for x, y, mid, sharp in np.reshape(p["Points"], (-1, 4)):
        otf.AddPoint(x, y, mid, sharp)
    for x, r, g, b in np.reshape(p["RGBPoints"], (-1, 4)):
        ctf.AddRGBPoint(x, r, g, b)
    prop = vtkVolumeProperty()
    prop.SetScalarOpacity(otf)
    prop.SetColor(ctf)
    prop.SetScalarOpacityUnitDistance(p["jaxvr"]["unit_distance"])
    return prop, otf, ctf


@needs_vtk
def test_vtk_piecewise_functions_give_the_mapping(tmp_path):
    tf, u = _tf1d(), 0.1
    path = export_paraview(tf, tmp_path / "p.json", unit_distance=u)
    _, otf, ctf = _preset_to_vtk(path)
    table = tf.table()
    tau = np.asarray(table.tau)
    centres = (np.arange(5) + 0.5) * 0.25
    a = np.asarray([otf.GetValue(x) for x in centres])
    np.testing.assert_allclose(a, 1 - np.exp(-tau * u), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(-np.log1p(-a) / u, tau, rtol=1e-9, atol=1e-12)
    c = np.asarray([ctf.GetColor(x) for x in centres])
    want = np.asarray(table.tau_c)[:4] / tau[:4, None]
    np.testing.assert_allclose(c[:4], want, rtol=1e-12)
    assert np.all(c[4] == 0)  # tau = 0: colour 0


def _render_slab(prop, fields, *, sample_distance, y_axis=False):
    """Render a volume on the unit square in x, y, thickness L in z, straight down z
    (orthographic) into 16 x 16 pixels; `fields` maps (x, y) to the point scalars. Returns the
    premultiplied RGBA (16, 16, 4) with row 0 at y = 0."""
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkOSOpenGLRenderWindow")
    import vtkmodules.vtkRenderingOpenGL2  # noqa: F401
    import vtkmodules.vtkRenderingVolumeOpenGL2  # noqa: F401
    from vtkmodules.util import numpy_support
    from vtkmodules.vtkCommonCore import vtkFloatArray
    from vtkmodules.vtkCommonDataModel import vtkImageData
    from vtkmodules.vtkRenderingCore import vtkRenderer, vtkRenderWindow, vtkVolume
    from vtkmodules.vtkRenderingVolume import vtkGPUVolumeRayCastMapper

    n, nz = 33, 5
    img = vtkImageData()
    img.SetDimensions(n, n, nz)
    img.SetSpacing(1.0 / (n - 1), 1.0 / (n - 1), SLAB / (nz - 1))
    zz, yy, xx = np.meshgrid(np.arange(nz), np.linspace(0, 1, n), np.linspace(0, 1, n),
                             indexing="ij")
    for k, f in enumerate(fields(xx, yy)):
        arr = numpy_support.numpy_to_vtk(np.ascontiguousarray(f.ravel(), np.float32), deep=True)
        arr.SetName(f"field{k}")
        (img.GetPointData().SetScalars if k == 0 else img.GetPointData().AddArray)(arr)
    prop.ShadeOff()
    prop.SetInterpolationTypeToLinear()
    mapper = vtkGPUVolumeRayCastMapper()
    mapper.SetInputData(img)
    mapper.AutoAdjustSampleDistancesOff()
    mapper.SetSampleDistance(sample_distance)
    mapper.SetImageSampleDistance(1.0)
    mapper.UseJitteringOff()
    mapper.LockSampleDistanceToInputSpacingOff()
    if y_axis:
        mapper.SetTransfer2DYAxisArray("field1")
    vol = vtkVolume()
    vol.SetMapper(mapper)
    vol.SetProperty(prop)
    ren = vtkRenderer()
    ren.SetBackground(0.0, 0.0, 0.0)
    ren.SetBackgroundAlpha(0.0)
    ren.AddVolume(vol)
    rw = vtkRenderWindow()
    rw.SetOffScreenRendering(1)
    rw.SetAlphaBitPlanes(1)
    rw.SetMultiSamples(0)
    rw.AddRenderer(ren)
    rw.SetSize(16, 16)
    cam = ren.GetActiveCamera()
    cam.ParallelProjectionOn()
    cam.SetParallelScale(0.5)
    cam.SetPosition(0.5, 0.5, 5.0)
    cam.SetFocalPoint(0.5, 0.5, 0.0)
    cam.SetViewUp(0.0, 1.0, 0.0)
    cam.SetClippingRange(1.0, 10.0)
    rw.Render()
    out = vtkFloatArray()
    rw.GetRGBAPixelData(0, 0, 15, 15, 0, out)
    rgba = numpy_support.vtk_to_numpy(out).reshape(16, 16, 4).astype(np.float64)
    rw.Finalize()
    return rgba


SLAB = 0.5  # the slab's thickness L (world units)
INNER = np.asarray([1, 2, 5, 6, 9, 10, 13, 14])  # pixel columns well inside 4-pixel bins
ROWS = slice(2, 14)


@needs_gl
@pytest.mark.parametrize("source", ["preset", "to_vtk_volume_property"])
def test_vtk_renders_the_1d_mapping(tmp_path, source):
    from vtkmodules.vtkRenderingCore import vtkVolumeProperty

    # 4 bins over x in [0, 1]; the field is x, constant along each (vertical) ray
    tau = jnp.asarray([1.0, 3.0, 6.0, 2.0], jnp.float64)
    col = jnp.asarray([[0.9, 0.2, 0.1], [0.2, 0.8, 0.3], [0.1, 0.3, 0.9], [0.7, 0.7, 0.2]],
                      jnp.float64)
    tf = Grid.from_table(tau, col, domain=[(0.0, 1.0)], parameterization="bounded")
    u, h = 0.1, SLAB / 256  # the unit distance differs from the sample distance: VTK corrects
    if source == "preset":
        prop, *_ = _preset_to_vtk(export_paraview(tf, tmp_path / "p.json", unit_distance=u))
    else:
        prop = to_vtk_volume_property(tf, vtkVolumeProperty(), unit_distance=u)
    rgba = _render_slab(prop, lambda x, y: [x], sample_distance=h)
    bins = INNER // 4
    want_a = 1 - np.exp(-np.asarray(tau)[bins] * SLAB)
    alpha = rgba[ROWS][:, INNER, 3]
    # 8-bit read-back (1/255) and sampling: measured max error 0.0013 (vtk 9.7.2, Mesa
    # llvmpipe), the same for u = 1, 0.1 and h and for h = L/256 and L/64
    np.testing.assert_allclose(alpha, np.broadcast_to(want_a, alpha.shape), atol=0.008)
    want_rgb = np.asarray(col)[bins] * want_a[:, None]
    np.testing.assert_allclose(rgba[ROWS][:, INNER, :3],
                               np.broadcast_to(want_rgb, (12, 8, 3)), atol=0.008)


@needs_gl
@pytest.mark.parametrize("source", ["vti", "to_vtk_volume_property", "unit_distance != h"])
def test_vtk_renders_the_2d_mapping(tmp_path, source):
    from vtkmodules.vtkIOXML import vtkXMLImageDataReader
    from vtkmodules.vtkRenderingCore import vtkVolumeProperty

    # 4 x 2 bins over (x, y) in [0, 1]^2; field0 = x, field1 = y (the y-axis array)
    tau = jnp.asarray([[1.0, 4.0], [3.0, 0.5], [6.0, 2.0], [2.0, 5.0]], jnp.float64)
    col = jnp.broadcast_to(jnp.asarray([0.3, 0.6, 0.9], jnp.float64), (4, 2, 3))
    tf = Grid.from_table(tau, col, domain=[(0.0, 1.0), (0.0, 1.0)], parameterization="bounded")
    h = SLAB / 256
    ranges = ((0.0, 1.0), (0.0, 1.0))  # the data ranges of field0 and field1
    if source == "vti":
        path = export_vtk_tf2d(tf, tmp_path / "tf.vti", unit_distance=h, ranges=ranges,
                               texels=256)
        reader = vtkXMLImageDataReader()
        reader.SetFileName(str(path))
        reader.Update()
        image = reader.GetOutput()
        fd = image.GetFieldData()
        got = [fd.GetArray("jaxvr_ranges").GetTuple(i) for i in range(2)]
        assert np.array_equal(got, ranges)
        assert fd.GetArray("jaxvr_unit_distance").GetTuple1(0) == h
        prop = vtkVolumeProperty()
        prop.SetTransferFunctionMode(1)
        prop.SetTransferFunction2D(image)
    else:
        u = h if source == "to_vtk_volume_property" else 0.1
        prop = to_vtk_volume_property(tf, vtkVolumeProperty(), unit_distance=u, ranges=ranges,
                                      texels=256)
    rgba = _render_slab(prop, lambda x, y: [x, y], sample_distance=h, y_axis=True)
    i_bin, j_bin = INNER // 4, np.arange(16)[ROWS] // 8
    inner_rows = np.asarray([r for r in range(16)[ROWS] if r % 8 not in (0, 7)])
    want_a = 1 - np.exp(-np.asarray(tau)[i_bin[None, :], (inner_rows // 8)[:, None]] * SLAB)
    alpha = rgba[inner_rows][:, INNER, 3]
    assert j_bin.size == 12
    if source == "unit_distance != h":
        # VTK applies no opacity correction to a 2-D TF image: its alpha is per *sample*
        assert np.abs(alpha - want_a).max() > 0.3
        return
    # measured max error 0.0019 (vtk 9.7.2, Mesa llvmpipe)
    np.testing.assert_allclose(alpha, want_a, atol=0.008)
    np.testing.assert_allclose(rgba[inner_rows][:, INNER, :3],
                               want_a[..., None] * np.asarray([0.3, 0.6, 0.9]), atol=0.008)


def test_tf2d_image_layout_and_bad_input():
    tau = jnp.asarray([[1.0, 0.0, 2.0], [0.5, 3.0, 0.25]], jnp.float64)  # (R_0, R_1) = (2, 3)
    tf = Grid.from_table(tau, jnp.full((2, 3, 3), 0.5, jnp.float64),
                         domain=[(0.0, 2.0), (-1.0, 2.0)], parameterization="bounded")
    rgba, rng = vtk_tf2d_image(tf, unit_distance=0.5, texels=6)
    assert rgba.shape == (6, 6, 4) and rgba.dtype == np.float32 and rng == tf.domain
    # row j is the y axis (field 1), column i the x axis (field 0): texel (j, i) = bin (i//3, j//2)
    want = -np.expm1(-np.asarray(tau) * 0.5)
    np.testing.assert_allclose(rgba[::2, ::3, 3], want.T.astype(np.float32))
    assert np.all(rgba[2:4, :3, :3] == 0)  # the tau = 0 bin (0, 1): colour 0
    # ranges wider than the domain: the outer texels clamp to the boundary bins
    rgba2, _ = vtk_tf2d_image(tf, unit_distance=0.5, ranges=[(-2.0, 4.0), (-1.0, 2.0)],
                              texels=6)
    assert np.all(rgba2[:, :2, 3] == rgba[:, :1, 3])
    with pytest.raises(ValueError, match="2-D TFs"):
        vtk_tf2d_image(_tf1d(), unit_distance=1.0)
    with pytest.raises(ValueError, match="ranges"):
        vtk_tf2d_image(tf, unit_distance=1.0, ranges=[(0.0, 1.0)])
    with pytest.raises(ValueError, match="unit_distance"):
        vtk_tf2d_image(tf, unit_distance=0.0)


def test_missing_vtk_names_the_extra(tmp_path, monkeypatch):
    import sys

    for mod in [m for m in sys.modules if m == "vtkmodules" or m.startswith("vtkmodules.")]:
        monkeypatch.delitem(sys.modules, mod)
    monkeypatch.setitem(sys.modules, "vtkmodules", None)  # `import vtkmodules...` now fails
    tf2 = Grid.constant((3, 3), domain=[(0, 1), (0, 1)])
    with pytest.raises(ImportError, match=r"export_vtk_tf2d.*pip install 'jaxvr\[vtk\]'"):
        export_vtk_tf2d(tf2, tmp_path / "t.vti", unit_distance=1.0, texels=6)
    assert not (tmp_path / "t.vti").exists()
    lab = tmp_path / "lab.json"
    lab.write_text(json.dumps([{"Name": "c", "ColorSpace": "Lab", "RGBPoints":
                                [0, 1, 1, 1, 1, 0, 0, 0], "Points": [0, 0, 0.5, 0, 1, 1, 0.5, 0]}]))
    with pytest.raises(ImportError, match=r"ColorSpace 'Lab'.*pip install 'jaxvr\[vtk\]'"):
        import_paraview(lab, unit_distance=1.0, resolution=4)
