"""Cameras: orthographic and perspective, look-at, orbits of views on a sphere.

Conventions. A camera looks along `forward`; `right` and `up` span the image plane; pixel
`(row, col)` has row 0 at the top. A point on the ray through image-plane coordinates `(u, v)`
at depth `z` (distance along `forward`) is `origin(u, v) + z * direction(u, v)`:

- orthographic: `origin = eye + u right + v up`, `direction = forward`, `(u, v)` in world units;
- perspective: `origin = eye`, `direction = forward + u right + v up`, `(u, v)` on the plane at
  depth 1 (so `|direction| >= 1` and planes of constant `z` are view-aligned slices).

Pixel centres sit at `u = (col + 1/2 - W/2) p`, `v = (H/2 - row - 1/2) p`, pixel corners at
`u = (col - W/2) p`, `v = (H/2 - row) p`, with `p` the pixel size (`width / W` orthographic,
`2 tan(fov_y / 2) / H` perspective).
"""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from . import _checks

PROJECTIONS = ("orthographic", "perspective")


class Camera(eqx.Module):
    """A pinhole (perspective) or orthographic camera with an `image_size` `(H, W)` image.

    Arrays (so a batch of cameras can be `vmap`-ed): `eye` `(3,)`, `forward`, `right`, `up` `(3,)`
    orthonormal, `pixel_size` `()` (world units orthographic, tangent units perspective).
    Static: `image_size`, `projection`. Build with `look_at`.
    """

    eye: Float[Array, "3"]
    forward: Float[Array, "3"]
    right: Float[Array, "3"]
    up: Float[Array, "3"]
    pixel_size: Float[Array, ""]
    image_size: tuple[int, int] = eqx.field(static=True)
    projection: str = eqx.field(static=True)

    def __check_init__(self):
        if self.projection not in PROJECTIONS:
            raise ValueError(f"projection must be one of {PROJECTIONS}, got {self.projection!r}")
        size = self.image_size
        if (not isinstance(size, tuple) or len(size) != 2
                or not all(isinstance(x, (int, np.integer)) and x >= 1 for x in size)):
            raise ValueError(f"image_size must be a tuple of two ints >= 1, got {size!r}")
        shape = jnp.shape(self.eye)
        if len(shape) not in (1, 2) or shape[-1] != 3:
            raise ValueError(f"eye must have shape (3,) or (n, 3), got {shape}")
        for name in ("forward", "right", "up"):
            if jnp.shape(getattr(self, name)) != shape:
                raise ValueError(f"{name} must have eye's shape {shape}, got "
                                 f"{jnp.shape(getattr(self, name))}")
        if jnp.shape(self.pixel_size) != shape[:-1]:
            raise ValueError(f"pixel_size must have shape {shape[:-1]}, got "
                             f"{jnp.shape(self.pixel_size)}")
        for name in ("eye", "forward", "right", "up", "pixel_size"):
            if not jnp.issubdtype(jnp.result_type(getattr(self, name)), jnp.floating):
                raise ValueError(f"{name} must be a floating array, got "
                                 f"{jnp.result_type(getattr(self, name))}")
        self._check_values()

    def _check_values(self):
        """Concrete values (traced ones cannot be checked): finite, `pixel_size > 0`, and
        `forward`, `right`, `up` orthonormal (to 1e-3, as `look_at` builds them): a NaN eye
        renders NaN, a zero `forward` a blank image, a zero pixel every pixel down one ray."""
        arrays = {k: getattr(self, k) for k in ("eye", "forward", "right", "up", "pixel_size")}
        if any(_checks.is_tracer(v) for v in arrays.values()):
            return
        v = {k: np.asarray(x, np.float64) for k, x in arrays.items()}
        for k, x in v.items():
            if not np.all(np.isfinite(x)):
                raise ValueError(f"camera {k} must be finite, got {x}")
        if not np.all(v["pixel_size"] > 0):
            raise ValueError(f"camera pixel_size must be > 0, got {v['pixel_size']}")
        for k in ("forward", "right", "up"):
            n = np.linalg.norm(v[k], axis=-1)
            if not np.all(np.abs(n - 1.0) <= 1e-3):
                raise ValueError(f"camera {k} must be a unit vector (orthonormal axes, as "
                                 f"look_at builds them), got length {n}")
        for a, b in (("forward", "right"), ("forward", "up"), ("right", "up")):
            d = np.abs(np.sum(v[a] * v[b], axis=-1))
            if not np.all(d <= 1e-3):
                raise ValueError(f"camera {a} and {b} must be orthonormal (as look_at builds "
                                 f"them), got a dot product of {d}")

    @property
    def height(self) -> int:
        """Image height H in pixels."""
        return self.image_size[0]

    @property
    def width(self) -> int:
        """Image width W in pixels."""
        return self.image_size[1]

    def plane_coords(
        self, *, corners: bool, size: tuple[int, int] | None = None
    ) -> tuple[Float[Array, "h w"], Float[Array, "h w"]]:
        """Image-plane `(u, v)`, each `(H, W)` at pixel centres or `(H + 1, W + 1)` at corners.

        `size` `(rows, cols)` (static) extends the grid past the bottom and right edges (used to
        pad an image to whole tiles); the default is `image_size`."""
        h, w = self.image_size
        rows_n, cols_n = (h, w) if size is None else size
        dt = self.eye.dtype
        if corners:
            cols = jnp.arange(cols_n + 1, dtype=dt) - w / 2
            rows = h / 2 - jnp.arange(rows_n + 1, dtype=dt)
        else:
            cols = jnp.arange(cols_n, dtype=dt) + 0.5 - w / 2
            rows = h / 2 - 0.5 - jnp.arange(rows_n, dtype=dt)
        u = cols[None, :] * self.pixel_size
        v = rows[:, None] * self.pixel_size
        return jnp.broadcast_to(u, (rows.shape[0], cols.shape[0])), \
            jnp.broadcast_to(v, (rows.shape[0], cols.shape[0]))

    def rays(
        self, *, corners: bool = False, size: tuple[int, int] | None = None
    ) -> tuple[Float[Array, "h w 3"], Float[Array, "h w 3"]]:
        """`(origin, direction)` `(h, w, 3)` of the rays through pixel centres (`(H, W)`) or
        pixel corners (`(H + 1, W + 1)`); the point at depth `z` is `origin + z direction`.
        `size`: as in `plane_coords`."""
        u, v = self.plane_coords(corners=corners, size=size)
        offset = u[..., None] * self.right[None, None] + v[..., None] * self.up[None, None]
        if self.projection == "orthographic":
            origin = self.eye[None, None] + offset
            direction = jnp.broadcast_to(self.forward[None, None], offset.shape)
        else:
            origin = jnp.broadcast_to(self.eye[None, None], offset.shape)
            direction = self.forward[None, None] + offset
        return origin, direction


def _vec3(v, name):
    """`v` as a finite float64 `(3,)` vector, else `ValueError` naming `name`."""
    try:
        v = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a finite 3-vector, got {v!r}") from None
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be a finite 3-vector, got {v!r}")
    return v


def _unit(v, name):
    v = _vec3(v, name)
    n = np.linalg.norm(v)
    if not np.isfinite(n) or n == 0:
        raise ValueError(f"{name} must be a non-zero finite 3-vector, got {v!r}")
    return v / n


def look_at(
    eye,
    target,
    *,
    up=(0.0, 0.0, 1.0),
    image_size=(256, 256),
    projection: str = "orthographic",
    width: float | None = None,
    fov_y: float = 30.0,
    dtype=jnp.float32,
) -> Camera:
    """A camera at `eye` `(3,)` looking at `target` `(3,)`.

    `up` `(3,)` is the approximate up direction (replaced by another axis if parallel to the view
    direction). `image_size` `(H, W)`. Orthographic: `width` is the world width of the image
    (default: the distance from eye to target). Perspective: `fov_y` the vertical field of view
    in degrees.
    """
    if projection not in PROJECTIONS:
        raise ValueError(f"projection must be one of {PROJECTIONS}, got {projection!r}")
    try:
        h, w = image_size
    except (TypeError, ValueError) as err:
        raise ValueError(f"image_size must be (H, W), got {image_size!r}") from err
    h, w = (_checks.count(x, "image_size entries") for x in (h, w))
    dtype = _checks.float_dtype(dtype)
    eye64 = _vec3(eye, "eye")
    target64 = _vec3(target, "target")
    with np.errstate(over="ignore"):
        overflows = not np.all(np.isfinite(eye64.astype(dtype)))
    if overflows:
        raise ValueError(f"eye {eye64} overflows {dtype}")
    fwd = _unit(target64 - eye64, "target - eye (eye and target must differ)")
    up_v = _unit(up, "up")
    if abs(float(fwd @ up_v)) > 1 - 1e-6:
        up_v = np.array([0.0, 1.0, 0.0]) if abs(fwd[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    right = np.cross(fwd, up_v)
    right /= np.linalg.norm(right)
    true_up = np.cross(right, fwd)
    if projection == "orthographic":
        wid = float(np.linalg.norm(target64 - eye64)) if width is None \
            else _checks.real(width, "width", lo=0, lo_open=True)
        pixel = wid / w
    else:
        fov = _checks.real(fov_y, "fov_y", lo=0, hi=180, lo_open=True, hi_open=True)
        pixel = 2 * np.tan(np.radians(fov) / 2) / h
    arr = lambda x: jnp.asarray(x, dtype=dtype)  # noqa: E731
    return Camera(arr(eye64), arr(fwd), arr(right), arr(true_up), arr(pixel), (h, w), projection)


def orbit(
    n: int,
    *,
    center=(0.0, 0.0, 0.0),
    radius: float = 3.0,
    up=(0.0, 0.0, 1.0),
    image_size=(256, 256),
    projection: str = "orthographic",
    width: float | None = None,
    fov_y: float = 30.0,
    dtype=jnp.float32,
) -> Camera:
    """`n` cameras on a sphere of `radius` around `center` `(3,)`, looking at it, placed on a
    Fibonacci lattice (near-uniform); `up` `(3,)` and the other options as in `look_at`.
    Returns one batched `Camera` whose arrays have a leading axis `(n,)` (map over it with
    `jax.vmap`); `camera_at(cams, i)` takes one out."""
    n = _checks.count(n, "n")
    c = _vec3(center, "center")
    radius = _checks.real(radius, "radius", lo=0, lo_open=True)
    golden = np.pi * (3.0 - np.sqrt(5.0))
    cams = []
    for i in range(n):
        zc = 1 - 2 * (i + 0.5) / n
        r = np.sqrt(1 - zc * zc)
        phi = golden * i
        d = np.array([r * np.cos(phi), r * np.sin(phi), zc])
        cams.append(look_at(c + radius * d, c, up=up, image_size=image_size,
                            projection=projection, width=width, fov_y=fov_y, dtype=dtype))
    return stack_cameras(cams)


def stack_cameras(cameras) -> Camera:
    """Stack cameras of one `image_size` and `projection` into a batched `Camera` `(n, ...)`."""
    cams = list(cameras)
    if not cams:
        raise ValueError("cameras must not be empty")
    for i, c in enumerate(cams):
        if not isinstance(c, Camera):
            raise ValueError(f"cameras[{i}] must be a jaxvr.Camera, got {type(c).__name__}")
        if c.eye.ndim != 1:
            raise ValueError(f"cameras[{i}] is already a batch of {c.eye.shape[0]} cameras: "
                             "stack single cameras (camera_at takes one out of a batch)")
    first = cams[0]
    for c in cams:
        if c.image_size != first.image_size or c.projection != first.projection:
            raise ValueError("cameras must share image_size and projection to be stacked")
    return Camera(*(jnp.stack([getattr(c, f) for c in cams])
                    for f in ("eye", "forward", "right", "up", "pixel_size")),
                  first.image_size, first.projection)


def camera_at(cameras: Camera, i: int) -> Camera:
    """Camera `i` of a batched `Camera` (arrays `(n, 3)` -> `(3,)`); `i` in `[-n, n)` (a traced
    integer is not checked; a slice or an index array gives a sub-batch `(k, 3)`)."""
    if not isinstance(cameras, Camera) or cameras.eye.ndim != 2:
        raise ValueError("cameras must be a batched Camera (from orbit or stack_cameras), got "
                         + ("one camera" if isinstance(cameras, Camera)
                            else type(cameras).__name__))
    if not _checks.is_tracer(i) and np.ndim(i) == 0 and not isinstance(i, slice):
        n = cameras.eye.shape[0]
        i = _checks.count(i, "i", minimum=-n, maximum=n - 1)
    return Camera(cameras.eye[i], cameras.forward[i], cameras.right[i], cameras.up[i],
                  cameras.pixel_size[i], cameras.image_size, cameras.projection)
