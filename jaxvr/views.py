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

import os
from collections.abc import Sequence
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from jaxvr import _checks
from jaxvr.camera import Camera
from jaxvr.volume import Volume

from ._camera_files import (
    CAMERA_FORMATS,
    detect,
    find_image,
    load_json,
    parse_transforms,
    parse_vtk,
    read_cameras,
    read_transforms_json,
    read_vtk_cameras,
    single_or_batch,
    stack,
    vtk_camera_entry,
    write_transforms_json,
    write_vtk_cameras,
)
from ._view_images import (
    ENCODINGS,
    IMAGE_EXTENSIONS,
    PathLike,
    check_encoding,
    read_images,
    srgb_decode,
)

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


# --------------------------------------------------------------------------------------------
# small helpers


# --------------------------------------------------------------------------------------------
# VTK / ParaView cameras


# --------------------------------------------------------------------------------------------
# transforms.json (NeRF / instant-ngp)


# --------------------------------------------------------------------------------------------
# images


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
    encoding = check_encoding(encoding)
    dtype = _checks.float_dtype(dtype)
    cpath = os.fspath(cameras_file)
    data = load_json(cpath)
    fmt = detect(data)
    explicit = images is not None and not isinstance(images, (str, os.PathLike))
    folder = Path(cpath).parent if images is None or explicit else Path(images)
    if not explicit and not folder.is_dir():
        raise ValueError(f"images: {folder} is not a directory")
    if fmt == "vtk":
        cams, names = parse_vtk(data, cpath, dtype)
    else:
        first = Path(images[0]) if explicit and len(images) and Path(images[0]).is_file() \
            else None
        cams, names = parse_transforms(data, cpath, None, folder, dtype, first)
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
            found = find_image(folder, name)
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
    cameras = stack(cams, cpath, [os.fspath(p) for p in paths])
    if volume is not None:
        if not isinstance(volume, Volume):
            raise ValueError(f"volume must be a jaxvr.Volume, got {type(volume).__name__}")
        lo, hi = (np.asarray(b, np.float64) for b in volume.bounds)
        for i, c in enumerate(single_or_batch(cameras)):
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
