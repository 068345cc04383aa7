"""Image and volume I/O: bit-exact EXR, sRGB PNG, atomic writes, volume readers."""

import gzip
import io as pyio
import os
import plistlib
import tarfile

import imageio.v3 as iio
import numpy as np
import OpenEXR
import pytest
import tifffile
from scipy.io import netcdf_file

from jaxvr import io
from jaxvr._files import atomic_write, file_errors
from jaxvr.volume import Volume

from .helpers import assert_close


def _bits(a):
    return np.ascontiguousarray(a, dtype=np.float32).view(np.uint32)


def _rgba(rng, h=5, w=7):
    return rng.uniform(0.0, 1.0, size=(h, w, 4)).astype(np.float32)


# ------------------------------------------------------------------------------------------
# EXR


def test_exr_round_trip_is_bit_exact(tmp_path):
    rng = np.random.default_rng(0)
    img = rng.standard_normal((9, 13, 4)).astype(np.float32)
    img[0, 0] = [np.inf, -np.inf, -0.0, 1e-42]  # infinities, negative zero, a subnormal
    img[0, 1, 0] = np.float32(np.nan)
    img[1, 1] = [np.finfo(np.float32).max, np.finfo(np.float32).tiny, 1.0, 0.0]
    path = tmp_path / "img.exr"
    io.write_exr(path, img)
    back = io.read_exr(path)
    assert back.dtype == np.float32 and back.shape == img.shape
    np.testing.assert_array_equal(_bits(back), _bits(img))


def test_exr_channels_are_named_rgba(tmp_path):
    img = np.zeros((2, 3, 4), dtype=np.float32)
    img[..., 0], img[..., 1], img[..., 2], img[..., 3] = 0.1, 0.2, 0.3, 0.4
    path = tmp_path / "c.exr"
    io.write_exr(path, img)
    with OpenEXR.File(str(path), separate_channels=True) as f:
        ch = f.channels()
        assert sorted(ch) == ["A", "B", "G", "R"]
        for name, value in zip("RGBA", (0.1, 0.2, 0.3, 0.4), strict=True):
            assert ch[name].pixels.dtype == np.float32
            np.testing.assert_array_equal(ch[name].pixels, np.float32(value))


def test_read_exr_without_alpha_fills_one(tmp_path):
    rgb = {c: np.full((2, 2), v, dtype=np.float32) for c, v in zip("RGB", (1, 2, 3), strict=True)}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    path = str(tmp_path / "rgb.exr")
    with OpenEXR.File(header, rgb) as f:
        f.write(path)
    back = io.read_exr(path)
    np.testing.assert_array_equal(back[0, 0], [1, 2, 3, 1])


def test_exr_write_overwrites_atomically_and_leaves_no_temp(tmp_path):
    rng = np.random.default_rng(1)
    path = tmp_path / "img.exr"
    io.write_exr(path, _rgba(rng))
    second = _rgba(rng)
    io.write_exr(str(path), second)
    np.testing.assert_array_equal(_bits(io.read_exr(path)), _bits(second))
    assert sorted(os.listdir(tmp_path)) == ["img.exr"]


def test_failed_write_keeps_the_old_file_and_leaves_no_temp(tmp_path):
    path = tmp_path / "out.bin"
    path.write_bytes(b"old")

    def failing(tmp):
        with open(tmp, "wb") as f:
            f.write(b"half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        atomic_write(path, failing)
    assert path.read_bytes() == b"old"
    assert sorted(os.listdir(tmp_path)) == ["out.bin"]


def test_file_errors_pass_jaxvr_value_errors_from_any_module_and_wrap_foreign_ones():
    from jaxvr.tf import Grid, vtk_tf2d_image

    @file_errors("thing")
    def ours(path):  # raised in jaxvr/tf/_files.py, a subpackage: passes unchanged
        vtk_tf2d_image(Grid.constant((3,), domain=[(0, 1)]), unit_distance=1.0)

    @file_errors("thing")
    def foreign(path):
        return int("not a number")

    with pytest.raises(ValueError, match="^vtk_tf2d_image takes 2-D TFs"):
        ours("a.bin")
    with pytest.raises(ValueError, match=r"^path: b.bin is not a readable thing \(ValueError"):
        foreign("b.bin")


@pytest.mark.parametrize(
    "bad",
    [np.zeros((4, 4, 3), np.float32), np.zeros((4, 4), np.float32), np.zeros((2, 2, 4), np.uint8)],
)
def test_image_writers_reject_bad_rgba(tmp_path, bad):
    with pytest.raises(ValueError, match="rgba"):
        io.write_exr(tmp_path / "x.exr", bad)
    with pytest.raises(ValueError, match="rgba"):
        io.write_png(tmp_path / "x.png", bad)
    assert os.listdir(tmp_path) == []


# ------------------------------------------------------------------------------------------
# PNG


def _srgb_reference(c):
    """IEC 61966-2-1, written out independently of jaxvr.io."""
    c = min(max(float(c), 0.0), 1.0)
    v = 12.92 * c if c <= 0.0031308 else 1.055 * c ** (1 / 2.4) - 0.055
    return int(np.round(255.0 * v))


def test_png_values_follow_the_srgb_curve(tmp_path):
    levels = np.array([0.0, 0.001, 0.0031308, 0.004, 0.018, 0.2, 0.5, 0.73, 1.0, 1.7, -0.2])
    rgba = np.zeros((1, levels.size, 4), dtype=np.float32)
    rgba[0, :, 0] = levels
    rgba[0, :, 1] = levels[::-1]
    rgba[0, :, 2] = 0.25
    rgba[0, :, 3] = 1.0
    path = tmp_path / "a.png"
    io.write_png(path, rgba)
    got = iio.imread(path)
    assert got.dtype == np.uint8 and got.shape == (1, levels.size, 3)
    expected = np.array(
        [[[_srgb_reference(v) for v in px[:3]] for px in rgba.astype(np.float64)[0]]]
    )
    np.testing.assert_array_equal(got, expected)
    np.testing.assert_array_equal(io.read_png(path), got)


def test_png_composites_premultiplied_rgba_over_background(tmp_path):
    rng = np.random.default_rng(2)
    alpha = rng.uniform(0.0, 1.0, size=(6, 5, 1))
    colour = rng.uniform(0.0, 1.0, size=(6, 5, 3))
    rgba = np.concatenate([alpha * colour, alpha], axis=-1).astype(np.float32)
    bg = (0.2, 0.5, 1.0)
    path = tmp_path / "b.png"
    io.write_png(path, rgba, background=bg)
    got = iio.imread(path).astype(int)
    r = rgba.astype(np.float64)
    expected = np.array(
        [
            [[_srgb_reference(px[c] + (1 - px[3]) * bg[c]) for c in range(3)] for px in row]
            for row in r
        ]
    )
    np.testing.assert_array_equal(got, expected)
    # Fully transparent over the default black background is black.
    io.write_png(path, np.zeros((2, 2, 4), np.float32))
    np.testing.assert_array_equal(iio.imread(path), 0)


def test_png_rejects_non_finite_and_bad_background(tmp_path):
    img = np.zeros((2, 2, 4), np.float32)
    img[0, 0, 1] = np.nan
    with pytest.raises(ValueError, match="rgba.*non-finite"):
        io.write_png(tmp_path / "x.png", img)
    with pytest.raises(ValueError, match="background"):
        io.write_png(tmp_path / "x.png", np.zeros((2, 2, 4), np.float32), background=(1, 1))
    with pytest.raises(ValueError, match="background"):
        io.write_png(tmp_path / "x.png", np.zeros((2, 2, 4), np.float32), background=(2, 0, 0))


# ------------------------------------------------------------------------------------------
# volume readers: round trips


def test_npy_round_trip_keeps_values_and_dtype(tmp_path):
    rng = np.random.default_rng(3)
    a = rng.standard_normal((2, 3, 4, 5)).astype(np.float32)
    np.save(tmp_path / "a.npy", a)
    vol = io.read_npy(tmp_path / "a.npy", spacing=(1, 2, 3), origin=(4, 5, 6))
    assert vol.dtype == np.float32 and vol.n_fields == 2 and vol.shape == (3, 4, 5)
    assert vol.spacing == (1.0, 2.0, 3.0) and vol.origin == (4.0, 5.0, 6.0)
    np.testing.assert_array_equal(np.asarray(vol.fields), a)
    b = rng.integers(-1000, 3000, size=(3, 4, 5)).astype(np.int16)
    np.save(tmp_path / "b.npy", b)
    vb = io.read_npy(tmp_path / "b.npy")
    assert vb.dtype == np.float32
    np.testing.assert_array_equal(np.asarray(vb.fields[0]), b.astype(np.float32))


@pytest.mark.parametrize(("byte_order", "code"), [("little", "<"), ("big", ">")])
@pytest.mark.parametrize("dtype", [np.int16, np.uint8, np.float32, np.float64])
def test_raw_round_trip(tmp_path, byte_order, code, dtype):
    rng = np.random.default_rng(4)
    a = (rng.uniform(0, 200, size=(3, 4, 5))).astype(dtype)
    path = tmp_path / "v.raw"
    path.write_bytes(b"HEADER!!" + a.astype(np.dtype(dtype).newbyteorder(code)).tobytes())
    vol = io.read_raw(
        path, shape=(3, 4, 5), dtype=dtype, byte_order=byte_order, offset=8, spacing=(1, 1, 2)
    )
    want = np.float64 if dtype == np.float64 else np.float32
    assert vol.dtype == want and vol.shape == (3, 4, 5) and vol.spacing == (1.0, 1.0, 2.0)
    np.testing.assert_array_equal(np.asarray(vol.fields[0]), a.astype(want))


def test_raw_size_mismatch_names_both_byte_counts(tmp_path):
    path = tmp_path / "v.raw"
    path.write_bytes(np.zeros(59, np.int16).tobytes())
    with pytest.raises(ValueError, match="118 bytes.*need 120 bytes"):
        io.read_raw(path, shape=(3, 4, 5), dtype=np.int16)
    with pytest.raises(ValueError, match="byte_order"):
        io.read_raw(path, shape=(3, 4, 5), dtype=np.int16, byte_order="middle")
    with pytest.raises(ValueError, match="shape"):
        io.read_raw(path, shape=(59, 2), dtype=np.int16)


def test_tiff_stack_round_trips(tmp_path):
    rng = np.random.default_rng(5)
    a = rng.integers(0, 65535, size=(4, 6, 7)).astype(np.uint16)
    tifffile.imwrite(tmp_path / "stack.tif", a, photometric="minisblack")
    vol = io.read_tiff_stack(tmp_path / "stack.tif", spacing=(0.5, 0.5, 2.0))
    assert vol.shape == (4, 6, 7) and vol.dtype == np.float32 and vol.spacing == (0.5, 0.5, 2.0)
    np.testing.assert_array_equal(np.asarray(vol.fields[0]), a.astype(np.float32))
    d = tmp_path / "slices"
    d.mkdir()
    for k in range(4):
        tifffile.imwrite(d / f"slice_{k:03d}.tif", a[k])
    files = sorted(d.iterdir())
    from_list = io.read_tiff_stack(files)
    from_dir = io.read_tiff_stack(d)
    np.testing.assert_array_equal(np.asarray(from_list.fields), np.asarray(vol.fields))
    np.testing.assert_array_equal(np.asarray(from_dir.fields), np.asarray(vol.fields))


def test_tiff_stack_rejects_colour_and_mismatched_slices(tmp_path):
    tifffile.imwrite(tmp_path / "a.tif", np.zeros((5, 6), np.uint8))
    tifffile.imwrite(tmp_path / "b.tif", np.zeros((5, 7), np.uint8))
    tifffile.imwrite(tmp_path / "rgb.tif", np.zeros((3, 5, 6, 3), np.uint8), photometric="rgb")
    with pytest.raises(ValueError, match=r"path_or_paths\[1\]"):
        io.read_tiff_stack([tmp_path / "a.tif", tmp_path / "b.tif"])
    with pytest.raises(ValueError, match="path_or_paths"):
        io.read_tiff_stack(tmp_path / "rgb.tif")
    with pytest.raises(ValueError, match="path_or_paths"):
        io.read_tiff_stack(tmp_path / "a.tif")  # one 2-D image is not a volume


def test_netcdf_reads_a_variable_and_squeezes_time(tmp_path):
    rng = np.random.default_rng(6)
    t = rng.uniform(200, 300, size=(1, 3, 4, 5)).astype(np.float32)
    path = str(tmp_path / "c.nc")
    with netcdf_file(path, "w") as f:
        f.createDimension("time", None)
        for name, n in zip(("lev", "lat", "lon"), (3, 4, 5), strict=True):
            f.createDimension(name, n)
        v = f.createVariable("t", "f", ("time", "lev", "lat", "lon"))
        v[:] = t
        p = f.createVariable("packed", "h", ("lev", "lat", "lon"))
        p[:] = np.arange(60, dtype=np.int16).reshape(3, 4, 5)
        p.scale_factor = 0.5
        p.add_offset = 10.0
        p._FillValue = np.int16(7)
    vol = io.read_netcdf(path, "t", spacing=(1, 1, 4))
    assert vol.shape == (3, 4, 5) and vol.names == ("t",) and vol.dtype == np.float32
    np.testing.assert_array_equal(np.asarray(vol.fields[0]), t[0])
    with pytest.raises(ValueError, match="variable 'packed'.*missing.*fill_value"):
        io.read_netcdf(path, "packed")
    packed = io.read_netcdf(path, "packed", fill_value=-1.0)
    expected = np.arange(60, dtype=np.float32).reshape(3, 4, 5) * 0.5 + 10.0
    expected[0, 1, 2] = -1.0  # the cell holding the fill value 7
    np.testing.assert_array_equal(np.asarray(packed.fields[0]), expected)
    with pytest.raises(ValueError, match="variable 'nope'"):
        io.read_netcdf(path, "nope")


def _write_inv3(path, matrix, spacing):
    main = {
        "matrix": {"dtype": "int16", "filename": "matrix.dat", "shape": list(matrix.shape)},
        "spacing": list(spacing),
        "modality": "CT",
    }
    files = {
        "proj/main.plist": plistlib.dumps(main),
        "proj/matrix.dat": matrix.astype("<i2").tobytes(),
    }
    with tarfile.open(path, "w:gz") as tar:
        for name, data in files.items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tar.addfile(info, pyio.BytesIO(data))


def test_inv3_round_trip(tmp_path):
    rng = np.random.default_rng(7)
    m = rng.integers(-1024, 3000, size=(3, 4, 5)).astype(np.int16)
    path = tmp_path / "p.inv3"
    _write_inv3(path, m, (0.5, 0.75, 1.5))
    vol = io.read_inv3(path)
    assert vol.shape == (3, 4, 5) and vol.spacing == (0.5, 0.75, 1.5) and vol.names == ("ct",)
    np.testing.assert_array_equal(np.asarray(vol.fields[0]), m.astype(np.float32))


def test_inv3_rejects_truncated_matrix(tmp_path):
    path = tmp_path / "p.inv3"
    main = {"matrix": {"dtype": "int16", "filename": "matrix.dat", "shape": [3, 4, 5]}}
    main["spacing"] = [1.0, 1.0, 1.0]
    with tarfile.open(path, "w:gz") as tar:
        for name, data in (("main.plist", plistlib.dumps(main)), ("matrix.dat", b"\0" * 10)):
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tar.addfile(info, pyio.BytesIO(data))
    with pytest.raises(ValueError, match="10 bytes.*needs 120"):
        io.read_inv3(path)


# ------------------------------------------------------------------------------------------
# NIfTI (more in test_volume_files.py: affines, flips, oblique files)


def _write_nifti1(path, data_xyz, pixdim, *, slope=0.0, inter=0.0, endian="<"):
    """A single-file NIfTI-1 written field by field from the specification (qform and sform
    codes 0: the spec's fallback grid `pixdim[1:4]`, zero offset)."""
    codes = {np.dtype("u1"): 2, np.dtype("i2"): 4, np.dtype("f4"): 16, np.dtype("f8"): 64}
    dt = np.dtype(data_xyz.dtype)
    hdr = bytearray(352)

    def put(offset, fmt, values):
        arr = np.asarray(values, dtype=np.dtype(fmt).newbyteorder(endian))
        hdr[offset : offset + arr.nbytes] = arr.tobytes()

    dim = [data_xyz.ndim, *data_xyz.shape] + [1] * (7 - data_xyz.ndim)
    put(0, "i4", [348])
    put(40, "i2", dim)
    put(70, "i2", [codes[dt]])
    put(72, "i2", [dt.itemsize * 8])
    put(76, "f4", [1.0, *pixdim, 1.0, 1.0, 1.0, 1.0])
    put(108, "f4", [352.0])
    put(112, "f4", [slope, inter])
    hdr[344:348] = b"n+1\0"
    body = data_xyz.astype(dt.newbyteorder(endian)).tobytes(order="F")
    raw = bytes(hdr) + body
    with gzip.open(path, "wb") if str(path).endswith(".gz") else open(path, "wb") as f:
        f.write(raw)


@pytest.mark.parametrize("endian", ["<", ">"])
def test_read_nifti_axis_order_spacing_and_scaling_of_a_file_written_by_hand(tmp_path, endian):
    rng = np.random.default_rng(8)
    xyz = rng.integers(0, 255, size=(5, 4, 3)).astype(np.int16)  # (nx, ny, nz)
    path = tmp_path / "a.nii.gz"
    _write_nifti1(path, xyz, (0.5, 2.0, 3.0), endian=endian)
    vol = io.read_nifti(path)
    assert vol.shape == (3, 4, 5) and vol.spacing == (0.5, 2.0, 3.0) and vol.dtype == np.float32
    assert vol.origin == (0.0, 0.0, 0.0)  # no sform/qform: the index grid, as ITK reads it
    import SimpleITK as sitk

    itk = sitk.ReadImage(str(path))
    assert itk.GetOrigin() == vol.origin and itk.GetDirection() == (1, 0, 0, 0, 1, 0, 0, 0, 1)
    # voxel (k, j, i) of the volume is voxel (i, j, k) of the file
    np.testing.assert_array_equal(np.asarray(vol.fields[0]), np.transpose(xyz, (2, 1, 0)))
    _write_nifti1(tmp_path / "s.nii", xyz, (1, 1, 1), slope=2.0, inter=-1.0, endian=endian)
    scaled = io.read_nifti(tmp_path / "s.nii")
    assert scaled.dtype == np.float32
    assert_close(scaled.fields[0], np.transpose(xyz, (2, 1, 0)) * 2.0 - 1.0, atol=0.0)


def test_read_nifti_rejects_non_nifti(tmp_path):
    path = tmp_path / "x.nii"
    path.write_bytes(b"\0" * 400)
    with pytest.raises(ValueError, match="x.nii.*NIfTI"):
        io.read_nifti(path)


def test_read_nifti_with_a_diagonal_affine(tmp_path):
    import nibabel

    rng = np.random.default_rng(9)
    xyz = rng.uniform(-5, 5, size=(6, 5, 4)).astype(np.float32)
    affine = np.diag([0.8, 1.2, 2.5, 1.0])
    affine[:3, 3] = (-3.0, 4.0, 10.0)
    nibabel.save(nibabel.Nifti1Image(xyz, affine), tmp_path / "n.nii.gz")
    a = io.read_nifti(tmp_path / "n.nii.gz")
    assert a.shape == (4, 5, 6) and a.dtype == np.float32
    assert_close(a.spacing, (0.8, 1.2, 2.5), rtol=1e-6)
    # in LPS (x and y negated, as ITK reads NIfTI) i and j run backwards: flipped, and the
    # origin is voxel (5, 4, 0)'s position (3 - 0.8 * 5, -4 - 1.2 * 4, 10)
    assert_close(a.origin, (-1.0, -8.8, 10.0), rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(a.fields[0]),
                                  np.transpose(xyz, (2, 1, 0))[:, ::-1, ::-1])
    import SimpleITK as sitk

    itk = sitk.ReadImage(str(tmp_path / "n.nii.gz"))
    assert_close(itk.TransformIndexToPhysicalPoint((5, 4, 0)), a.origin, rtol=1e-6)


def test_readers_return_volumes(tmp_path):
    np.save(tmp_path / "a.npy", np.zeros((2, 2, 2), np.float32))
    assert isinstance(io.read_npy(tmp_path / "a.npy"), Volume)
