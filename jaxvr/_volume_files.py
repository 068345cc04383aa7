"""Volume files in their world frame: NIfTI, DICOM series, NRRD, MetaImage and VTK image data, each
placed by one orientation rule (ITK's LPS frame; signed-permutation directions exact, oblique
ones refused or snapped on request)."""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from jaxvr._files import PathLike, file_errors, import_extra
from jaxvr.volume import Volume


def native(arr: np.ndarray) -> np.ndarray:
    """`arr` in native byte order (JAX refuses non-native arrays)."""
    if arr.dtype.byteorder not in ("=", "|"):
        arr = arr.astype(arr.dtype.newbyteorder("="))
    return arr


def volume_array(arr: np.ndarray, name: str) -> np.ndarray:
    """`arr` as native-order float: integer -> float32, float kept; error for other kinds."""
    arr = native(np.asarray(arr))
    if np.issubdtype(arr.dtype, np.floating):
        return arr
    if np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.bool_):
        return arr.astype(np.float32)
    raise ValueError(f"{name}: unsupported data type {arr.dtype}")


_OBLIQUE_MODES = ("error", "nearest")


# The one world frame of every reader is ITK's physical frame, LPS (+x left, +y posterior,
# +z superior); a file stored in RAS (NIfTI, NRRD's right-anterior-superior) is converted by
# negating x and y, as ITK reads it.
_RAS_TO_LPS = (-1.0, -1.0, 1.0)


# Index axes within this angle of a world axis count as aligned with it: 0.01° moves a voxel
# 512 mm from the origin by 0.09 mm, and it passes the rounding of DICOM's decimal strings and
# NIfTI's float32 quaternions.
_AXIS_TOLERANCE_DEG = 0.01


_AXIS_NAMES = ("x", "y", "z")


_PERMUTATIONS = ((0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0))


def check_oblique(oblique) -> str:
    if not isinstance(oblique, str) or oblique not in _OBLIQUE_MODES:
        raise ValueError(f"oblique must be one of {_OBLIQUE_MODES}; got {oblique!r}")
    return oblique


def _check_3d(data: np.ndarray, path) -> np.ndarray:
    """`data` with trailing length-1 axes (a single time point) dropped; must then be 3-D."""
    data = np.asarray(data)
    while data.ndim > 3 and data.shape[-1] == 1:
        data = data[..., 0]
    if data.ndim != 3:
        raise ValueError(
            f"path: {path} holds a {data.ndim}-D image of shape {data.shape}; a Volume needs a "
            "3-D scalar image"
        )
    return data


def _steps_to_spacing(steps, path) -> tuple[np.ndarray, np.ndarray]:
    """Split a 3x3 matrix whose columns are the world steps of the index axes into the
    spacing (the column lengths) and the direction (unit columns)."""
    steps = np.asarray(steps, dtype=np.float64)
    if steps.shape != (3, 3) or not np.all(np.isfinite(steps)):
        raise ValueError(f"path: {path} has no finite 3x3 voxel-to-world matrix; got {steps}")
    spacing = np.linalg.norm(steps, axis=0)
    if np.any(spacing == 0):
        raise ValueError(f"path: {path} has a zero-length voxel axis (matrix {steps.tolist()})")
    return spacing, steps / spacing


def _oriented_volume(
    data,
    spacing,
    origin,
    direction,
    *,
    path,
    oblique: str,
    names: Sequence[str] | None,
) -> Volume:
    """The `Volume` whose voxels sit at the file's world positions.

    `data` is `(n2, n1, n0)`: index axis `a` of the file is array axis `2 − a` (axis 0 fastest,
    like x in a Volume). `spacing` `(s0, s1, s2)` and the columns of the 3x3 `direction` (the
    unit world directions of index axes 0, 1, 2) place index `(i0, i1, i2)` at
    `origin + direction @ (s0·i0, s1·i1, s2·i2)`. When `direction` is a signed permutation
    (every column within `_AXIS_TOLERANCE_DEG` of a world axis), the array is transposed and
    flipped so that Volume axis x, y, z is world axis x, y, z with positive spacing, and the
    origin becomes the world position of the new voxel (0, 0, 0). An oblique `direction` raises
    `ValueError` (`oblique="error"`) or is snapped to the nearest signed permutation
    (`oblique="nearest"`): index (0, 0, 0) keeps its world position and the rotation about it is
    dropped.
    """
    data = _check_3d(data, path)
    if min(data.shape) < 2:
        raise ValueError(
            f"path: {path} has shape {data.shape} (index axes 2, 1, 0); a Volume needs at least "
            "2 voxels along every axis"
        )
    s = np.asarray(spacing, dtype=np.float64).reshape(3)
    o = np.asarray(origin, dtype=np.float64).reshape(3)
    d = np.asarray(direction, dtype=np.float64).reshape(3, 3)
    if not (np.all(np.isfinite(s)) and np.all(np.isfinite(o)) and np.all(np.isfinite(d))):
        raise ValueError(f"path: {path} has non-finite geometry: spacing {s}, origin {o}, "
                         f"direction {d.tolist()}")
    if np.any(s == 0):
        raise ValueError(f"path: {path} has a zero voxel spacing {tuple(s)}")
    d = d * np.sign(s)  # a negative spacing runs the axis backwards
    s = np.abs(s)
    lengths = np.linalg.norm(d, axis=0)
    if np.any(lengths < 1e-12):
        raise ValueError(f"path: {path} has a zero direction vector ({d.tolist()})")
    d = d / lengths
    # the signed permutation nearest to d: the world axis perm[a] for each index axis a
    perm = max(_PERMUTATIONS, key=lambda p: sum(abs(d[p[a], a]) for a in range(3)))
    cosines = np.array([d[perm[a], a] for a in range(3)])
    signs = np.where(cosines < 0, -1, 1)
    angles = np.degrees(np.arccos(np.clip(np.abs(cosines), 0.0, 1.0)))
    if np.max(angles) > _AXIS_TOLERANCE_DEG and oblique == "error":
        nearest = ", ".join(f"{'+-'[int(signs[a] < 0)]}{_AXIS_NAMES[perm[a]]}" for a in range(3))
        raise ValueError(
            f"path: {path} is oblique: its index axes 0, 1, 2 lie "
            f"{', '.join(f'{a:.3g}' for a in angles)} degrees from the nearest world axes "
            f"({nearest}); direction columns {np.round(d, 6).tolist()}. A Volume has no "
            "rotation: resample the file onto world axes, or pass oblique='nearest' to snap "
            "it to those axes (the rotation is dropped)"
        )
    index_order = np.transpose(data, (2, 1, 0))  # (n0, n1, n2)
    axis_of_world = [perm.index(w) for w in range(3)]  # index axis that becomes world axis w
    world_order = np.transpose(index_order, axis_of_world)  # (nx, ny, nz)
    new_origin = o.copy()
    for w, a in enumerate(axis_of_world):
        if signs[a] < 0:
            world_order = np.flip(world_order, axis=w)
            new_origin[w] -= s[a] * (data.shape[2 - a] - 1)
    arr = np.ascontiguousarray(np.transpose(world_order, (2, 1, 0)))  # (nz, ny, nx)
    return Volume(volume_array(arr, "path"), spacing=tuple(s[axis_of_world]),
                  origin=tuple(new_origin), names=names)


@file_errors('NIfTI image')
def read_nifti(
    path: PathLike,
    *,
    names: Sequence[str] | None = None,
    oblique: str = "error",
) -> Volume:
    """Read a NIfTI-1/2 file (`.nii`, `.nii.gz`) with nibabel as a `Volume` `(nz, ny, nx)`.

    The file's affine (its sform if `sform_code > 0`, else its qform if `qform_code > 0`) maps
    voxel indices to its RAS world frame; like every reader (see `read_volume`) this one places
    voxels in ITK's LPS frame, so the affine's x and y rows are negated first, as SimpleITK/ITK
    read NIfTI (a volume saved as `.nii` and as `.mha` reads back at the same positions). A
    file with neither (both codes 0) has no world frame: its grid `pixdim[1:4]` runs along +x,
    +y, +z from the origin 0, again as ITK reads it. Index axes along world axes are then
    transposed and flipped so that the Volume's x, y, z are world (LPS) x, y, z with positive
    spacing (`oblique` as in `read_volume`). A 4-D file must have one time point. Scaled data
    (`scl_slope`) and integers become float32.
    """
    import nibabel

    check_oblique(oblique)
    img = nibabel.load(os.fspath(path))
    data = _check_3d(np.asanyarray(img.dataobj), path)
    stored = np.dtype(img.get_data_dtype())
    if data.dtype != stored:  # scaled data: nibabel returns float64
        data = data.astype(np.float64 if stored == np.float64 else np.float32)
    affine, code = img.get_sform(coded=True)
    if not code:
        affine, code = img.get_qform(coded=True)
    if code:  # the affine's top 3x4 in LPS: its x and y rows negated
        lps = np.asarray(_RAS_TO_LPS)[:, None] * np.asarray(affine, dtype=np.float64)[:3]
    else:  # no world frame: the index grid, along +x, +y, +z from 0 (as ITK reads it)
        zooms = [float(z) for z in img.header.get_zooms()[:3]]
        lps = np.hstack([np.diag(zooms), np.zeros((3, 1))])
    spacing, direction = _steps_to_spacing(lps[:, :3], path)
    return _oriented_volume(np.transpose(data, (2, 1, 0)), spacing, lps[:, 3], direction,
                            path=path, oblique=oblique, names=names)


DICOM_SUFFIXES = (".dcm", ".dicom", ".dic", ".ima")


# Slice gaps may differ by this fraction of the mean gap (scanners write positions rounded to
# decimal strings); a missing slice (twice the gap) is far outside it.
_SLICE_GAP_RTOL = 0.01


def has_dicom_magic(path: Path) -> bool:
    try:
        with open(path, "rb") as f:
            head = f.read(132)
    except OSError:
        return False
    return len(head) == 132 and head[128:] == b"DICM"


def dicom_files(folder: Path) -> list[Path]:
    """The files of `folder` that are DICOM by extension or by their `DICM` preamble."""
    out = []
    for p in sorted(folder.iterdir()):
        if p.name.startswith(".") or p.name.upper() == "DICOMDIR" or not p.is_file():
            continue
        if p.suffix.lower() in DICOM_SUFFIXES or has_dicom_magic(p):
            out.append(p)
    return out


def _dicom_floats(ds, keyword: str, n: int, file: Path) -> np.ndarray:
    value = ds.get(keyword)
    if value is None or len(value) != n:
        raise ValueError(
            f"path: DICOM slice {file} has no {keyword} ({n} numbers); cannot place the slices "
            "in space"
        )
    return np.asarray([float(v) for v in value], dtype=np.float64)


@file_errors('DICOM series')
def read_dicom_series(path: PathLike, *, names, oblique) -> Volume:
    """A folder holding one DICOM series of single-frame slices, as a `Volume`."""
    pydicom = import_extra("pydicom", purpose="read_volume reads DICOM")
    folder = Path(path)
    files = dicom_files(folder)
    slices = []
    for f in files:
        try:
            ds = pydicom.dcmread(f)
        except Exception as err:  # noqa: BLE001 - any library failure names the file
            raise ValueError(f"path: {f} in {folder} is not a readable DICOM file "
                             f"({type(err).__name__}: {err})") from err
        if "PixelData" in ds:  # skip non-image objects (reports, presentation states)
            slices.append((f, ds))
    if not slices:
        raise ValueError(f"path: folder {folder} holds no DICOM image files (looked for "
                         f"{'/'.join(DICOM_SUFFIXES)} and files with a DICM preamble)")
    series: dict[str, int] = {}
    for _, ds in slices:
        uid = str(ds.get("SeriesInstanceUID", "(no SeriesInstanceUID)"))
        series[uid] = series.get(uid, 0) + 1
    if len(series) > 1:
        listed = ", ".join(f"{uid} ({n} files)" for uid, n in
                           sorted(series.items(), key=lambda u: (-u[1], u[0])))
        raise ValueError(f"path: folder {folder} mixes {len(series)} DICOM series: {listed}; "
                         "put each series (SeriesInstanceUID) in its own folder")
    f0, ds0 = slices[0]
    for f, ds in slices:
        frames = int(ds.get("NumberOfFrames", 1) or 1)
        if frames > 1:
            raise ValueError(f"path: {f} is a multi-frame DICOM file ({frames} frames); "
                             "read_volume reads series of single-frame slices")
        if int(ds.get("SamplesPerPixel", 1)) != 1:
            raise ValueError(f"path: {f} is not greyscale (SamplesPerPixel "
                             f"{ds.SamplesPerPixel}); a Volume needs scalar slices")
    if len(slices) < 2:
        raise ValueError(f"path: folder {folder} holds a single DICOM slice ({f0}): a 2-D "
                         "image; a Volume needs at least 2 slices")
    orientation = _dicom_floats(ds0, "ImageOrientationPatient", 6, f0)
    pixel_spacing = _dicom_floats(ds0, "PixelSpacing", 2, f0)
    shape = (int(ds0.Rows), int(ds0.Columns))
    positions = []
    for f, ds in slices:
        for keyword, ref in (("ImageOrientationPatient", orientation),
                             ("PixelSpacing", pixel_spacing)):
            value = _dicom_floats(ds, keyword, ref.size, f)
            if not np.allclose(value, ref, rtol=0.0, atol=1e-4):
                raise ValueError(f"path: {f} has {keyword} {value.tolist()} but {f0} has "
                                 f"{ref.tolist()}; the slices of one volume must agree")
        if (int(ds.Rows), int(ds.Columns)) != shape:
            raise ValueError(f"path: {f} is {int(ds.Rows)}x{int(ds.Columns)} but {f0} is "
                             f"{shape[0]}x{shape[1]} (rows x columns)")
        positions.append(_dicom_floats(ds, "ImagePositionPatient", 3, f))
    row, col = orientation[:3], orientation[3:]  # world directions of columns i and rows j
    normal = np.cross(row, col)
    if np.linalg.norm(normal) < 1e-6:
        raise ValueError(f"path: {f0} has a degenerate ImageOrientationPatient {orientation}")
    normal = normal / np.linalg.norm(normal)
    positions = np.asarray(positions)
    depth = positions @ normal
    order = np.argsort(depth, kind="stable")
    depth, positions = depth[order], positions[order]
    slices = [slices[i] for i in order]
    gaps = np.diff(depth)
    if np.min(gaps) <= 1e-6 * max(1.0, float(np.max(np.abs(depth)))):
        at = int(np.argmin(gaps))
        raise ValueError(f"path: {slices[at][0]} and {slices[at + 1][0]} lie at the same slice "
                         f"position {depth[at]:.6g} along the slice normal")
    gap = (depth[-1] - depth[0]) / (len(depth) - 1)
    if np.max(np.abs(gaps - gap)) > _SLICE_GAP_RTOL * gap:
        raise ValueError(
            f"path: folder {folder} has uneven slice spacing: gaps from {np.min(gaps):.6g} to "
            f"{np.max(gaps):.6g} (mean {gap:.6g}) along the slice normal; a Volume needs one "
            "spacing (a missing slice?)"
        )
    shift = positions - positions[0] - np.outer(depth - depth[0], normal)
    if np.max(np.linalg.norm(shift, axis=1)) > 0.05 * float(np.min(pixel_spacing)):
        raise ValueError(
            f"path: folder {folder} is a sheared stack (gantry tilt?): the slice origins move "
            f"up to {np.max(np.linalg.norm(shift, axis=1)):.4g} mm across the slice normal; a "
            "Volume needs a rectilinear grid"
        )
    planes, rescaled = [], False
    for _, ds in slices:
        plane = np.asarray(ds.pixel_array)
        slope = float(ds.get("RescaleSlope", 1.0) or 1.0)
        intercept = float(ds.get("RescaleIntercept", 0.0) or 0.0)
        if (slope, intercept) != (1.0, 0.0):
            plane = (plane.astype(np.float64) * slope + intercept).astype(np.float32)
            rescaled = True
        planes.append(plane)
    if rescaled:
        planes = [p.astype(np.float32) for p in planes]
    data = np.stack(planes)  # (k, rows j, columns i)
    if names is None and ds0.get("Modality"):
        names = (str(ds0.Modality).lower(),)
    spacing = (pixel_spacing[1], pixel_spacing[0], gap)  # PixelSpacing is (row gap, column gap)
    return _oriented_volume(data, spacing, positions[0], np.stack([row, col, normal], axis=1),
                            path=path, oblique=oblique, names=names)


@file_errors('DICOM file')
def read_dicom_file(path: PathLike, *, names, oblique) -> Volume:
    """One DICOM file: a single-frame slice is 2-D, so this says to read its folder."""
    pydicom = import_extra("pydicom", purpose="read_volume reads DICOM")
    ds = pydicom.dcmread(os.fspath(path), stop_before_pixels=True)
    frames = int(ds.get("NumberOfFrames", 1) or 1)
    if frames > 1:
        raise ValueError(f"path: {path} is a multi-frame DICOM file ({frames} frames), which "
                         "read_volume does not read yet; export it as a series of slices")
    raise ValueError(f"path: {path} is a single 2-D DICOM slice; pass the folder holding its "
                     f"series: read_volume({os.path.dirname(os.path.abspath(path))!r})")


# NRRD spaces whose axes differ from LPS by a sign: read into LPS, as ITK and DICOM store.
_NRRD_TO_LPS = {
    "right-anterior-superior": _RAS_TO_LPS,
    "ras": _RAS_TO_LPS,
    "left-anterior-superior": (1.0, -1.0, 1.0),
    "las": (1.0, -1.0, 1.0),
}


@file_errors('NRRD file')
def read_nrrd(path: PathLike, *, names, oblique) -> Volume:
    """A `.nrrd` or `.nhdr` (+ detached data) file with pynrrd, as a `Volume`."""
    nrrd = import_extra("nrrd", purpose="read_volume reads NRRD")
    data, header = nrrd.read(os.fspath(path), index_order="C")  # (k, j, i)
    kinds = [str(k).lower() for k in header.get("kinds", ["domain"] * data.ndim)]
    extra = [k for k in kinds if k not in ("domain", "space")]
    if extra:
        raise ValueError(f"path: {path} has non-spatial axes (kinds {kinds}); a Volume needs a "
                         "3-D scalar image")
    data = _check_3d(data, path)
    if header.get("space directions") is not None:
        steps = np.asarray(header["space directions"], dtype=np.float64).T  # columns: axes
        if steps.shape != (3, 3):
            raise ValueError(f"path: {path} has space directions for a {steps.shape[0]}-D "
                             "space; a Volume needs a 3-D space")
    else:
        steps = np.diag(np.asarray(header.get("spacings", [1.0, 1.0, 1.0]), dtype=np.float64))
    origin = np.asarray(header.get("space origin", [0.0, 0.0, 0.0]), dtype=np.float64)
    flip = np.asarray(_NRRD_TO_LPS.get(str(header.get("space", "")).lower(), (1.0, 1.0, 1.0)))
    spacing, direction = _steps_to_spacing(flip[:, None] * steps, path)
    return _oriented_volume(data, spacing, flip * origin, direction, path=path,
                            oblique=oblique, names=names)


@file_errors('MetaImage file')
def read_metaimage(path: PathLike, *, names, oblique) -> Volume:
    """A `.mha` or `.mhd` (+ raw/zraw) MetaImage with SimpleITK, as a `Volume`."""
    sitk = import_extra("SimpleITK", purpose="read_volume reads MetaImage")
    img = sitk.ReadImage(os.fspath(path), imageIO="MetaImageIO")
    if img.GetNumberOfComponentsPerPixel() != 1:
        raise ValueError(f"path: {path} has {img.GetNumberOfComponentsPerPixel()} components "
                         "per voxel; a Volume needs a scalar image")
    data = _check_3d(sitk.GetArrayFromImage(img), path)  # (k, j, i)
    direction = np.asarray(img.GetDirection(), dtype=np.float64).reshape(3, 3)
    return _oriented_volume(data, img.GetSpacing(), img.GetOrigin(), direction, path=path,
                            oblique=oblique, names=names)


def _vtk_dataset_type(path: str) -> str:
    """What a VTK file declares itself to be, read from its header (the readers only log)."""
    with open(path, "rb") as f:
        head = f.read(4096)
    if path.lower().endswith(".vti"):
        element = re.search(rb"<VTKFile\b[^>]*", head)
        if element is None:
            raise ValueError(f"path: {path} is not a readable VTK XML image (no <VTKFile> "
                             "element)")
        kind = re.search(rb'\stype="([^"]*)"', element.group(0))
        return kind.group(1).decode("ascii", "replace") if kind else ""
    lines = head.split(b"\n")
    if not lines[0].startswith(b"# vtk DataFile"):
        raise ValueError(f"path: {path} is not a readable legacy VTK file (no '# vtk DataFile' "
                         "line)")
    for line in lines[2:8]:  # after the version and title lines
        if line.upper().startswith(b"DATASET"):
            return line.split()[1].decode("ascii", "replace").upper() if line.split()[1:] else ""
    return ""


_VTK_PURPOSE = "read_volume reads VTK image data"


@file_errors('VTK image')
def read_vtk(path: PathLike, *, names, oblique) -> Volume:
    """A VTK image: `.vti` (XML ImageData) or legacy `.vtk` STRUCTURED_POINTS, as a `Volume`."""
    import_extra("vtkmodules", purpose=_VTK_PURPOSE)
    path_s = os.fspath(path)
    kind = _vtk_dataset_type(path_s)
    xml = path_s.lower().endswith(".vti")
    wanted = "ImageData" if xml else "STRUCTURED_POINTS"
    if kind != wanted:
        raise ValueError(f"path: {path} holds VTK {kind or 'data of no stated type'}; "
                         f"read_volume reads {wanted} (a regular grid)")
    if xml:
        vtk_io = import_extra("vtkmodules.vtkIOXML", purpose=_VTK_PURPOSE)
        reader = vtk_io.vtkXMLImageDataReader()
    else:
        vtk_io = import_extra("vtkmodules.vtkIOLegacy", purpose=_VTK_PURPOSE)
        reader = vtk_io.vtkStructuredPointsReader()
    numpy_support = import_extra("vtkmodules.util.numpy_support", purpose=_VTK_PURPOSE)
    reader.SetFileName(path_s)
    reader.Update()
    img = reader.GetOutput()
    if img is None or img.GetNumberOfPoints() == 0:
        raise ValueError(f"path: {path} is not a readable VTK image (no points read)")
    point_data = img.GetPointData()
    scalars = point_data.GetScalars()
    if scalars is None:
        arrays = [point_data.GetArrayName(i) for i in range(point_data.GetNumberOfArrays())]
        if len(arrays) != 1:
            raise ValueError(f"path: {path} has no active point scalars and point arrays "
                             f"{arrays}; a Volume needs one scalar point array")
        scalars = point_data.GetArray(0)
    if scalars.GetNumberOfComponents() != 1:
        raise ValueError(f"path: {path} array {scalars.GetName()!r} has "
                         f"{scalars.GetNumberOfComponents()} components; need a scalar array")
    nx, ny, nz = img.GetDimensions()
    data = np.array(numpy_support.vtk_to_numpy(scalars)).reshape(nz, ny, nx)
    matrix = img.GetDirectionMatrix()
    direction = np.array([[matrix.GetElement(r, c) for c in range(3)] for r in range(3)])
    if names is None and scalars.GetName():
        names = (scalars.GetName(),)
    return _oriented_volume(data, img.GetSpacing(), img.GetOrigin(), direction, path=path,
                            oblique=oblique, names=names)


__all__ = ["DICOM_SUFFIXES", "check_oblique", "dicom_files", "has_dicom_magic", "native",
           "read_dicom_file", "read_dicom_series", "read_metaimage", "read_nifti", "read_nrrd",
           "read_vtk", "volume_array"]
