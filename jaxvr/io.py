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
import re
import tarfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from jaxvr import _checks
from jaxvr._files import atomic_write, file_errors, import_extra
from jaxvr.volume import Volume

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

PathLike = str | os.PathLike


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


def _native(arr: np.ndarray) -> np.ndarray:
    """`arr` in native byte order (JAX refuses non-native arrays)."""
    if arr.dtype.byteorder not in ("=", "|"):
        arr = arr.astype(arr.dtype.newbyteorder("="))
    return arr


def _volume_array(arr: np.ndarray, name: str) -> np.ndarray:
    """`arr` as native-order float: integer -> float32, float kept; error for other kinds."""
    arr = _native(np.asarray(arr))
    if np.issubdtype(arr.dtype, np.floating):
        return arr
    if np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.bool_):
        return arr.astype(np.float32)
    raise ValueError(f"{name}: unsupported data type {arr.dtype}")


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
    return Volume(_volume_array(arr, "path"), spacing=spacing, origin=origin, names=names)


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
    return Volume(_volume_array(arr, "path"), spacing=spacing, origin=origin, names=names)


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
        arr = np.asarray(tifffile.imread(os.fspath(path_or_paths)))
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
    return Volume(_volume_array(arr, "path_or_paths"), spacing=spacing, origin=origin, names=names)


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
    return Volume(_volume_array(arr, "path"), spacing=spacing, names=names)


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
        data = _native(np.array(var.data))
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
    data = _volume_array(data, "variable")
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


def _check_oblique(oblique) -> str:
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
    return Volume(_volume_array(arr, "path"), spacing=tuple(s[axis_of_world]),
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

    _check_oblique(oblique)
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


# DICOM ---------------------------------------------------------------------------------------

_DICOM_SUFFIXES = (".dcm", ".dicom", ".dic", ".ima")
# Slice gaps may differ by this fraction of the mean gap (scanners write positions rounded to
# decimal strings); a missing slice (twice the gap) is far outside it.
_SLICE_GAP_RTOL = 0.01


def _has_dicom_magic(path: Path) -> bool:
    try:
        with open(path, "rb") as f:
            head = f.read(132)
    except OSError:
        return False
    return len(head) == 132 and head[128:] == b"DICM"


def _dicom_files(folder: Path) -> list[Path]:
    """The files of `folder` that are DICOM by extension or by their `DICM` preamble."""
    out = []
    for p in sorted(folder.iterdir()):
        if p.name.startswith(".") or p.name.upper() == "DICOMDIR" or not p.is_file():
            continue
        if p.suffix.lower() in _DICOM_SUFFIXES or _has_dicom_magic(p):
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
def _read_dicom_series(path: PathLike, *, names, oblique) -> Volume:
    """A folder holding one DICOM series of single-frame slices, as a `Volume`."""
    pydicom = import_extra("pydicom", purpose="read_volume reads DICOM")
    folder = Path(path)
    files = _dicom_files(folder)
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
                         f"{'/'.join(_DICOM_SUFFIXES)} and files with a DICM preamble)")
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
def _read_dicom_file(path: PathLike, *, names, oblique) -> Volume:
    """One DICOM file: a single-frame slice is 2-D, so this says to read its folder."""
    pydicom = import_extra("pydicom", purpose="read_volume reads DICOM")
    ds = pydicom.dcmread(os.fspath(path), stop_before_pixels=True)
    frames = int(ds.get("NumberOfFrames", 1) or 1)
    if frames > 1:
        raise ValueError(f"path: {path} is a multi-frame DICOM file ({frames} frames), which "
                         "read_volume does not read yet; export it as a series of slices")
    raise ValueError(f"path: {path} is a single 2-D DICOM slice; pass the folder holding its "
                     f"series: read_volume({os.path.dirname(os.path.abspath(path))!r})")


# NRRD, MetaImage, VTK --------------------------------------------------------------------------

# NRRD spaces whose axes differ from LPS by a sign: read into LPS, as ITK and DICOM store.
_NRRD_TO_LPS = {
    "right-anterior-superior": _RAS_TO_LPS,
    "ras": _RAS_TO_LPS,
    "left-anterior-superior": (1.0, -1.0, 1.0),
    "las": (1.0, -1.0, 1.0),
}


@file_errors('NRRD file')
def _read_nrrd(path: PathLike, *, names, oblique) -> Volume:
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
def _read_metaimage(path: PathLike, *, names, oblique) -> Volume:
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
def _read_vtk(path: PathLike, *, names, oblique) -> Volume:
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


# the entry point ------------------------------------------------------------------------------

_READERS = {
    ".nii": "nifti", ".nii.gz": "nifti",
    ".nrrd": "nrrd", ".nhdr": "nrrd",
    ".mha": "metaimage", ".mhd": "metaimage",
    ".vti": "vtk", ".vtk": "vtk",
    **{s: "dicom" for s in _DICOM_SUFFIXES},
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
    _check_oblique(oblique)
    p = os.fspath(path)
    if not os.path.exists(p):
        raise FileNotFoundError(f"path: {p} does not exist")
    if os.path.isdir(p):
        folder = Path(p)
        if _dicom_files(folder):
            return _read_dicom_series(p, names=names, oblique=oblique)
        if any(f.suffix.lower() in (".tif", ".tiff") for f in folder.iterdir()):
            return read_tiff_stack(p, names=names)
        raise ValueError(f"path: folder {p} holds no DICOM files ({'/'.join(_DICOM_SUFFIXES)} "
                         "or with a DICM preamble) and no TIFF slices")
    suffix = _suffix(p)
    kind = _READERS.get(suffix)
    if kind is None and suffix == "" and _has_dicom_magic(Path(p)):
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
    read = {"nifti": read_nifti, "nrrd": _read_nrrd, "metaimage": _read_metaimage,
            "vtk": _read_vtk, "dicom": _read_dicom_file}[kind]
    return read(p, names=names, oblique=oblique)
