"""Reading and writing images and volumes.

Images (DESIGN §1): linear-light, premultiplied RGBA, `(H, W, 4)`. `write_exr`/`read_exr` keep
them bit-exact as 32-bit float OpenEXR; `write_png` composites over a background, sRGB-encodes and
quantises to 8 bits for viewing. Every write is atomic: the file is written under a temporary name
in the target directory and moved into place with `os.replace`, so a reader never sees half a file.

Volume readers return a `jaxvr.Volume` with arrays `(nz, ny, nx)` (x fastest in memory), integer
data converted to float32 and floating data kept in its dtype. Image and raw-array returns
(`read_exr`, `read_png`) are NumPy arrays: they are file contents, not computation.
"""

from __future__ import annotations

import functools
import gzip
import inspect
import math
import os
import plistlib
import tarfile
import traceback
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from jaxvr import _checks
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
    "srgb_encode",
    "write_exr",
    "write_png",
]

PathLike = str | os.PathLike


# --------------------------------------------------------------------------------------------
# helpers


_PASS_THROUGH = (FileNotFoundError, IsADirectoryError, PermissionError, ImportError)
_JAXVR_DIR = os.path.dirname(os.path.abspath(__file__))


def _file_errors(kind: str):
    """Decorate a reader: what its libraries raise on a file that is not a readable `kind`
    (a corrupt or foreign file) becomes a `ValueError` naming the path; missing files,
    permissions and the reader's own `ValueError`s pass unchanged."""
    def wrap(read):
        arg = next(iter(inspect.signature(read).parameters))

        @functools.wraps(read)
        def reader(path, *args, **kwargs):
            try:
                return read(path, *args, **kwargs)
            except _PASS_THROUGH:
                raise
            except Exception as err:
                tb = traceback.extract_tb(err.__traceback__)
                if isinstance(err, ValueError) and os.path.dirname(
                        os.path.abspath(tb[-1].filename)) == _JAXVR_DIR:
                    raise  # ours, naming the argument already
                where = os.fspath(path) if isinstance(path, (str, os.PathLike)) else "the files"
                raise ValueError(f"{arg}: {where} is not a readable {kind} "
                                 f"({type(err).__name__}: {err})") from err
        return reader
    return wrap


def _atomic_write(path: PathLike, write: Callable[[str], None]) -> None:
    """Call `write(tmp)` on a temporary name next to `path`, then move it onto `path`."""
    path = os.fspath(path)
    directory, base = os.path.split(os.path.abspath(path))
    if not os.path.isdir(directory):
        raise FileNotFoundError(f"path: the directory {directory} of {path} does not exist")
    tmp = os.path.join(directory, f".{base}.{uuid.uuid4().hex}.tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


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

    _atomic_write(path, write)


@_file_errors('OpenEXR image')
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
    _atomic_write(path, lambda tmp: iio.imwrite(tmp, out, extension=".png"))


@_file_errors('PNG image')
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


@_file_errors('.npy array')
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


@_file_errors('TIFF volume')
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


@_file_errors('NIfTI image')
def read_nifti(
    path: PathLike,
    *,
    origin: Sequence[float] = (0.0, 0.0, 0.0),
    names: Sequence[str] | None = None,
) -> Volume:
    """Read a NIfTI-1/2 file (`.nii`, `.nii.gz`) with nibabel as a `Volume` `(nz, ny, nx)`.

    The grid is the file's voxel index grid: array axis order (x, y, z) becomes (nz, ny, nx),
    the spacing is the header's voxel size (`pixdim[1:4]`), and the affine (orientation, offset)
    is not applied; `origin` places voxel (0, 0, 0). A 4-D file must have one time point.
    Scaled data (`scl_slope`) and integers become float32. Needs the optional `nibabel`
    (`pip install nibabel`, or `pip install jaxvr[nifti]`).
    """
    try:
        import nibabel
    except ImportError as e:
        raise ImportError(
            "read_nifti needs nibabel: pip install nibabel (or pip install 'jaxvr[nifti]')"
        ) from e
    img = nibabel.load(os.fspath(path))
    data = np.asanyarray(img.dataobj)
    stored = np.dtype(img.get_data_dtype())
    if data.dtype != stored:  # scaled data: nibabel returns float64
        data = data.astype(np.float64 if stored == np.float64 else np.float32)
    zooms = tuple(float(z) for z in img.header.get_zooms()[:3])
    return _nifti_volume(data, zooms, path, origin=origin, names=names)


def _nifti_volume(data, zooms, path, *, origin, names) -> Volume:
    data = np.asarray(data)
    while data.ndim > 3 and data.shape[-1] == 1:
        data = data[..., 0]
    if data.ndim != 3:
        raise ValueError(f"path: {path} holds a {data.ndim}-D image {data.shape}; need 3-D")
    arr = np.ascontiguousarray(np.transpose(data, (2, 1, 0)))
    return Volume(_volume_array(arr, "path"), spacing=zooms, origin=origin, names=names)


_NIFTI_DTYPES = {
    2: "u1",
    4: "i2",
    8: "i4",
    16: "f4",
    64: "f8",
    256: "i1",
    512: "u2",
    768: "u4",
    1024: "i8",
    1280: "u8",
}


def _read_nifti1_minimal(
    path: PathLike,
    *,
    origin: Sequence[float] = (0.0, 0.0, 0.0),
    names: Sequence[str] | None = None,
) -> Volume:
    """A small NIfTI-1 reader (single file `.nii` or `.nii.gz`, scalar voxels) without nibabel.

    Same conventions as `read_nifti`: index grid, `pixdim[1:4]` spacing, affine not applied.
    """
    path = os.fspath(path)
    opener = gzip.open if path.endswith(".gz") else open
    with opener(path, "rb") as f:
        raw = f.read()
    if len(raw) < 348:
        raise ValueError(f"path: {path} is too short to be NIfTI-1 ({len(raw)} bytes)")
    for endian in "<>":
        if np.frombuffer(raw, dtype=f"{endian}i4", count=1)[0] == 348:
            break
    else:
        raise ValueError(f"path: {path} is not a NIfTI-1 file (sizeof_hdr != 348)")
    if raw[344:347] not in (b"n+1", b"ni1"):
        raise ValueError(f"path: {path} lacks the NIfTI-1 magic (got {raw[344:348]!r})")
    if raw[344:347] == b"ni1":
        raise ValueError(f"path: {path} is a two-file (.hdr/.img) NIfTI; use read_nifti")
    dim = np.frombuffer(raw, dtype=f"{endian}i2", count=8, offset=40)
    datatype = int(np.frombuffer(raw, dtype=f"{endian}i2", count=1, offset=70)[0])
    pixdim = np.frombuffer(raw, dtype=f"{endian}f4", count=8, offset=76)
    vox_offset = int(np.frombuffer(raw, dtype=f"{endian}f4", count=1, offset=108)[0])
    slope, inter = (float(v) for v in np.frombuffer(raw, dtype=f"{endian}f4", count=2, offset=112))
    if datatype not in _NIFTI_DTYPES:
        raise ValueError(f"path: {path} has NIfTI datatype {datatype}, not a supported scalar")
    ndim = int(dim[0])
    shape_xyz = tuple(int(d) for d in dim[1 : 1 + ndim])
    dt = np.dtype(_NIFTI_DTYPES[datatype]).newbyteorder(endian)
    count = math.prod(shape_xyz)
    if len(raw) < vox_offset + count * dt.itemsize:
        raise ValueError(
            f"path: {path} has {len(raw)} bytes; header needs {vox_offset + count * dt.itemsize}"
        )
    data = np.frombuffer(raw, dtype=dt, count=count, offset=vox_offset)
    data = _native(data.reshape(shape_xyz, order="F"))
    if slope != 0.0 and math.isfinite(slope) and (slope, inter) != (1.0, 0.0):
        out = np.float64 if data.dtype == np.float64 else np.float32
        data = (data.astype(np.float64) * slope + inter).astype(out)
    zooms = tuple(float(abs(p)) for p in pixdim[1:4])
    return _nifti_volume(data, zooms, path, origin=origin, names=names)


@_file_errors('InVesalius 3 project')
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


@_file_errors('netCDF-3 file')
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
