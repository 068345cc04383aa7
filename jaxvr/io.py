"""Reading and writing images and volumes.

Images (DESIGN §1): linear-light, premultiplied RGBA, `(H, W, 4)`. `write_exr`/`read_exr` keep
them bit-exact as 32-bit float OpenEXR; `write_png` composites over a background, sRGB-encodes and
quantises to 8 bits for viewing. Every write is atomic: the file is written under a temporary name
in the target directory and moved into place with `os.replace` (`jaxvr._files.atomic_write`), so
a reader never sees half a file.

Volume readers return a `jaxvr.Volume` with arrays `(nz, ny, nx)` (x fastest in memory), integer
data converted to float32 and floating data kept in its dtype. `read_volume` is the one entry
point for volume files (DICOM series, NRRD, MetaImage, VTK, NIfTI, ...): it picks the reader by
extension and places every voxel at its world position (`_oriented_volume`). Image and raw-array
returns (`read_exr`, `read_png`) are NumPy arrays: they are file contents, not computation.
"""

from __future__ import annotations

import math
import os
import plistlib
import tarfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from jaxvr import _checks
from jaxvr._files import PathLike, atomic_write, file_errors
from jaxvr.volume import Volume

from ._volume_files import (
    DICOM_SUFFIXES,
    check_oblique,
    dicom_files,
    has_dicom_magic,
    native,
    read_dicom_file,
    read_dicom_series,
    read_metaimage,
    read_nifti,
    read_nrrd,
    read_vtk,
    volume_array,
)

__all__ = [
    "read_exr",
    "read_inv3",
    "read_netcdf",
    "read_nifti",
    "read_npy",
    "read_png",
    "read_raw",
    "read_tiff_stack",
    "read_volume",
    "srgb_encode",
    "write_exr",
    "write_png",
]


# --------------------------------------------------------------------------------------------
# helpers


def _check_rgba(rgba, name: str = "rgba") -> np.ndarray:
    arr = np.asarray(rgba)
    if arr.ndim != 3 or arr.shape[-1] != 4:
        raise ValueError(f"{name} must have shape (H, W, 4); got {arr.shape}")
    if arr.shape[0] < 1 or arr.shape[1] < 1:
        raise ValueError(f"{name} must be non-empty; got shape {arr.shape}")
    if not np.issubdtype(arr.dtype, np.floating):
        raise ValueError(f"{name} must be a floating array; got dtype {arr.dtype}")
    return arr


# --------------------------------------------------------------------------------------------
# images


def write_exr(path: PathLike, rgba) -> None:
    """Write `rgba` `(H, W, 4)` as a 32-bit float OpenEXR file (channels R, G, B, A, ZIP).

    Float32 input round-trips bit-exactly through `read_exr`; other float dtypes are rounded to
    float32. Values are written as they are (linear, premultiplied; NaN/Inf allowed).
    """
    import OpenEXR

    arr = _check_rgba(rgba).astype(np.float32, copy=False)
    channels = {c: np.ascontiguousarray(arr[..., i]) for i, c in enumerate("RGBA")}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}

    def write(tmp: str) -> None:
        with OpenEXR.File(header, channels) as f:
            f.write(tmp)

    atomic_write(path, write)


@file_errors('OpenEXR image')
def read_exr(path: PathLike) -> np.ndarray:
    """Read an OpenEXR image as float32 RGBA `(H, W, 4)` (NumPy).

    Needs channels R, G, B; a missing A is filled with 1. Half channels are widened to float32.
    """
    import OpenEXR

    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(path)
    with OpenEXR.File(path, separate_channels=True) as f:
        channels = f.channels()
        missing = [c for c in "RGB" if c not in channels]
        if missing:
            raise ValueError(
                f"path: {path} has channels {sorted(channels)}; missing {missing} (need R, G, B)"
            )
        planes = [np.asarray(channels[c].pixels, dtype=np.float32) for c in "RGB"]
        if "A" in channels:
            planes.append(np.asarray(channels["A"].pixels, dtype=np.float32))
        else:
            planes.append(np.ones_like(planes[0]))
    return np.stack(planes, axis=-1)


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """The sRGB transfer curve (IEC 61966-2-1) on linear values in [0, 1] (NumPy, same shape).

    `12.92·c` for `c <= 0.0031308`, else `1.055·c^(1/2.4) − 0.055`.
    """
    c = np.clip(np.asarray(linear, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * np.power(c, 1.0 / 2.4) - 0.055)


def write_png(path: PathLike, rgba, *, background: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
    """Write premultiplied linear `rgba` `(H, W, 4)` as an 8-bit sRGB RGB PNG.

    The image is composited over the opaque linear `background` colour (`C + (1 − A)·bg`),
    clipped to [0, 1], sRGB-encoded (`srgb_encode`) and rounded to `round(255·v)`.
    Non-finite pixels are an error (a PNG cannot hold them).
    """
    import imageio.v3 as iio

    arr = _check_rgba(rgba).astype(np.float64)
    bg = np.asarray(background, dtype=np.float64)
    if bg.shape != (3,) or not np.all(np.isfinite(bg)) or np.any(bg < 0) or np.any(bg > 1):
        raise ValueError(f"background must be 3 linear values in [0, 1]; got {background!r}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"rgba contains {int(np.sum(~np.isfinite(arr)))} non-finite values")
    rgb = arr[..., :3] + (1.0 - arr[..., 3:4]) * bg
    out = np.round(255.0 * srgb_encode(rgb)).astype(np.uint8)
    atomic_write(path, lambda tmp: iio.imwrite(tmp, out, extension=".png"))


@file_errors('PNG image')
def read_png(path: PathLike) -> np.ndarray:
    """Read a PNG as stored: `uint8` `(H, W, C)` (C = 3 or 4; greyscale gives `(H, W, 1)`)."""
    import imageio.v3 as iio

    path = os.fspath(path)
    with open(path, "rb") as f:  # imageio leaves a foreign file open when it fails on it
        if f.read(8) != b"\x89PNG\r\n\x1a\n":
            raise ValueError(f"{path} is not a readable PNG image (no PNG signature)")
    img = np.asarray(iio.imread(path, extension=".png"))
    return img[..., None] if img.ndim == 2 else img


# --------------------------------------------------------------------------------------------
# volumes


@file_errors('.npy array')
def read_npy(
    path: PathLike,
    *,
    spacing: Sequence[float] = (1.0, 1.0, 1.0),
    origin: Sequence[float] = (0.0, 0.0, 0.0),
    names: Sequence[str] | None = None,
) -> Volume:
    """Read a `.npy` array `(nz, ny, nx)` or `(F, nz, ny, nx)` as a `Volume`."""
    arr = np.load(os.fspath(path), allow_pickle=False)
    return Volume(volume_array(arr, "path"), spacing=spacing, origin=origin, names=names)


_BYTE_ORDERS = {"little": "<", "big": ">", "native": "="}


def read_raw(
    path: PathLike,
    *,
    shape: Sequence[int],
    dtype,
    spacing: Sequence[float] = (1.0, 1.0, 1.0),
    origin: Sequence[float] = (0.0, 0.0, 0.0),
    byte_order: str = "little",
    offset: int = 0,
    names: Sequence[str] | None = None,
) -> Volume:
    """Read a headerless raw volume of `shape` `(nz, ny, nx)` (x fastest) as a `Volume`.

    `dtype` is the stored element type, `byte_order` one of `"little"`, `"big"`, `"native"`,
    `offset` a number of header bytes to skip. The file must hold exactly
    `offset + nz·ny·nx·itemsize` bytes.
    """
    try:
        shape = tuple(_checks.count(s, "shape entries") for s in shape)
    except TypeError:
        raise ValueError(f"shape must be 3 positive sizes (nz, ny, nx); got {shape!r}") from None
    if len(shape) != 3:
        raise ValueError(f"shape must be 3 positive sizes (nz, ny, nx); got {shape}")
    offset = _checks.count(offset, "offset", minimum=0)
    try:
        np.dtype(dtype)
    except TypeError:
        raise ValueError(f"dtype must be a NumPy dtype, got {dtype!r}") from None
    if byte_order not in _BYTE_ORDERS:
        raise ValueError(f"byte_order must be one of {sorted(_BYTE_ORDERS)}; got {byte_order!r}")
    dt = np.dtype(dtype).newbyteorder(_BYTE_ORDERS[byte_order])
    expected = int(offset) + math.prod(shape) * dt.itemsize
    path = os.fspath(path)
    actual = os.path.getsize(path)
    if actual != expected:
        raise ValueError(
            f"raw file {path} has {actual} bytes but shape {shape}, dtype {np.dtype(dtype)} and "
            f"offset {offset} need {expected} bytes"
        )
    arr = np.fromfile(path, dtype=dt, offset=int(offset)).reshape(shape)
    return Volume(volume_array(arr, "path"), spacing=spacing, origin=origin, names=names)


@file_errors('TIFF volume')
def read_tiff_stack(
    path_or_paths: PathLike | Sequence[PathLike],
    *,
    spacing: Sequence[float] = (1.0, 1.0, 1.0),
    origin: Sequence[float] = (0.0, 0.0, 0.0),
    names: Sequence[str] | None = None,
) -> Volume:
    """Read a TIFF volume as a `Volume` `(nz, ny, nx)`.

    `path_or_paths` is a multi-page TIFF (one page per z slice), a directory (its `*.tif` /
    `*.tiff` files in name order, one slice each) or a sequence of single-slice files in z order.
    Slices must be greyscale and of one shape.
    """
    import tifffile

    if isinstance(path_or_paths, (str, os.PathLike)) and os.path.isdir(path_or_paths):
        d = Path(path_or_paths)
        files = sorted(p for p in d.iterdir() if p.suffix.lower() in (".tif", ".tiff"))
        if not files:
            raise ValueError(f"path_or_paths: no .tif/.tiff files in directory {d}")
        path_or_paths = files
    if isinstance(path_or_paths, (str, os.PathLike)):
        with tifffile.TiffFile(os.fspath(path_or_paths)) as tif:
            channels = tif.pages[0].samplesperpixel
            arr = np.asarray(tif.asarray())
        if channels > 1:  # an RGB page reads as (ny, nx, 3): not 3 slices of a volume
            raise ValueError(f"path_or_paths: {os.fspath(path_or_paths)} has {channels}-channel "
                             f"(colour) pages; a TIFF volume needs greyscale slices")
    else:
        slices = [np.asarray(tifffile.imread(os.fspath(p))) for p in path_or_paths]
        if not slices:
            raise ValueError("path_or_paths: empty sequence of files")
        for idx, s in enumerate(slices):
            if s.ndim != 2 or s.shape != slices[0].shape:
                raise ValueError(
                    f"path_or_paths[{idx}] has shape {s.shape}; every slice must be a 2-D "
                    f"greyscale image of shape {slices[0].shape}"
                )
        arr = np.stack(slices)
    if arr.ndim != 3:
        raise ValueError(
            f"path_or_paths: a TIFF volume must be (nz, ny, nx) greyscale; got shape {arr.shape}"
        )
    return Volume(volume_array(arr, "path_or_paths"), spacing=spacing, origin=origin, names=names)


@file_errors('InVesalius 3 project')
def read_inv3(path: PathLike, *, names: Sequence[str] | None = None) -> Volume:
    """Read an InVesalius 3 project (`.inv3`, a gzip tar) as a one-field `Volume`.

    `main.plist` gives the matrix file, its dtype, its shape `(nz, ny, nx)` and the spacing
    `(sx, sy, sz)`; the matrix is raw little-endian (int16 Hounsfield units for CT). Values
    become float32, origin is (0, 0, 0). The default name is the modality (e.g. `"ct"`).
    """
    path = os.fspath(path)
    with tarfile.open(path, "r:gz") as tar:
        members = {os.path.basename(m.name): m for m in tar.getmembers() if m.isfile()}
        if "main.plist" not in members:
            raise ValueError(f"path: {path} has no main.plist; not an InVesalius 3 project")
        main = plistlib.loads(tar.extractfile(members["main.plist"]).read())
        try:
            matrix = main["matrix"]
            filename, shape = matrix["filename"], tuple(int(s) for s in matrix["shape"])
            dtype = np.dtype(matrix["dtype"]).newbyteorder("<")
            spacing = tuple(float(s) for s in main["spacing"])
        except KeyError as e:
            raise ValueError(f"path: {path} main.plist lacks key {e}") from e
        if filename not in members:
            raise ValueError(f"path: {path} main.plist names {filename!r}, which is missing")
        raw = tar.extractfile(members[filename]).read()
    expected = math.prod(shape) * dtype.itemsize
    if len(raw) != expected:
        raise ValueError(
            f"path: {path} {filename} has {len(raw)} bytes; shape {shape} of {dtype} needs "
            f"{expected}"
        )
    arr = np.frombuffer(raw, dtype=dtype).reshape(shape)
    if names is None:
        names = (str(main.get("modality", "value")).lower() or "value",)
    return Volume(volume_array(arr, "path"), spacing=spacing, names=names)


@file_errors('netCDF-3 file')
def read_netcdf(
    path: PathLike,
    variable: str,
    *,
    spacing: Sequence[float] = (1.0, 1.0, 1.0),
    origin: Sequence[float] = (0.0, 0.0, 0.0),
    fill_value: float | None = None,
) -> Volume:
    """Read one variable of a netCDF-3 file (`scipy.io.netcdf_file`) as a `Volume`.

    The variable must be 3-D `(nz, ny, nx)` (e.g. level, latitude, longitude) or 4-D with a
    leading axis of length 1 (a single time step), which is squeezed. `scale_factor` and
    `add_offset` are applied. Cells equal to `_FillValue`/`missing_value` are replaced with
    `fill_value`, which must then be given. The grid is the index grid scaled by `spacing`
    (netCDF coordinate variables may be non-uniform and are not used). Named after `variable`.
    """
    from scipy.io import netcdf_file

    if not isinstance(variable, str):
        raise ValueError(f"variable must be a variable's name (str), got {variable!r}")

    with netcdf_file(os.fspath(path), "r", mmap=False) as f:
        if variable not in f.variables:
            raise ValueError(
                f"variable {variable!r} is not in {path}; it has {sorted(f.variables)}"
            )
        var = f.variables[variable]
        data = native(np.array(var.data))
        attrs = dict(var._attributes)
    if data.ndim == 4 and data.shape[0] == 1:
        data = data[0]
    if data.ndim != 3:
        raise ValueError(
            f"variable {variable!r} has shape {data.shape}; need (nz, ny, nx) or (1, nz, ny, nx)"
        )
    missing = np.zeros(data.shape, dtype=bool)
    for key in ("_FillValue", "missing_value"):
        if key in attrs:
            missing |= data == np.asarray(attrs[key]).astype(data.dtype)
    data = volume_array(data, "variable")
    if "scale_factor" in attrs or "add_offset" in attrs:
        scale = float(np.asarray(attrs.get("scale_factor", 1.0)))
        offset = float(np.asarray(attrs.get("add_offset", 0.0)))
        data = (data * scale + offset).astype(data.dtype)
    if missing.any():
        if fill_value is None:
            raise ValueError(
                f"variable {variable!r} has {int(missing.sum())} missing cells; pass fill_value="
            )
        data = np.where(missing, np.asarray(fill_value, dtype=data.dtype), data)
    return Volume(data, spacing=spacing, origin=origin, names=(variable,))


# --------------------------------------------------------------------------------------------
# volume files with their own geometry: one entry point, `read_volume`
#
# A `Volume` has no direction matrix: voxel (k, j, i) sits at origin + (i·sx, j·sy, k·sz). A file
# whose index axes run along the world axes (a signed permutation) is therefore transposed and
# flipped so that the Volume's axes are the world axes with positive spacing (`_oriented_volume`,
# the one place for this rule); an oblique file is an error unless `oblique="nearest"`.


# DICOM ---------------------------------------------------------------------------------------


# NRRD, MetaImage, VTK --------------------------------------------------------------------------


# the entry point ------------------------------------------------------------------------------

_READERS = {
    ".nii": "nifti", ".nii.gz": "nifti",
    ".nrrd": "nrrd", ".nhdr": "nrrd",
    ".mha": "metaimage", ".mhd": "metaimage",
    ".vti": "vtk", ".vtk": "vtk",
    **{s: "dicom" for s in DICOM_SUFFIXES},
    ".npy": "npy", ".inv3": "inv3", ".tif": "tiff", ".tiff": "tiff",
}
_NEEDS_ARGUMENTS = {
    ".nc": "a netCDF file holds several variables: call jaxvr.io.read_netcdf(path, variable, "
           "spacing=...)",
    ".raw": "a headerless raw file needs its shape and dtype: call jaxvr.io.read_raw(path, "
            "shape=(nz, ny, nx), dtype=..., spacing=...)",
    ".exr": "an EXR file is an image: call jaxvr.io.read_exr",
    ".png": "a PNG file is an image: call jaxvr.io.read_png",
}
for _s in (".zraw", ".img", ".dat", ".bin"):
    _NEEDS_ARGUMENTS[_s] = _NEEDS_ARGUMENTS[".raw"]


def _suffix(path: str) -> str:
    lower = path.lower()
    return ".nii.gz" if lower.endswith(".nii.gz") else os.path.splitext(lower)[1]


def read_volume(
    path: PathLike,
    *,
    names: Sequence[str] | None = None,
    oblique: str = "error",
) -> Volume:
    """Read a volume file as a `Volume` with arrays `(nz, ny, nx)`, choosing the reader by the
    file's extension; a directory is a DICOM series.

    - a folder of DICOM slices (`.dcm`, or files with a DICM preamble): pydicom, extra
      `jaxvr[dicom]`;
    - `.nrrd`, `.nhdr` (+ detached raw/gz): pynrrd, `jaxvr[nrrd]`;
    - `.mha`, `.mhd` (+ raw/zraw): SimpleITK, `jaxvr[itk]`;
    - `.vti` (XML ImageData), `.vtk` (legacy STRUCTURED_POINTS): vtk, `jaxvr[vtk]`;
    - `.nii`, `.nii.gz`: `read_nifti` (nibabel, a core dependency);
    - `.npy`, `.inv3`, `.tif`/`.tiff` and a folder of TIFF slices: `read_npy`, `read_inv3`,
      `read_tiff_stack` (these store no geometry, or only a spacing: see each reader).

    `.nc` and headerless raw files need arguments (a variable; a shape and dtype): for them a
    `ValueError` names the reader to call (`read_netcdf`, `read_raw`). A missing extra raises
    `ImportError` naming it; a corrupt file raises `ValueError` naming the path.

    Geometry: every voxel lands at its world position in the file's own physical frame as
    stored, in one world frame for all formats, ITK's physical (LPS) frame: DICOM patient
    coordinates (LPS), ITK/MetaImage (LPS), NRRD (LPS; a file in an RAS or LAS `space` is
    converted to LPS, as ITK reads it), NIfTI (its affine's RAS frame, sform else qform,
    converted to LPS by negating x and y, as ITK reads it), VTK the frame its origin, spacing
    and direction matrix (VTK >= 9) are in. A volume saved by ITK in any of these formats
    reads back at the same positions. A
    `Volume` has no rotation, so index axes that run along world axes (a signed permutation of
    them, to 0.01°) are transposed and flipped: Volume x, y, z are world x, y, z, spacing is
    positive, and `origin` is the world position of voxel `(0, 0, 0)`. An oblique file raises a
    `ValueError` giving the angles to the nearest axes (`oblique="error"`, the default), or,
    with `oblique="nearest"`, is snapped to those axes: voxel index (0, 0, 0) keeps its world
    position and the rotation about it is dropped (positions elsewhere are then off by up to
    distance × angle) — explicitly, without a warning.

    DICOM: slices are sorted by their `ImagePositionPatient` projected on the slice normal
    (from `ImageOrientationPatient`); the slice spacing comes from those positions (not
    `SliceThickness`), the in-plane spacing from `PixelSpacing`; `RescaleSlope` and
    `RescaleIntercept` are applied per slice. A folder mixing series (`SeriesInstanceUID`),
    slices without positions, uneven slice gaps, a sheared stack or a single slice is a
    `ValueError`. Multi-frame files are not read. The default name is the modality (`"ct"`).
    VTK: the active point scalars (or the one point array), named after the array.

    Integer data become float32, floating data keep their dtype. `names` overrides the field
    name (one field).
    """
    check_oblique(oblique)
    p = os.fspath(path)
    if not os.path.exists(p):
        raise FileNotFoundError(f"path: {p} does not exist")
    if os.path.isdir(p):
        folder = Path(p)
        if dicom_files(folder):
            return read_dicom_series(p, names=names, oblique=oblique)
        if any(f.suffix.lower() in (".tif", ".tiff") for f in folder.iterdir()):
            return read_tiff_stack(p, names=names)
        raise ValueError(f"path: folder {p} holds no DICOM files ({'/'.join(DICOM_SUFFIXES)} "
                         "or with a DICM preamble) and no TIFF slices")
    suffix = _suffix(p)
    kind = _READERS.get(suffix)
    if kind is None and suffix == "" and has_dicom_magic(Path(p)):
        kind = "dicom"
    if kind is None:
        if suffix in _NEEDS_ARGUMENTS:
            raise ValueError(f"path: {p}: {_NEEDS_ARGUMENTS[suffix]}")
        known = sorted({*_READERS, *_NEEDS_ARGUMENTS})
        raise ValueError(f"path: {p} has an unknown volume extension {suffix or '(none)'!r}; "
                         f"read_volume knows {', '.join(known)} and DICOM folders")
    if kind == "npy":
        return read_npy(p, names=names)
    if kind == "inv3":
        return read_inv3(p, names=names)
    if kind == "tiff":
        return read_tiff_stack(p, names=names)
    read = {"nifti": read_nifti, "nrrd": read_nrrd, "metaimage": read_metaimage,
            "vtk": read_vtk, "dicom": read_dicom_file}[kind]
    return read(p, names=names, oblique=oblique)
