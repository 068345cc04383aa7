"""Reference views: a user's images and the cameras that took them, ready for `jaxvr.fit`.

Two camera-file conventions are read into one batched `jaxvr.Camera` (`stack_cameras`) plus
the image file names, and written back from jaxvr cameras:

- **VTK / ParaView** (`read_vtk_cameras`, `write_vtk_cameras`, `vtk_camera_entry`): a JSON file,
  a list of entries or `{"cameras": [...]}`, one entry per image::

      {"image": "view0.png", "position": [x, y, z], "focal_point": [x, y, z],
       "view_up": [x, y, z], "view_angle": 30.0, "image_size": [W, H]}

  `image_size` is VTK's order, **width first** (`vtkRenderWindow.GetSize()`), unlike jaxvr's
  `(H, W)`. `view_angle` is in degrees and vertical (VTK's default), horizontal where
  `"use_horizontal_view_angle": true`; `"parallel_projection": true` with `"parallel_scale"` (half
  the viewport *height* in world units, whatever `use_horizontal_view_angle` says, as in VTK)
  gives an orthographic camera. Defaults are VTK's: view angle 30, parallel scale 1, view up
  `(0, 1, 0)`. `"window_center"`, if given, must be `(0, 0)` (jaxvr cameras are centred).
  Other keys (`clipping_range`, ...) are ignored: jaxvr renders the whole volume.
  Mapping: `eye = position`, `forward = (focal_point - position) / |...|`, `right = forward x
  view_up` normalised, `up = right x forward` (VTK orthogonalises its view up the same way);
  perspective `pixel_size = 2 tan(view_angle / 2) / H` (`/ W` for a horizontal angle),
  parallel `pixel_size = 2 parallel_scale / H`. VTK's viewport maps pixel centres to
  `(col + 1/2) / W` across the image like jaxvr (`jaxvr.camera`), with row 0 at the *bottom*
  of its framebuffer; images saved from VTK (`vtkPNGWriter`, ParaView screenshots) are stored
  top row first, as jaxvr's images are. Verified in tests/test_views.py: a blob rendered by
  `vtkGPUVolumeRayCastMapper` and by `jaxvr.render` under one camera lines up to a fraction of
  a pixel (perspective, horizontal view angle and parallel projection, non-square images).
- **transforms.json** of NeRF / instant-ngp / nerfstudio (`read_transforms_json`,
  `write_transforms_json`): `frames[i].transform_matrix` is the 4x4 camera-to-world matrix
  with OpenGL axes (columns: camera `+x` right, `+y` up, `+z` backwards, position), so
  `right = M[:3, 0]`, `up = M[:3, 1]`, `forward = -M[:3, 2]`, `eye = M[:3, 3]`. Intrinsics:
  `fl_x` (pixels: `pixel_size = 1 / fl_x`), else `camera_angle_x` (horizontal FOV in radians:
  `pixel_size = 2 tan(camera_angle_x / 2) / W`), else `camera_angle_y` (`/ H`); `w`, `h` give the
  image size (else it comes from the first image). Keys in a frame override the top level's.
  jaxvr cameras are centred square-pixel pinholes: `fl_x != fl_y`, FOVs that disagree, a
  principal point `cx, cy` off the image centre `(W/2, H/2)`, lens distortion (`k1`, `p1`,
  ...) or a fisheye model are a `ValueError`. instant-ngp's `scale`/`offset`/`aabb_scale` are
  its own normalisation of the scene and are ignored (the poses are taken in world units).
  `file_path` is relative to the json's directory, possibly without extension (then `.png`,
  then `.exr` is tried).

Images (`read_images`) become premultiplied linear RGBA float32 `(N, H, W, 4)` (DESIGN §1):
PNG 8/16-bit grey, grey+alpha, RGB, RGBA (PNG alpha is straight: colours are decoded, then
multiplied by alpha) and OpenEXR (linear and premultiplied by the format's convention). A PNG's
colours are `encoding="srgb"` (decode the sRGB curve: jaxvr's own `write_png` and most painted
images) or `"linear"` (taken as stored: VTK and ParaView screenshots, which hold the
framebuffer without gamma encoding); `ENCODINGS` lists them. PNG colour-space chunks (`gAMA`,
`sRGB`, `iCCP`) are not read: `encoding` decides.

`load_views` puts both together into `Views`, checking counts, sizes, files, and (given the
volume) that every camera sees some of it; `Views.fit_kwargs()` is what `jaxvr.fit` takes.
"""

from __future__ import annotations

import json
import math
import os
import struct
import zlib
from collections.abc import Sequence
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from jaxvr import _checks
from jaxvr._files import file_errors, write_json
from jaxvr.camera import Camera, stack_cameras
from jaxvr.io import read_exr, read_png
from jaxvr.volume import Volume

__all__ = [
    "CAMERA_FORMATS",
    "ENCODINGS",
    "IMAGE_EXTENSIONS",
    "Views",
    "load_views",
    "read_cameras",
    "read_images",
    "read_transforms_json",
    "read_vtk_cameras",
    "srgb_decode",
    "vtk_camera_entry",
    "write_transforms_json",
    "write_vtk_cameras",
]

PathLike = str | os.PathLike

ENCODINGS = ("srgb", "linear")  # how a PNG's colour values relate to linear light
IMAGE_EXTENSIONS = (".png", ".exr")  # tried in this order for a name without extension
CAMERA_FORMATS = ("vtk", "transforms")

_CENTRE_TOL = 0.01  # pixels a principal point may be off the image centre
_INTRINSICS_RTOL = 1e-4  # relative disagreement allowed between two ways of giving the FOV
_DISTORTION = ("k1", "k2", "k3", "k4", "k5", "k6", "p1", "p2")


# --------------------------------------------------------------------------------------------
# small helpers


def srgb_decode(encoded) -> np.ndarray:
    """The inverse sRGB curve (IEC 61966-2-1) on encoded values in [0, 1] (NumPy float64,
    same shape): `c / 12.92` for `c <= 0.04045`, else `((c + 0.055) / 1.055)^2.4`. Inverts
    `jaxvr.io.srgb_encode`."""
    c = np.clip(np.asarray(encoded, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.04045, c / 12.92, np.power((c + 0.055) / 1.055, 2.4))


def _check_encoding(encoding) -> str:
    if encoding not in ENCODINGS:
        raise ValueError(f"encoding must be one of {ENCODINGS}, got {encoding!r}")
    return encoding


def _vec(entry: dict, key: str, where: str, default=None) -> np.ndarray:
    if key not in entry:
        if default is None:
            raise ValueError(f"{where} lacks {key!r}")
        return np.asarray(default, np.float64)
    try:
        v = np.asarray(entry[key], dtype=np.float64)
    except (TypeError, ValueError):
        v = None
    if v is None or v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{where}: {key} must be 3 finite numbers, got {entry[key]!r}")
    return v


def _number(entry: dict, key: str, where: str, default=None, *, positive=True) -> float:
    if key not in entry:
        if default is None:
            raise ValueError(f"{where} lacks {key!r}")
        return float(default)
    x = entry[key]
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) \
            or (positive and x <= 0):
        raise ValueError(f"{where}: {key} must be a finite{' positive' if positive else ''} "
                         f"number, got {x!r}")
    return float(x)


def _flag(entry: dict, key: str, where: str) -> bool:
    x = entry.get(key, False)
    if isinstance(x, (bool, int)) and x in (0, 1):
        return bool(x)
    raise ValueError(f"{where}: {key} must be true or false, got {x!r}")


def _make_camera(eye, forward, up, pixel_size, image_size, projection, where, dtype) -> Camera:
    """One `Camera` from float64 `eye`, `forward`, approximate `up` `(3,)` (orthogonalised)."""
    n = np.linalg.norm(forward)
    if not n > 0:
        raise ValueError(f"{where}: the view direction is zero (position equals focal point)")
    fwd = forward / n
    right = np.cross(fwd, up)
    rn = np.linalg.norm(right)
    if not rn > 1e-9 * max(np.linalg.norm(up), 1e-300):
        raise ValueError(f"{where}: view up {up.tolist()} is parallel to the view direction "
                         f"{fwd.tolist()}")
    right /= rn
    true_up = np.cross(right, fwd)
    arr = lambda x: jnp.asarray(x, dtype=dtype)  # noqa: E731
    return Camera(arr(eye), arr(fwd), arr(right), arr(true_up), arr(pixel_size),
                  (int(image_size[0]), int(image_size[1])), projection)


def _stack(cams: list[Camera], where: str, names) -> Camera:
    first = cams[0]
    for i, c in enumerate(cams):
        if c.image_size != first.image_size:
            raise ValueError(
                f"{where}: entry {i} ({names[i]}) has image size (H, W) {c.image_size}, entry 0 "
                f"({names[0]}) {first.image_size}: all views must share one image size")
        if c.projection != first.projection:
            raise ValueError(
                f"{where}: entry {i} ({names[i]}) is {c.projection}, entry 0 ({names[0]}) "
                f"{first.projection}: all views must share one projection")
    return stack_cameras(cams)


def _load_json(path: PathLike):
    path = os.fspath(path)
    with open(path, encoding="utf-8") as f:
        try:
            return json.load(f)
        except json.JSONDecodeError as err:
            raise ValueError(f"path: {path} is not valid JSON ({err})") from err


def _single_or_batch(cameras: Camera) -> list[dict]:
    """Per camera: float64 numpy `eye`, `forward`, `right`, `up`, `pixel_size`."""
    if not isinstance(cameras, Camera):
        raise ValueError(f"cameras must be a jaxvr.Camera, got {type(cameras).__name__}")
    fields = {k: np.asarray(getattr(cameras, k), np.float64)
              for k in ("eye", "forward", "right", "up", "pixel_size")}
    if fields["eye"].ndim == 1:
        fields = {k: v[None] for k, v in fields.items()}
    return [{k: v[i] for k, v in fields.items()} for i in range(fields["eye"].shape[0])]


def _names(image_names, n: int) -> list[str]:
    if isinstance(image_names, (str, os.PathLike)):
        image_names = [image_names]
    names = [os.fspath(x) for x in image_names]
    if len(names) != n:
        raise ValueError(f"image_names: {len(names)} names for {n} cameras")
    return names


# --------------------------------------------------------------------------------------------
# VTK / ParaView cameras


def _vtk_entries(data, path) -> list:
    entries = data.get("cameras") if isinstance(data, dict) else data
    if not isinstance(entries, list) or not entries:
        raise ValueError(f"path: {path} must hold a non-empty list of camera entries or "
                         '{"cameras": [...]}')
    for i, e in enumerate(entries):
        if not isinstance(e, dict):
            raise ValueError(f"path: {path} entry {i} is not an object: {e!r}")
    return entries


def _vtk_camera(entry: dict, where: str, dtype) -> tuple[Camera, str | None]:
    eye = _vec(entry, "position", where)
    focal = _vec(entry, "focal_point", where)
    up = _vec(entry, "view_up", where, (0.0, 1.0, 0.0))
    size = entry.get("image_size")
    if (not isinstance(size, (list, tuple)) or len(size) != 2
            or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 1 for s in size)):
        raise ValueError(f"{where}: image_size must be [W, H] (VTK's order, width first), two "
                         f"positive integers; got {size!r}")
    w, h = size
    wc = entry.get("window_center", (0.0, 0.0))
    try:
        off_centre = np.any(np.asarray(wc, np.float64) != 0) or np.shape(wc) != (2,)
    except (TypeError, ValueError):
        off_centre = True
    if off_centre:
        raise ValueError(f"{where}: window_center {wc!r} is not (0, 0); jaxvr cameras are "
                         "centred")
    if _flag(entry, "parallel_projection", where):
        scale = _number(entry, "parallel_scale", where, 1.0)
        pixel, projection = 2.0 * scale / h, "orthographic"
    else:
        angle = _number(entry, "view_angle", where, 30.0)
        if angle >= 180:
            raise ValueError(f"{where}: view_angle must be below 180 degrees, got {angle}")
        across = w if _flag(entry, "use_horizontal_view_angle", where) else h
        pixel, projection = 2.0 * math.tan(math.radians(angle) / 2) / across, "perspective"
    image = entry.get("image")
    if image is not None and not isinstance(image, str):
        raise ValueError(f"{where}: image must be a file name, got {image!r}")
    return _make_camera(eye, focal - eye, up, pixel, (h, w), projection, where, dtype), image


def _parse_vtk(data, path, dtype):
    cams, names = [], []
    for i, entry in enumerate(_vtk_entries(data, path)):
        cam, image = _vtk_camera(entry, f"{path} entry {i}", dtype)
        cams.append(cam)
        names.append(image)
    return cams, names


@file_errors("VTK camera file")
def read_vtk_cameras(path: PathLike, *, dtype=jnp.float32) -> tuple[Camera, list[str | None]]:
    """Read a VTK/ParaView camera JSON file (module notes): a batched `Camera` `(N, ...)` and
    the N image names as written (relative to the file's directory; `None` for an entry
    without `"image"`). Entries must share image size and projection."""
    dtype = _checks.float_dtype(dtype)
    cams, names = _parse_vtk(_load_json(path), os.fspath(path), dtype)
    return _stack(cams, os.fspath(path), names), names


def vtk_camera_entry(vtk_camera, image_size, image: str | None = None) -> dict:
    """The camera-file entry (a JSON-ready dict) of a live `vtkCamera`.

    `image_size` is `(W, H)`, **VTK's order** (what `vtkRenderWindow.GetSize()` returns);
    `image` the file the view is saved to. Only getters are called (vtk is not imported), so a
    VTK script dumps its views with
    `json.dump({"cameras": [vtk_camera_entry(ren.GetActiveCamera(), win.GetSize(), "v0.png")]},
    f)`. The camera's `WindowCenter` is written too (the reader refuses an off-centre one);
    view shear, model or user transforms are not represented.
    """
    w, h = (int(s) for s in image_size)
    entry = {
        "position": [float(x) for x in vtk_camera.GetPosition()],
        "focal_point": [float(x) for x in vtk_camera.GetFocalPoint()],
        "view_up": [float(x) for x in vtk_camera.GetViewUp()],
        "view_angle": float(vtk_camera.GetViewAngle()),
        "use_horizontal_view_angle": bool(vtk_camera.GetUseHorizontalViewAngle()),
        "parallel_projection": bool(vtk_camera.GetParallelProjection()),
        "parallel_scale": float(vtk_camera.GetParallelScale()),
        "window_center": [float(x) for x in vtk_camera.GetWindowCenter()],
        "image_size": [w, h],
    }
    if image is not None:
        entry = {"image": os.fspath(image), **entry}
    return entry


def write_vtk_cameras(path: PathLike, cameras: Camera, image_names, *,
                      focal_distance: float = 1.0) -> None:
    """Write jaxvr `cameras` (one, or a batch `(N, ...)`) as a VTK camera file
    `{"cameras": [...]}` with one entry per name of `image_names` (N names).

    The focal point is `eye + focal_distance * forward` (VTK needs one; the image does not
    depend on it); orthographic cameras get `parallel_scale = H pixel_size / 2`, perspective
    ones the vertical `view_angle = 2 atan(H pixel_size / 2)` in degrees."""
    focal_distance = _checks.real(focal_distance, "focal_distance", lo=0, lo_open=True)
    per = _single_or_batch(cameras)
    names = _names(image_names, len(per))
    h, w = cameras.image_size
    out = []
    for name, c in zip(names, per, strict=True):
        p = float(c["pixel_size"])
        entry = {
            "image": name,
            "position": c["eye"].tolist(),
            "focal_point": (c["eye"] + focal_distance * c["forward"]).tolist(),
            "view_up": c["up"].tolist(),
            "image_size": [int(w), int(h)],
        }
        if cameras.projection == "orthographic":
            entry.update(parallel_projection=True, parallel_scale=0.5 * h * p)
        else:
            entry.update(parallel_projection=False,
                         view_angle=math.degrees(2.0 * math.atan(0.5 * h * p)))
        out.append(entry)
    write_json(path, {"cameras": out})


# --------------------------------------------------------------------------------------------
# transforms.json (NeRF / instant-ngp)


def _find_image(directory: Path, name: str) -> Path | None:
    """`directory / name` if it is a file, else with `.png`, then `.exr` appended; or None."""
    p = Path(directory) / name
    if p.is_file():
        return p
    for ext in IMAGE_EXTENSIONS:
        q = p.with_name(p.name + ext)
        if q.is_file():
            return q
    return None


def _image_shape(path: Path) -> tuple[int, int]:
    """`(H, W)` of an image file (read whole)."""
    return _read_one(path, "linear")[0].shape[:2]


def _intrinsics(top: dict, frame: dict, where: str, image_size, first_image):
    """`(pixel_size, (H, W))` of one frame (its own keys override the top level's)."""
    get = {**top, **frame}
    for k in _DISTORTION:
        if k in get and get[k] not in (0, 0.0, None):
            raise ValueError(f"{where}: lens distortion {k}={get[k]!r}; jaxvr cameras are "
                             "distortion-free pinholes (undistort the images first)")
    model = get.get("camera_model")
    if isinstance(model, str) and "FISHEYE" in model.upper():
        raise ValueError(f"{where}: camera_model {model!r}; jaxvr cameras are pinholes")
    if "w" in get or "h" in get:
        w, h = (_number(get, k, where) for k in ("w", "h"))
        if w != int(w) or h != int(h):
            raise ValueError(f"{where}: w, h must be whole pixels, got {w}, {h}")
        w, h = int(w), int(h)
    elif image_size is not None:
        h, w = image_size
    else:
        h, w = first_image()
    cands = []
    if "fl_x" in get:
        fx = _number(get, "fl_x", where)
        if "fl_y" in get:
            fy = _number(get, "fl_y", where)
            if abs(fx - fy) > _INTRINSICS_RTOL * fx:
                raise ValueError(f"{where}: fl_x {fx} != fl_y {fy} (non-square pixels); jaxvr "
                                 "cameras have square pixels")
        cands.append(("fl_x", 1.0 / fx))
    for key, across in (("camera_angle_x", w), ("camera_angle_y", h)):
        if key in get:
            a = _number(get, key, where)
            if a >= math.pi:
                raise ValueError(f"{where}: {key} must be below pi radians, got {a}")
            cands.append((key, 2.0 * math.tan(a / 2) / across))
    if not cands:
        raise ValueError(f"{where} gives no field of view (fl_x, camera_angle_x or "
                         "camera_angle_y)")
    (k0, p), *rest = cands
    for k, q in rest:
        if abs(q - p) > _INTRINSICS_RTOL * p:
            raise ValueError(
                f"{where}: {k} implies pixel size {q:.6g}, {k0} {p:.6g} (image {w}x{h}): "
                "non-square pixels or inconsistent intrinsics; jaxvr cameras have square pixels")
    for key, centre in (("cx", w / 2), ("cy", h / 2)):
        if key in get:
            c = _number(get, key, where, positive=False)
            if abs(c - centre) > _CENTRE_TOL:
                raise ValueError(
                    f"{where}: principal point {key}={c} is off the image centre {centre} "
                    f"(image {w}x{h}); jaxvr cameras are centred pinholes (crop the images "
                    "around the principal point first)")
    return p, (h, w)


def _transforms_camera(frame: dict, pixel, size, where, dtype) -> Camera:
    m = frame.get("transform_matrix")
    try:
        m = np.asarray(m, dtype=np.float64)
    except (TypeError, ValueError):
        m = None
    if m is None or m.shape not in ((4, 4), (3, 4)) or not np.all(np.isfinite(m)):
        raise ValueError(f"{where}: transform_matrix must be a finite 4x4 (or 3x4) "
                         "camera-to-world matrix")
    rot = m[:3, :3]
    norms = np.linalg.norm(rot, axis=0)
    if not np.all(norms > 0):
        raise ValueError(f"{where}: transform_matrix has a zero axis")
    r = rot / norms
    if np.max(np.abs(r.T @ r - np.eye(3))) > 1e-4 or np.linalg.det(r) < 0:
        raise ValueError(f"{where}: transform_matrix's 3x3 part is not a rotation (axes not "
                         "orthogonal, or a reflection)")
    return _make_camera(m[:3, 3], -r[:, 2], r[:, 1], pixel, size, "perspective", where, dtype)


def _parse_transforms(data, path: str, image_size, images_dir: Path, dtype, first_path=None):
    """Cameras and names of a transforms.json's `data`; the image size, where the file lacks
    it and `image_size` is None, from `first_path` (default: the first frame's image in
    `images_dir`)."""
    if not isinstance(data, dict) or not isinstance(data.get("frames"), list) \
            or not data["frames"]:
        raise ValueError(f"path: {path} has no non-empty 'frames' list")
    frames = data["frames"]
    names = []
    for i, f in enumerate(frames):
        if not isinstance(f, dict) or not isinstance(f.get("file_path"), str):
            raise ValueError(f"{path} frame {i}: needs a 'file_path' string")
        names.append(f["file_path"])
    if image_size is not None:
        image_size = tuple(_checks.count(s, "image_size entries") for s in image_size)
    cache = {}

    def first_image():
        if "size" not in cache:
            found = _find_image(images_dir, names[0]) if first_path is None else first_path
            if found is None:
                raise ValueError(f"{path} gives no image size (w, h) and its first image "
                                 f"{names[0]!r} is not in {images_dir} (tried "
                                 f"{', '.join(IMAGE_EXTENSIONS)}); pass image_size")
            cache["size"] = _image_shape(found)
        return cache["size"]

    top = {k: v for k, v in data.items() if k != "frames"}
    cams = []
    for i, f in enumerate(frames):
        where = f"{path} frame {i} ({names[i]})"
        pixel, size = _intrinsics(top, f, where, image_size, first_image)
        cams.append(_transforms_camera(f, pixel, size, where, dtype))
    return cams, names


@file_errors("transforms.json camera file")
def read_transforms_json(path: PathLike, *, image_size=None,
                         dtype=jnp.float32) -> tuple[Camera, list[str]]:
    """Read a NeRF/instant-ngp `transforms.json` (module notes): a batched perspective
    `Camera` `(N, ...)` and the N `file_path`s as written (relative to the file's directory,
    possibly without extension). The image size is the file's `w`, `h`, else `image_size`
    `(H, W)`, else the first image's."""
    dtype = _checks.float_dtype(dtype)
    p = os.fspath(path)
    cams, names = _parse_transforms(_load_json(p), p, image_size, Path(p).parent, dtype)
    return _stack(cams, p, names), names


def write_transforms_json(path: PathLike, cameras: Camera, image_names) -> None:
    """Write perspective jaxvr `cameras` (one, or a batch `(N, ...)`) as a `transforms.json`
    with one frame per name of `image_names` (N names, relative to the file's directory).

    Writes `camera_angle_x`/`_y` (radians), `fl_x = fl_y = 1 / pixel_size`, `cx = W/2`,
    `cy = H/2`, `w`, `h`, and per frame the camera-to-world `transform_matrix`
    `[right, up, -forward, eye]` (columns; last row `0 0 0 1`)."""
    if isinstance(cameras, Camera) and cameras.projection != "perspective":
        raise ValueError("cameras: transforms.json holds perspective cameras only, got "
                         f"{cameras.projection}")
    per = _single_or_batch(cameras)
    names = _names(image_names, len(per))
    h, w = cameras.image_size
    pixels = np.array([float(c["pixel_size"]) for c in per])
    if np.ptp(pixels) > 1e-6 * pixels.max():
        raise ValueError("cameras: transforms.json holds one field of view for all frames; the "
                         f"cameras' pixel sizes differ ({pixels.min():.6g} to {pixels.max():.6g})")
    p = float(pixels[0])
    frames = []
    for name, c in zip(names, per, strict=True):
        m = np.eye(4)
        m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = c["right"], c["up"], -c["forward"], c["eye"]
        frames.append({"file_path": name, "transform_matrix": m.tolist()})
    write_json(path, {
        "camera_angle_x": 2.0 * math.atan(0.5 * w * p),
        "camera_angle_y": 2.0 * math.atan(0.5 * h * p),
        "fl_x": 1.0 / p, "fl_y": 1.0 / p, "cx": w / 2, "cy": h / 2, "w": int(w), "h": int(h),
        "frames": frames,
    })


def _detect(data) -> str:
    return "transforms" if isinstance(data, dict) and "frames" in data else "vtk"


@file_errors("camera file")
def read_cameras(path: PathLike, *, image_size=None,
                 dtype=jnp.float32) -> tuple[Camera, list[str | None], str]:
    """Read a camera file of either convention: `(cameras (N, ...), image names, format)`,
    `format` one of `CAMERA_FORMATS` (`"transforms"` where the JSON has `frames`, else
    `"vtk"`). `image_size` `(H, W)`: as in `read_transforms_json`."""
    dtype = _checks.float_dtype(dtype)
    p = os.fspath(path)
    data = _load_json(p)
    fmt = _detect(data)
    if fmt == "transforms":
        cams, names = _parse_transforms(data, p, image_size, Path(p).parent, dtype)
    else:
        cams, names = _parse_vtk(data, p, dtype)
    return _stack(cams, p, names), names, fmt


# --------------------------------------------------------------------------------------------
# images


def _png_header(path: Path) -> tuple[int, int, int, int, int]:
    """`(width, height, bit depth, colour type, interlace)` from a PNG's IHDR."""
    with open(path, "rb") as f:
        head = f.read(33)
    if len(head) < 33 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        raise ValueError(f"{path} is not a readable PNG image (no PNG signature)")
    w, h, depth, ctype, _, _, interlace = struct.unpack(">IIBBBBB", head[16:29])
    return w, h, depth, ctype, interlace


_PNG_CHANNELS = {0: 1, 2: 3, 4: 2, 6: 4}  # colour type -> channels (16-bit: no palette)


def _png_chunks(raw: bytes):
    """`(type, data)` of each chunk of the PNG file contents `raw`, up to `IEND`."""
    pos = 8
    while pos + 8 <= len(raw):
        n, kind = struct.unpack(">I4s", raw[pos:pos + 8])
        if kind == b"IEND":
            return
        yield kind, raw[pos + 8:pos + 8 + n]
        pos += 12 + n


def _png_transparency(path: Path) -> bytes | None:
    """The data of a PNG's `tRNS` chunk (palette alphas or a grey/RGB colour key), or None.
    It precedes the image data, so only the file's head is read."""
    with open(path, "rb") as f:
        head = b""
        while b"IDAT" not in head:
            block = f.read(1 << 16)
            if not block:
                break
            head += block
    for kind, data in _png_chunks(head):
        if kind == b"tRNS":
            return data
        if kind == b"IDAT":
            break
    return None


def _read_png16(path: Path) -> np.ndarray:
    """A 16-bit PNG as `uint16` `(H, W, C)` (Pillow reduces 16-bit colour PNGs to 8 bits).
    Non-interlaced only. A `tRNS` colour key (grey or RGB) becomes an alpha channel: 0 on the
    pixels of that colour, 65535 elsewhere (C = 2 or 4)."""
    w, h, depth, ctype, interlace = _png_header(path)
    if ctype not in _PNG_CHANNELS or depth != 16:
        raise ValueError(f"{path}: unsupported 16-bit PNG colour type {ctype}")
    if interlace:
        raise ValueError(f"{path}: interlaced 16-bit PNGs are not supported; save it without "
                         "interlacing")
    chunks = list(_png_chunks(path.read_bytes()))
    data = zlib.decompress(b"".join(d for kind, d in chunks if kind == b"IDAT"))
    key = next((d for kind, d in chunks if kind == b"tRNS"), None)
    bpp = 2 * _PNG_CHANNELS[ctype]
    stride = w * bpp
    if len(data) < h * (stride + 1):
        raise ValueError(f"{path}: truncated image data")
    out = np.empty((h, stride), np.uint8)
    prev = np.zeros(stride, np.uint8)
    for r in range(h):
        start = r * (stride + 1)
        ftype = data[start]
        line = np.frombuffer(data, np.uint8, stride, start + 1)
        if ftype == 0:
            cur = line
        elif ftype == 1:  # Sub: a running sum along the row, per byte of the pixel
            cur = np.cumsum(line.reshape(w, bpp), axis=0, dtype=np.uint8).ravel()
        elif ftype == 2:  # Up
            cur = line + prev
        elif ftype in (3, 4):  # Average, Paeth: sequential along the row
            x, up, c = line.tolist(), prev.tolist(), [0] * stride
            for i in range(stride):
                a = c[i - bpp] if i >= bpp else 0
                b = up[i]
                if ftype == 3:
                    c[i] = (x[i] + ((a + b) >> 1)) & 255
                else:
                    cc = up[i - bpp] if i >= bpp else 0
                    pa, pb, pc = abs(b - cc), abs(a - cc), abs(a + b - 2 * cc)
                    pred = a if pa <= pb and pa <= pc else (b if pb <= pc else cc)
                    c[i] = (x[i] + pred) & 255
            cur = np.array(c, np.uint8)
        else:
            raise ValueError(f"{path}: bad PNG filter type {ftype} in row {r}")
        out[r] = cur
        prev = out[r]
    img = out.view(">u2").reshape(h, w, bpp // 2).astype(np.uint16)
    if key is not None and ctype in (0, 2):
        colour = np.frombuffer(key, ">u2", bpp // 2).astype(np.uint16)
        alpha = np.where(np.all(img == colour, axis=-1, keepdims=True), 0, 65535)
        img = np.concatenate([img, alpha.astype(np.uint16)], axis=-1)
    return img


def _exr_has_alpha(path: Path) -> bool:
    import OpenEXR

    with OpenEXR.File(os.fspath(path), separate_channels=True) as f:
        return "A" in f.channels()


@file_errors("image")
def _read_one(path: Path, encoding: str) -> tuple[np.ndarray, bool]:
    """One image file as premultiplied linear RGBA float32 `(H, W, 4)` and whether it had
    alpha."""
    suffix = path.suffix.lower()
    if suffix == ".exr":
        return np.asarray(read_exr(path), np.float32), _exr_has_alpha(path)
    if suffix != ".png":
        raise ValueError(f"{path}: unsupported image type {suffix!r} (need one of "
                         f"{IMAGE_EXTENSIONS})")
    depth = _png_header(path)[2]
    if depth == 16:
        img = _read_png16(path)
    elif _png_transparency(path) is not None:  # palette alphas or a colour key: as RGBA
        import imageio.v3 as iio

        img = np.asarray(iio.imread(path, extension=".png", mode="RGBA"))
    else:
        img = np.asarray(read_png(path))
    scale = 65535.0 if img.dtype == np.uint16 else 255.0
    v = img.astype(np.float64) / scale
    c = v.shape[-1]
    colour = v[..., :1].repeat(3, axis=-1) if c in (1, 2) else v[..., :3]
    alpha = v[..., -1:] if c in (2, 4) else np.ones_like(v[..., :1])
    if encoding == "srgb":
        colour = srgb_decode(colour)
    rgba = np.concatenate([colour * alpha, alpha], axis=-1)
    return rgba.astype(np.float32), c in (2, 4)


def read_images(paths: Sequence[PathLike], *,
                encoding: str = "srgb") -> tuple[np.ndarray, np.ndarray]:
    """Read N images (PNG or EXR) of one size: premultiplied linear RGBA float32
    `(N, H, W, 4)` and `has_alpha` bool `(N,)` (PNG with an alpha channel or a `tRNS`
    transparency chunk, palette alphas or a colour key; EXR with `A`; images without alpha get
    alpha 1).

    `encoding` (one of `ENCODINGS`) says how a PNG's colour values relate to light: `"srgb"`
    (decoded with `srgb_decode`) or `"linear"` (taken as stored); PNG alpha is straight and is
    multiplied in after decoding. EXR images are linear and premultiplied whatever `encoding`
    says. A missing file raises `FileNotFoundError`; a foreign or corrupt one, a type other
    than `IMAGE_EXTENSIONS`, or images of different sizes raise `ValueError` naming the files.
    """
    encoding = _check_encoding(encoding)
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    paths = [Path(p) for p in paths]
    if not paths:
        raise ValueError("paths must name at least one image")
    imgs, alpha = [], []
    for p in paths:
        img, a = _read_one(p, encoding)
        if imgs and img.shape != imgs[0].shape:
            raise ValueError(f"images of different sizes: {p} is {img.shape[1]}x{img.shape[0]} "
                             f"(W x H), {paths[0]} {imgs[0].shape[1]}x{imgs[0].shape[0]}")
        imgs.append(img)
        alpha.append(a)
    return np.stack(imgs), np.array(alpha, dtype=bool)


# --------------------------------------------------------------------------------------------
# views


class Views(eqx.Module):
    """N reference views: cameras, target images and how `jaxvr.fit` should compare them.

    Attributes:
        cameras: a batched `Camera` `(N, ...)`.
        targets: premultiplied linear RGBA float32 `(N, H, W, 4)`.
        background: linear RGB `(3,)` float32, what RGB images without alpha were shot over.
        paths: static, the N image files.
        has_alpha: static, True when every image had an alpha channel.
        encoding: static, the `encoding` the PNGs were read with.

    `loss` is `"l2"` (RGBA against RGBA) when every image had alpha, else `"l2_over"` (the
    renders' RGB composited over `background` against the images' RGB); `fit_kwargs()` gives
    `cameras`, `targets`, `loss` and `background` for `jaxvr.fit(volume, tf=tf,
    **views.fit_kwargs())`.
    """

    cameras: Camera
    targets: Float[Array, "n h w 4"]
    background: Float[Array, " 3"]
    paths: tuple[str, ...] = eqx.field(static=True)
    has_alpha: bool = eqx.field(static=True)
    encoding: str = eqx.field(static=True)

    @property
    def n_views(self) -> int:
        """Number of views N."""
        return int(self.targets.shape[0])

    @property
    def loss(self) -> str:
        """The `jaxvr.fit` loss these targets call for: `"l2"` or `"l2_over"`."""
        return "l2" if self.has_alpha else "l2_over"

    def fit_kwargs(self) -> dict:
        """`{"cameras", "targets", "loss", "background"}` for `jaxvr.fit` (background as a
        tuple of 3 linear floats)."""
        return {"cameras": self.cameras, "targets": self.targets, "loss": self.loss,
                "background": tuple(float(x) for x in np.asarray(self.background))}


def _ray_hits_box(origin, direction, lo, hi, *, line: bool) -> np.ndarray:
    """Slab test, `(...)` bool: does `origin + t direction` meet the box `[lo, hi]` for some
    `t` (any real `t` where `line`, else `t >= 0`)?"""
    t0 = np.full(origin.shape[:-1], -np.inf if line else 0.0)
    t1 = np.full(origin.shape[:-1], np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for a in range(3):
            o, d = origin[..., a], direction[..., a]
            inv = 1.0 / d
            near, far = (lo[a] - o) * inv, (hi[a] - o) * inv
            near, far = np.minimum(near, far), np.maximum(near, far)
            parallel = d == 0
            inside = (o >= lo[a]) & (o <= hi[a])
            near = np.where(parallel, np.where(inside, -np.inf, np.inf), near)
            far = np.where(parallel, np.where(inside, np.inf, -np.inf), far)
            t0, t1 = np.maximum(t0, near), np.minimum(t1, far)
    return t0 <= t1


def _sees_box(c: dict, image_size, projection, lo, hi) -> bool:
    """Whether one camera (float64 fields) sees some of the box `[lo, hi]`: rays through every
    4th pixel (rows and columns, the last included), or a box corner or the centre projected
    inside the image."""
    h, w = image_size
    rows = np.unique(np.r_[np.arange(0, h, 4), h - 1])
    cols = np.unique(np.r_[np.arange(0, w, 4), w - 1])
    p = c["pixel_size"]
    u = (cols + 0.5 - w / 2) * p
    v = (h / 2 - rows - 0.5) * p
    off = u[None, :, None] * c["right"] + v[:, None, None] * c["up"]
    if projection == "orthographic":
        org, drc = c["eye"] + off, np.broadcast_to(c["forward"], off.shape)
    else:
        org, drc = np.broadcast_to(c["eye"], off.shape), c["forward"] + off
    if np.any(_ray_hits_box(org, drc, lo, hi, line=projection == "orthographic")):
        return True
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])] + [0.5 * (lo + hi)])
    rel = corners - c["eye"]
    z = rel @ c["forward"]
    pu, pv = rel @ c["right"], rel @ c["up"]
    if projection == "perspective":
        front = z > 0
        pu, pv = np.where(front, pu / np.where(front, z, 1.0), np.inf), \
            np.where(front, pv / np.where(front, z, 1.0), np.inf)
    return bool(np.any((np.abs(pu) <= 0.5 * w * p) & (np.abs(pv) <= 0.5 * h * p)))


def _background(background, targets, encoding, where) -> np.ndarray:
    if isinstance(background, str):
        if background != "border":
            raise ValueError(f"background must be (r, g, b) or 'border', got {background!r}")
        border = np.concatenate([targets[:, 0], targets[:, -1], targets[:, :, 0],
                                 targets[:, :, -1]], axis=1)[..., :3]
        return np.median(border.reshape(-1, 3).astype(np.float64), axis=0)
    try:
        bg = np.asarray(background, np.float64)
    except (TypeError, ValueError):
        bg = None
    if bg is None or bg.shape != (3,) or not np.all(np.isfinite(bg)) or np.any(bg < 0) \
            or np.any(bg > 1):
        raise ValueError(f"background must be 3 values in [0, 1] ({where}) or 'border', got "
                         f"{background!r}")
    return srgb_decode(bg) if encoding == "srgb" else bg


def load_views(
    cameras_file: PathLike,
    images: PathLike | Sequence[PathLike] | None = None,
    *,
    encoding: str = "srgb",
    background=None,
    volume: Volume | None = None,
    dtype=jnp.float32,
) -> Views:
    """Load N reference views: a camera file of either convention (`read_cameras`) and its
    images, as `Views` (cameras `(N, ...)`, targets `(N, H, W, 4)` premultiplied linear).

    `images`: the directory the camera file's image names are relative to (default: the camera
    file's directory), or a list of N image paths in the entries' order (then the names in the
    file are not used). Entries without image names take the directory's `.png`/`.exr` files
    in name order. A name without extension tries `.png`, then `.exr`.

    `encoding` (`ENCODINGS`): how the PNGs' colours are stored (`read_images`). `background`:
    what RGB images without alpha were shot over, for the fit's `"l2_over"` loss: `(r, g, b)`
    in [0, 1] in the images' encoding (`encoding`; linear when every image is an EXR), or
    `"border"`, the per-channel median colour of the border pixels of all images. Default:
    `"border"` when some image lacks alpha, else black (unused by the `"l2"` loss). Stored
    linear.

    `volume`: if given, every camera must see some of its box of voxel centres (tested on the
    rays through every 4th pixel and the projections of the box's corners and centre).

    Raises `ValueError` naming the file for: entries and images of different counts, a missing
    image, an image whose size is not its entry's `image_size`, images of different sizes, a
    camera that sees none of `volume`, and malformed camera files.
    """
    encoding = _check_encoding(encoding)
    dtype = _checks.float_dtype(dtype)
    cpath = os.fspath(cameras_file)
    data = _load_json(cpath)
    fmt = _detect(data)
    explicit = images is not None and not isinstance(images, (str, os.PathLike))
    folder = Path(cpath).parent if images is None or explicit else Path(images)
    if not explicit and not folder.is_dir():
        raise ValueError(f"images: {folder} is not a directory")
    if fmt == "vtk":
        cams, names = _parse_vtk(data, cpath, dtype)
    else:
        first = Path(images[0]) if explicit and len(images) and Path(images[0]).is_file() \
            else None
        cams, names = _parse_transforms(data, cpath, None, folder, dtype, first)
    n = len(cams)
    if explicit:
        paths = [Path(p) for p in images]
        if len(paths) != n:
            raise ValueError(f"{cpath} has {n} camera entries but {len(paths)} images were "
                             "given")
        for p in paths:
            if not p.is_file():
                raise ValueError(f"image {p} (for {cpath}) does not exist")
    elif all(x is None for x in names):
        paths = sorted(p for p in folder.iterdir()
                       if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS)
        if len(paths) != n:
            raise ValueError(f"{cpath} has {n} camera entries without image names, and "
                             f"{folder} holds {len(paths)} images ({', '.join(IMAGE_EXTENSIONS)})")
    elif any(x is None for x in names):
        i = names.index(None)
        raise ValueError(f"{cpath} entry {i} has no image name while others have; name every "
                         "entry's image or none")
    else:
        paths = []
        for i, name in enumerate(names):
            found = _find_image(folder, name)
            if found is None:
                raise ValueError(f"{cpath} entry {i}: image {name!r} not found in {folder} "
                                 f"(tried the name and {', '.join(IMAGE_EXTENSIONS)} appended)")
            paths.append(found)
    targets, alpha = read_images(paths, encoding=encoding)
    img_size = targets.shape[1:3]
    for i, (cam, p) in enumerate(zip(cams, paths, strict=True)):
        if cam.image_size != img_size:
            raise ValueError(
                f"image {p} is {img_size[1]}x{img_size[0]} (W x H) but {cpath} entry {i} says "
                f"{cam.image_size[1]}x{cam.image_size[0]}")
    cameras = _stack(cams, cpath, [os.fspath(p) for p in paths])
    if volume is not None:
        if not isinstance(volume, Volume):
            raise ValueError(f"volume must be a jaxvr.Volume, got {type(volume).__name__}")
        lo, hi = (np.asarray(b, np.float64) for b in volume.bounds)
        for i, c in enumerate(_single_or_batch(cameras)):
            if not _sees_box(c, cameras.image_size, cameras.projection, lo, hi):
                raise ValueError(
                    f"the camera of image {paths[i]} ({cpath} entry {i}) sees none of the "
                    f"volume (box {lo.tolist()} to {hi.tolist()})")
    has_alpha = bool(np.all(alpha))
    bg_encoding = "linear" if all(p.suffix.lower() == ".exr" for p in paths) else encoding
    if background is None:
        background = (0.0, 0.0, 0.0) if has_alpha else "border"
    bg = _background(background, targets, bg_encoding, f"in the images' encoding, "
                     f"{bg_encoding}")
    return Views(cameras=cameras, targets=jnp.asarray(targets, jnp.float32),
                 background=jnp.asarray(bg, jnp.float32),
                 paths=tuple(os.fspath(p) for p in paths), has_alpha=has_alpha,
                 encoding=encoding)
