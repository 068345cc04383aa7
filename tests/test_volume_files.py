"""`read_volume`: DICOM series, NRRD, MetaImage, VTK and NIfTI files, each placed in its world.

Every format is read from files a package ships and from files written here with the format's
own library; each voxel's value is checked at the world position an independent reader gives it
(SimpleITK's `TransformIndexToPhysicalPoint`, VTK's, the DICOM formula
`IPP + c·Δc·row + r·Δr·col`), which checks values, spacing, origin and orientation at once.
"""

import os
import sys

import nibabel
import nrrd
import numpy as np
import pydicom
import pytest
import SimpleITK as sitk
from pydicom.data import get_testdata_file
from pydicom.uid import generate_uid

from jaxvr.io import read_nifti, read_volume
from jaxvr.volume import Volume

from .helpers import assert_close

ITK_DATA = "/usr/share/doc/insighttoolkit5-examples/examples/Data"


def _itk_data(name):
    path = os.path.join(ITK_DATA, name)
    if not os.path.exists(path):
        pytest.skip(f"{path} absent: apt-get install -y --no-install-recommends "
                    "insighttoolkit5-examples")
    return path


def _values_at(vol: Volume, points) -> np.ndarray:
    """The volume's voxel values at world `points` `(n, 3)`, which must be voxel centres."""
    idx = (np.asarray(points, np.float64) - vol.origin) / np.asarray(vol.spacing)
    rounded = np.round(idx)
    assert_close(idx, rounded, atol=1e-4, what="world points fall on the volume's voxels")
    ix, iy, iz = rounded.astype(int).T
    return np.asarray(vol.fields[0])[iz, iy, ix]


def _check_against_itk(vol: Volume, img, n=60, seed=0):
    """Random voxels of the SimpleITK image `img` land, with their values, on `vol`."""
    arr = sitk.GetArrayFromImage(img)  # (k, j, i)
    rng = np.random.default_rng(seed)
    ijk = rng.integers(0, img.GetSize(), size=(n, 3))
    ijk[0], ijk[1] = 0, np.asarray(img.GetSize()) - 1  # both corners
    points = [img.TransformIndexToPhysicalPoint([int(v) for v in p]) for p in ijk]
    expected = arr[ijk[:, 2], ijk[:, 1], ijk[:, 0]]
    np.testing.assert_array_equal(_values_at(vol, points), expected.astype(np.float32))


# ------------------------------------------------------------------------------------------
# DICOM


def _dicom_series(folder, *, n=5, gap=2.5, orientation=(1, 0, 0, 0, -1, 0), slopes=None,
                  uid=None, extensionless=(), seed=0, prefix="slice"):
    """Write `n` slices of pydicom's CT_small.dcm (128x128) along the slice normal, files in a
    shuffled order; returns [(file, IPP, raw pixels, slope, intercept)] in position order."""
    template = pydicom.dcmread(get_testdata_file("CT_small.dcm"))
    raw0 = template.pixel_array.astype(np.int16)
    row, col = np.asarray(orientation[:3], float), np.asarray(orientation[3:], float)
    normal = np.cross(row, col)
    start = np.asarray(template.ImagePositionPatient, float)
    uid = uid or generate_uid()
    rng = np.random.default_rng(seed)
    names = [f"{prefix}_{v:03d}" for v in rng.permutation(n)]
    out = []
    folder.mkdir(exist_ok=True)
    for k in range(n):
        ds = template.copy()
        raw = (raw0 + 7 * k).astype(np.int16)
        ds.PixelData = raw.tobytes()
        ipp = np.round(start + k * gap * normal, 4)
        ds.ImagePositionPatient = [f"{v:.4f}" for v in ipp]
        ds.ImageOrientationPatient = [f"{v:g}" for v in orientation]
        ds.SeriesInstanceUID = uid
        ds.SOPInstanceUID = generate_uid()
        ds.InstanceNumber = n - k  # deliberately opposite to the position order
        slope = 1.0 if slopes is None else slopes[k]
        ds.RescaleSlope, ds.RescaleIntercept = f"{slope:g}", "-1024"
        name = names[k] if k in extensionless else names[k] + ".dcm"
        ds.save_as(folder / name, enforce_file_format=True)
        out.append((folder / name, ipp, raw, slope, -1024.0))
    return out


def _dicom_points(ds_ipp, orientation, spacing, rows, cols):
    """World positions `(rows·cols, 3)` of every pixel of a slice (DICOM PS3.3 C.7.6.2.1.1)."""
    row, col = np.asarray(orientation[:3], float), np.asarray(orientation[3:], float)
    r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    return (ds_ipp + (c.reshape(-1, 1) * spacing[1]) * row
            + (r.reshape(-1, 1) * spacing[0]) * col)


@pytest.mark.parametrize("orientation", [(1, 0, 0, 0, 1, 0), (1, 0, 0, 0, -1, 0),
                                         (0, 1, 0, 0, 0, -1)])
def test_dicom_series_places_every_pixel_at_its_patient_position(tmp_path, orientation):
    folder = tmp_path / "series"
    slices = _dicom_series(folder, orientation=orientation, slopes=[1, 2, 0.5, 1, 3],
                           extensionless={1, 3})
    vol = read_volume(folder)
    assert vol.names == ("ct",) and vol.dtype == np.float32
    spacing = (0.661468, 0.661468)
    assert sorted(vol.shape) == [5, 128, 128]
    assert_close(sorted(vol.spacing), sorted((*spacing, 2.5)), rtol=1e-6)
    for _, ipp, raw, slope, intercept in slices:
        points = _dicom_points(ipp, orientation, spacing, 128, 128)
        expected = (raw.astype(np.float64) * slope + intercept).reshape(-1)
        assert_close(_values_at(vol, points), expected, rtol=1e-6, what=f"slice at {ipp}")


def test_dicom_series_agrees_with_simpleitk_gdcm(tmp_path):
    folder = tmp_path / "series"
    _dicom_series(folder, n=4, gap=1.25, orientation=(1, 0, 0, 0, -1, 0), slopes=[2.0] * 4)
    vol = read_volume(folder)
    reader = sitk.ImageSeriesReader()
    reader.SetFileNames(reader.GetGDCMSeriesFileNames(str(folder)))
    _check_against_itk(vol, reader.Execute())


def test_dicom_single_file_and_bad_series(tmp_path):
    with pytest.raises(ValueError, match="single 2-D DICOM slice.*folder"):
        read_volume(get_testdata_file("CT_small.dcm"))
    mixed = tmp_path / "mixed"
    _dicom_series(mixed, n=3, uid="1.2.3.4")
    _dicom_series(mixed, n=2, uid="1.2.3.5", prefix="other")
    with pytest.raises(ValueError, match=r"mixes 2 DICOM series: 1\.2\.3\.4 \(3 files\), "
                                         r"1\.2\.3\.5 \(2 files\)"):
        read_volume(mixed)
    gap = tmp_path / "gap"
    slices = _dicom_series(gap, n=5)
    os.unlink(slices[2][0])  # a missing slice
    with pytest.raises(ValueError, match="uneven slice spacing"):
        read_volume(gap)
    nopos = tmp_path / "nopos"
    slices = _dicom_series(nopos, n=3)
    ds = pydicom.dcmread(slices[1][0])
    del ds.ImagePositionPatient
    ds.save_as(slices[1][0])
    with pytest.raises(ValueError, match=f"{slices[1][0].name} has no ImagePositionPatient"):
        read_volume(nopos)
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "a.dcm").write_bytes(b"not DICOM")
    with pytest.raises(ValueError, match="a.dcm.*not a readable DICOM"):
        read_volume(junk)


# ------------------------------------------------------------------------------------------
# NRRD (pynrrd)


@pytest.mark.parametrize("space", ["left-posterior-superior", "right-anterior-superior"])
@pytest.mark.parametrize("detached", [False, True])
def test_nrrd_space_directions_with_a_flip(tmp_path, space, detached):
    rng = np.random.default_rng(1)
    data = rng.integers(0, 1000, size=(5, 4, 3)).astype(np.int16)  # (i, j, k)
    header = {
        "space": space,
        "space directions": np.array([[0.0, -0.5, 0.0], [2.0, 0.0, 0.0], [0.0, 0.0, -1.5]]),
        "space origin": np.array([10.0, -20.0, 30.0]),
        "encoding": "gzip",
    }
    path = tmp_path / ("v.nhdr" if detached else "v.nrrd")
    nrrd.write(str(path), data, header, detached_header=detached)
    vol = read_volume(path)
    assert vol.shape == (3, 5, 4) and vol.spacing == (2.0, 0.5, 1.5)  # x <- j, y <- i, z <- k
    _check_against_itk(vol, sitk.ReadImage(str(path), imageIO="NrrdImageIO"))


def test_shipped_nrrd_and_metaimage_slices_are_2d():
    for name in ("BrainProtonDensitySliceBorder20DirectionPlus30.nhdr",
                 "BrainProtonDensitySliceBorder20DirectionPlus30.mhd",
                 "BrainProtonDensitySliceBorder20.mhd"):
        with pytest.raises(ValueError, match=f"{name} holds a 2-D image.*3-D"):
            read_volume(_itk_data(name))


# ------------------------------------------------------------------------------------------
# MetaImage (SimpleITK)


def test_shipped_metaimage_volume():
    path = _itk_data("BrainProtonDensity3Slices.mha")
    vol = read_volume(path)
    raw = np.fromfile(_itk_data("BrainProtonDensity3Slices.raw"), np.uint8).reshape(3, 217, 181)
    assert vol.shape == (3, 217, 181) and vol.spacing == (1.0, 1.0, 1.0)
    assert vol.origin == (0.0, 0.0, 0.0) and vol.dtype == np.float32
    np.testing.assert_array_equal(np.asarray(vol.fields[0]), raw)


def _itk_image(direction, *, seed=2):
    arr = np.random.default_rng(seed).uniform(-1, 1, size=(4, 5, 6)).astype(np.float32)
    img = sitk.GetImageFromArray(arr)  # size (6, 5, 4)
    img.SetSpacing((0.5, 1.25, 3.0))
    img.SetOrigin((-7.0, 2.0, 11.0))
    img.SetDirection(np.asarray(direction, float).reshape(-1).tolist())
    return img


@pytest.mark.parametrize("ext", [".mha", ".mhd"])
@pytest.mark.parametrize("direction", [np.eye(3), np.diag([1.0, -1.0, -1.0]),
                                       [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]])
def test_metaimage_origin_spacing_direction(tmp_path, ext, direction):
    img = _itk_image(direction)
    path = tmp_path / f"v{ext}"
    sitk.WriteImage(img, str(path))
    vol = read_volume(path)
    assert vol.dtype == np.float32 and min(vol.spacing) > 0
    _check_against_itk(vol, img)


def test_oblique_error_and_nearest(tmp_path):
    c, s = np.cos(np.radians(30)), np.sin(np.radians(30))
    img = _itk_image([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    path = tmp_path / "oblique.mha"
    sitk.WriteImage(img, str(path))
    with pytest.raises(ValueError, match=r"oblique.mha is oblique.*30, 30, 0 degrees.*"
                                         r"oblique='nearest'"):
        read_volume(path)
    vol = read_volume(path, oblique="nearest")  # the rotation about voxel (0, 0, 0) dropped
    assert vol.shape == (4, 5, 6) and vol.origin == img.GetOrigin()
    np.testing.assert_array_equal(np.asarray(vol.fields[0]), sitk.GetArrayFromImage(img))
    with pytest.raises(ValueError, match="oblique must be"):
        read_volume(path, oblique="rotate")


# ------------------------------------------------------------------------------------------
# VTK image data


def _vtk_image(vtk, data, spacing, origin, direction=None):
    from vtkmodules.util.numpy_support import numpy_to_vtk

    nz, ny, nx = data.shape
    img = vtk.vtkImageData()
    img.SetDimensions(nx, ny, nz)
    img.SetSpacing(*spacing)
    img.SetOrigin(*origin)
    if direction is not None:
        img.SetDirectionMatrix(np.asarray(direction, float).reshape(-1).tolist())
    arr = numpy_to_vtk(data.reshape(-1), deep=True)
    arr.SetName("density")
    img.GetPointData().SetScalars(arr)
    return img


def _check_against_vtk(vol, img, data, n=60):
    rng = np.random.default_rng(3)
    nx, ny, nz = img.GetDimensions()
    ijk = rng.integers(0, (nx, ny, nz), size=(n, 3))
    ijk[0], ijk[1] = 0, (nx - 1, ny - 1, nz - 1)
    points = []
    for i, j, k in ijk:
        out = [0.0, 0.0, 0.0]
        img.TransformIndexToPhysicalPoint(int(i), int(j), int(k), out)
        points.append(out)
    np.testing.assert_array_equal(_values_at(vol, points), data[ijk[:, 2], ijk[:, 1], ijk[:, 0]])


def test_vti_origin_spacing_and_direction(tmp_path):
    vtk = pytest.importorskip("vtk", reason="vtk (extra jaxvr[vtk]) not installed")
    data = np.random.default_rng(4).uniform(0, 1, size=(4, 5, 6)).astype(np.float32)
    img = _vtk_image(vtk, data, (0.5, 2.0, 1.5), (1.0, -2.0, 3.0),
                     [[0, 1, 0], [-1, 0, 0], [0, 0, -1]])
    writer = vtk.vtkXMLImageDataWriter()
    writer.SetFileName(str(tmp_path / "v.vti"))
    writer.SetInputData(img)
    assert writer.Write() == 1
    vol = read_volume(tmp_path / "v.vti")
    assert vol.names == ("density",) and vol.shape == (4, 6, 5)
    assert vol.spacing == (2.0, 0.5, 1.5)
    _check_against_vtk(vol, img, data)


def test_legacy_vtk_structured_points(tmp_path):
    vtk = pytest.importorskip("vtk", reason="vtk (extra jaxvr[vtk]) not installed")
    data = np.random.default_rng(5).integers(0, 255, size=(3, 4, 5)).astype(np.uint8)
    img = _vtk_image(vtk, data, (0.25, 0.5, 2.0), (-1.0, 0.0, 5.0))
    writer = vtk.vtkStructuredPointsWriter()
    writer.SetFileName(str(tmp_path / "v.vtk"))
    writer.SetInputData(img)
    writer.SetFileTypeToBinary()
    assert writer.Write() == 1
    vol = read_volume(tmp_path / "v.vtk", names=("u8",))
    assert vol.names == ("u8",) and vol.shape == (3, 4, 5) and vol.dtype == np.float32
    assert vol.spacing == (0.25, 0.5, 2.0) and vol.origin == (-1.0, 0.0, 5.0)
    np.testing.assert_array_equal(np.asarray(vol.fields[0]), data)
    poly = tmp_path / "p.vtk"
    poly.write_text("# vtk DataFile Version 3.0\nx\nASCII\nDATASET POLYDATA\nPOINTS 0 float\n")
    with pytest.raises(ValueError, match="p.vtk holds VTK POLYDATA.*STRUCTURED_POINTS"):
        read_volume(poly)


# ------------------------------------------------------------------------------------------
# NIfTI (nibabel)


def test_shipped_nifti_reads_as_itk_does():
    # placed in LPS, ITK's frame: every voxel where SimpleITK reading the same file puts it
    path = _itk_data("KmeansTest_T1UCharRaw.nii.gz")
    vol = read_volume(path, names=("t1",))
    assert vol.shape == (128, 62, 128) and vol.spacing == (2.0, 3.0, 2.0)  # coronal slices
    _check_against_itk(vol, sitk.ReadImage(path), n=200, seed=6)


def test_nifti_affine_with_a_flip_and_an_oblique_one(tmp_path):
    rng = np.random.default_rng(7)
    data = rng.uniform(-3, 3, size=(6, 5, 4)).astype(np.float32)  # (i, j, k)
    # RAS: x = -2.5 k + 40, y = 1.5 i - 10, z = -0.75 j + 5
    affine = np.array([[0, 0, -2.5, 40], [1.5, 0, 0, -10], [0, -0.75, 0, 5], [0, 0, 0, 1.0]])
    nibabel.save(nibabel.Nifti1Image(data, affine), tmp_path / "f.nii.gz")
    vol = read_volume(tmp_path / "f.nii.gz")
    assert vol.shape == (5, 6, 4) and vol.spacing == (2.5, 1.5, 0.75)
    # LPS: x = 2.5 k - 40, y = -1.5 i + 10 (flipped: i = 5 is the origin), z as in RAS
    assert vol.origin == (-40.0, 10 - 1.5 * 5, 5 - 0.75 * 4)
    _check_against_itk(vol, sitk.ReadImage(str(tmp_path / "f.nii.gz")), n=120)
    c, s = np.cos(np.radians(10)), np.sin(np.radians(10))
    oblique = np.array([[c, 0, s, 1], [0, 1, 0, 2], [-s, 0, c, 3], [0, 0, 0, 1]])
    nibabel.save(nibabel.Nifti1Image(data, oblique), tmp_path / "o.nii")
    with pytest.raises(ValueError, match=r"o.nii is oblique.*10, 0, 10 degrees"):
        read_nifti(tmp_path / "o.nii")
    snapped = read_volume(tmp_path / "o.nii", oblique="nearest")
    assert snapped.shape == (4, 5, 6)
    assert_close(snapped.spacing, (1, 1, 1), rtol=1e-6)
    # voxel (0, 0, 0) stays where ITK puts it, (-1, -2, 3) in LPS; i and j run along about -x
    # and -y there, so they are flipped and the origin is the far corner
    itk = sitk.ReadImage(str(tmp_path / "o.nii"))
    assert_close(itk.TransformIndexToPhysicalPoint((0, 0, 0)), (-1, -2, 3), atol=1e-6)
    assert_close(snapped.origin, (-1 - 5, -2 - 4, 3), rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(snapped.fields[0]),
                                  np.transpose(data, (2, 1, 0))[:, ::-1, ::-1])


@pytest.mark.parametrize("direction", [np.eye(3), np.diag([-1.0, 1.0, -1.0]),
                                       [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]])
def test_one_image_in_three_formats_reads_back_the_same(tmp_path, direction):
    # one world frame for all formats: what SimpleITK writes as .mha, .nrrd and .nii.gz
    img = _itk_image(direction)
    vols = []
    for name in ("v.mha", "v.nrrd", "v.nii.gz"):
        sitk.WriteImage(img, str(tmp_path / name))
        vols.append(read_volume(tmp_path / name))
        _check_against_itk(vols[-1], img)
    for other in vols[1:]:
        assert other.shape == vols[0].shape
        assert other.origin == vols[0].origin and other.spacing == vols[0].spacing
        np.testing.assert_array_equal(np.asarray(other.fields[0]), np.asarray(vols[0].fields[0]))


# ------------------------------------------------------------------------------------------
# dispatch and bad input


def test_other_extensions_dispatch_or_name_their_reader(tmp_path):
    a = np.arange(24, dtype=np.float32).reshape(2, 3, 4)
    np.save(tmp_path / "a.npy", a)
    np.testing.assert_array_equal(np.asarray(read_volume(tmp_path / "a.npy").fields[0]), a)
    for name, reader in (("c.nc", "read_netcdf"), ("v.raw", "read_raw"), ("i.exr", "read_exr")):
        (tmp_path / name).write_bytes(b"\0" * 16)
        with pytest.raises(ValueError, match=f"{name}.*jaxvr.io.{reader}"):
            read_volume(tmp_path / name)
    (tmp_path / "v.xyz").write_bytes(b"\0")
    with pytest.raises(ValueError, match=r"unknown volume extension '\.xyz'.*\.nrrd"):
        read_volume(tmp_path / "v.xyz")
    with pytest.raises(FileNotFoundError):
        read_volume(tmp_path / "missing.nrrd")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="holds no DICOM files"):
        read_volume(tmp_path / "empty")


@pytest.mark.parametrize("name", ["x.nrrd", "x.mha", "x.mhd", "x.nii", "x.vti", "x.vtk"])
def test_corrupt_files_are_value_errors_naming_the_path(tmp_path, name):
    if name.startswith("x.vt"):
        pytest.importorskip("vtk", reason="vtk (extra jaxvr[vtk]) not installed")
    (tmp_path / name).write_bytes(b"this is not a volume file\n" * 4)
    with pytest.raises(ValueError, match=f"{name}"):
        read_volume(tmp_path / name)


@pytest.mark.parametrize(
    ("module", "name", "extra"),
    [("pydicom", "CT_small.dcm", "dicom"), ("nrrd", "v.nrrd", "nrrd"),
     ("SimpleITK", "v.mha", "itk"), ("vtkmodules", "v.vti", "vtk")],
)
def test_missing_extra_names_it(tmp_path, monkeypatch, module, name, extra):
    path = get_testdata_file(name) if name.endswith(".dcm") else tmp_path / name
    if not name.endswith(".dcm"):
        path.write_bytes(b"\0")
    for mod in [m for m in sys.modules if m == module or m.startswith(module + ".")]:
        monkeypatch.delitem(sys.modules, mod)
    monkeypatch.setitem(sys.modules, module, None)  # `import module` now raises ImportError
    with pytest.raises(ImportError, match=rf"pip install 'jaxvr\[{extra}\]'"):
        read_volume(path)
