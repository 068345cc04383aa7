"""Cameras files: VTK/ParaView camera JSON and transforms.json (NeRF / instant-ngp), read into one
batched jaxvr.Camera and written from one."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from jaxvr import _checks
from jaxvr._files import file_errors, write_json
from jaxvr.camera import Camera, stack_cameras

from ._view_images import (
    IMAGE_EXTENSIONS,
    PathLike,
    read_one,
)

CAMERA_FORMATS = ("vtk", "transforms")


_CENTRE_TOL = 0.01  # pixels a principal point may be off the image centre


_INTRINSICS_RTOL = 1e-4  # relative disagreement allowed between two ways of giving the FOV


_DISTORTION = ("k1", "k2", "k3", "k4", "k5", "k6", "p1", "p2")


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


def stack(cams: list[Camera], where: str, names) -> Camera:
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


def load_json(path: PathLike):
    path = os.fspath(path)
    with open(path, encoding="utf-8") as f:
        try:
            return json.load(f)
        except json.JSONDecodeError as err:
            raise ValueError(f"path: {path} is not valid JSON ({err})") from err


def single_or_batch(cameras: Camera) -> list[dict]:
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


def parse_vtk(data, path, dtype):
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
    cams, names = parse_vtk(load_json(path), os.fspath(path), dtype)
    return stack(cams, os.fspath(path), names), names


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
    per = single_or_batch(cameras)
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


def find_image(directory: Path, name: str) -> Path | None:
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
    return read_one(path, "linear")[0].shape[:2]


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


def parse_transforms(data, path: str, image_size, images_dir: Path, dtype, first_path=None):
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
            found = find_image(images_dir, names[0]) if first_path is None else first_path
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
    cams, names = parse_transforms(load_json(p), p, image_size, Path(p).parent, dtype)
    return stack(cams, p, names), names


def write_transforms_json(path: PathLike, cameras: Camera, image_names) -> None:
    """Write perspective jaxvr `cameras` (one, or a batch `(N, ...)`) as a `transforms.json`
    with one frame per name of `image_names` (N names, relative to the file's directory).

    Writes `camera_angle_x`/`_y` (radians), `fl_x = fl_y = 1 / pixel_size`, `cx = W/2`,
    `cy = H/2`, `w`, `h`, and per frame the camera-to-world `transform_matrix`
    `[right, up, -forward, eye]` (columns; last row `0 0 0 1`)."""
    if isinstance(cameras, Camera) and cameras.projection != "perspective":
        raise ValueError("cameras: transforms.json holds perspective cameras only, got "
                         f"{cameras.projection}")
    per = single_or_batch(cameras)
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


def detect(data) -> str:
    return "transforms" if isinstance(data, dict) and "frames" in data else "vtk"


@file_errors("camera file")
def read_cameras(path: PathLike, *, image_size=None,
                 dtype=jnp.float32) -> tuple[Camera, list[str | None], str]:
    """Read a camera file of either convention: `(cameras (N, ...), image names, format)`,
    `format` one of `CAMERA_FORMATS` (`"transforms"` where the JSON has `frames`, else
    `"vtk"`). `image_size` `(H, W)`: as in `read_transforms_json`."""
    dtype = _checks.float_dtype(dtype)
    p = os.fspath(path)
    data = load_json(p)
    fmt = detect(data)
    if fmt == "transforms":
        cams, names = parse_transforms(data, p, image_size, Path(p).parent, dtype)
    else:
        cams, names = parse_vtk(data, p, dtype)
    return stack(cams, p, names), names, fmt


__all__ = ["CAMERA_FORMATS", "detect", "find_image", "load_json", "parse_transforms", "parse_vtk",
           "read_cameras", "read_transforms_json", "read_vtk_cameras", "single_or_batch", "stack",
           "vtk_camera_entry", "write_transforms_json", "write_vtk_cameras"]
