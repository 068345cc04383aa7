"""Volumes to render: analytic test volumes, synthetic two-field scenes and real data by name.

Analytic and synthetic volumes are computed in float64 NumPy and cast once to `dtype` (float32
by default), so they are deterministic and identical across machines. Real data sets are loaded
from the system paths where their packages install them (DESIGN §6); they are not vendored. Each
loader takes `path=` to read a copy elsewhere, and `downsample=` (a block-mean factor, see
`Volume.downsampled`) to keep tests small. A missing file raises `FileNotFoundError` naming the
package that provides it and the command that installs it.
"""

from __future__ import annotations

import importlib.util
import math
import os
from collections.abc import Sequence

import jax.numpy as jnp
import numpy as np

from jaxvr import _checks, io
from jaxvr.volume import Volume

__all__ = [
    "CT_HEAD_PATH",
    "CLIMATE_PATH",
    "MNI152_RELATIVE_PATH",
    "MRI_HEAD_PATH",
    "climate",
    "ct_head",
    "default_scene",
    "marschner_lobb",
    "marschner_lobb_function",
    "mni152",
    "mri_head",
    "textured_isosurface",
    "two_field_circles",
    "two_field_circles_curve",
]

CT_HEAD_PATH = "/usr/share/doc/invesalius-examples/examples/Cranium.inv3"
MRI_HEAD_PATH = "/usr/share/doc/insighttoolkit5-examples/examples/Data/KmeansTest_T1UCharRaw.nii.gz"
CLIMATE_PATH = "/usr/share/ncarg/data/nug/rectilinear_grid_3D.nc"
MNI152_RELATIVE_PATH = "datasets/data/mni_icbm152_t1_tal_nlin_sym_09a_converted.nii.gz"

# Marschner & Lobb, "An evaluation of reconstruction filters for volume rendering", Vis '94.
ML_F_M = 6.0
ML_ALPHA = 0.25


def _grid_axis(n: int) -> np.ndarray:
    """`n` voxel-centre coordinates on [-1, 1] (float64)."""
    return -1.0 + (2.0 / (n - 1)) * np.arange(n, dtype=np.float64)


def _check_n(n, name: str = "n") -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2:
        raise ValueError(f"{name} must be an integer >= 2 (grid points per axis); got {n!r}")
    # the coordinate grids and fields in float64 while they are built: about 8 numbers per voxel
    _checks.fits_in_memory(8.0 * 8 * float(n) ** 3, f"a {n}^3 grid", name)
    return int(n)


def _unit_cube_grid(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World `(x, y, z)` of every voxel of an `n³` grid on [-1, 1]³, each `(n, n, n)` (z, y, x)."""
    a = _grid_axis(n)
    z, y, x = np.meshgrid(a, a, a, indexing="ij")
    return x, y, z


def _cast(a: np.ndarray, dtype) -> jnp.ndarray:
    return jnp.asarray(a.astype(_checks.float_dtype(dtype)))


def marschner_lobb_function(x, y, z, *, f_m: float = ML_F_M, alpha: float = ML_ALPHA):
    """The Marschner–Lobb function (NumPy, any broadcastable shapes, float64).

    `ρ = (1 − sin(πz/2) + α(1 + ρ_r(√(x² + y²)))) / (2(1 + α))` with
    `ρ_r(r) = cos(2π f_M cos(πr/2))`; values lie in [0, 1].
    """
    x, y, z = (np.asarray(v, dtype=np.float64) for v in (x, y, z))
    r = np.sqrt(x * x + y * y)
    rho_r = np.cos(2.0 * np.pi * f_m * np.cos(0.5 * np.pi * r))
    return (1.0 - np.sin(0.5 * np.pi * z) + alpha * (1.0 + rho_r)) / (2.0 * (1.0 + alpha))


def marschner_lobb(n: int, *, dtype=jnp.float32) -> Volume:
    """The Marschner–Lobb test volume sampled on an `n³` grid over [-1, 1]³ (DESIGN §6).

    `f_M = 6`, `α = 0.25`; spacing `2/(n-1)` on every axis, origin `(-1, -1, -1)`, so the box of
    voxel centres is exactly [-1, 1]³. One field `"density"`, `(n, n, n)`, values in [0, 1].
    """
    n = _check_n(n)
    x, y, z = _unit_cube_grid(n)
    h = 2.0 / (n - 1)
    return Volume(
        _cast(marschner_lobb_function(x, y, z), dtype),
        spacing=(h, h, h),
        origin=(-1.0, -1.0, -1.0),
        names=("density",),
    )


def two_field_circles(n: int, *, dtype=jnp.float32) -> Volume:
    """A two-field scene on [-1, 1]³ whose 2-D TF peaks lie on known circles.

    Field 0 `"radius"` is `r = |p|`, the world distance from the centre (0 at the centre, 1 on
    the inscribed sphere, √3 at the corners); field 1 `"height"` is `z` in [-1, 1]. The level sets
    `r = r0` (a sphere) and `z = z0` (a plane) meet in the circle of radius `√(r0² − z0²)` at
    height `z0` around the z axis, so a TF peaked at `(r0, z0)` lights exactly that circle
    (`two_field_circles_curve`). `z` is linear, so its trilinear samples are exact; `r` is
    reproduced to `O(h²)` with `h = 2/(n-1)`. Grid `(n, n, n)`, spacing `2/(n-1)`, origin
    `(-1, -1, -1)`.
    """
    n = _check_n(n)
    x, y, z = _unit_cube_grid(n)
    r = np.sqrt(x * x + y * y + z * z)
    h = 2.0 / (n - 1)
    return Volume(
        [_cast(r, dtype), _cast(z, dtype)],
        spacing=(h, h, h),
        origin=(-1.0, -1.0, -1.0),
        names=("radius", "height"),
    )


def two_field_circles_curve(r0: float, z0: float, *, n_points: int = 64) -> np.ndarray:
    """World points `(n_points, 3)` (float64 NumPy) on the circle where `r = r0` meets `z = z0`.

    The circle is `(ρ cos θ, ρ sin θ, z0)` with `ρ = √(r0² − z0²)` and
    `θ = 2π k / n_points`, `k = 0 … n_points−1`. Needs `|z0| < r0` and `ρ <= 1` (the circle
    inside the box [-1, 1]³ of `two_field_circles`).
    """
    r0, z0 = float(r0), float(z0)
    if not (math.isfinite(r0) and math.isfinite(z0)) or not abs(z0) < r0:
        raise ValueError(f"r0 and z0 must be finite with |z0| < r0; got r0={r0}, z0={z0}")
    rho = math.sqrt(r0 * r0 - z0 * z0)
    if rho > 1.0 or abs(z0) > 1.0:
        raise ValueError(
            f"r0={r0}, z0={z0} give a circle of radius {rho:.4g} at z={z0} outside [-1, 1]^3"
        )
    if isinstance(n_points, bool) or not isinstance(n_points, (int, np.integer)) or n_points < 1:
        raise ValueError(f"n_points must be a positive integer; got {n_points!r}")
    theta = 2.0 * np.pi * np.arange(int(n_points), dtype=np.float64) / n_points
    return np.stack([rho * np.cos(theta), rho * np.sin(theta), np.full_like(theta, z0)], axis=-1)


def textured_isosurface(
    volume: Volume,
    *,
    direction: Sequence[float] = (0.0, 0.0, 1.0),
    name: str = "texture",
) -> Volume:
    """Append a smooth "texture coordinate" field so a 2-D TF textures an isosurface (Fig. 6):
    fields `(F, nz, ny, nx)` -> `(F + 1, nz, ny, nx)`.

    The new field is the normalised world coordinate along `direction`,
    `t(p) = (p·d̂ − min_box p·d̂) / (max_box p·d̂ − min_box p·d̂)`, in [0, 1] over the box of voxel
    centres; it is linear, so trilinear samples reproduce it exactly. A 2-D TF that is a narrow
    peak in field 0 at the isovalue times a 1-D stripe pattern in `t` (bins alternately opaque
    and clear) draws the isosurface of field 0 with stripes perpendicular to `direction`: the
    paper's Fig. 6 construction. `volume` keeps its fields; the result has one more field
    (cast to `volume.dtype`), so `volume` may have at most 2.
    """
    if not isinstance(volume, Volume):
        raise ValueError(f"volume must be a jaxvr.Volume, got {type(volume).__name__}")
    d = np.asarray(direction, dtype=np.float64)
    if d.shape != (3,) or not np.all(np.isfinite(d)) or not np.any(d != 0):
        raise ValueError(
            f"direction must be a finite non-zero 3-vector (x, y, z); got {direction!r}"
        )
    d = d / np.linalg.norm(d)
    nz, ny, nx = volume.shape
    (ox, oy, oz), (sx, sy, sz) = volume.origin, volume.spacing
    x = ox + sx * np.arange(nx, dtype=np.float64)
    y = oy + sy * np.arange(ny, dtype=np.float64)
    z = oz + sz * np.arange(nz, dtype=np.float64)
    proj = d[0] * x[None, None, :] + d[1] * y[None, :, None] + d[2] * z[:, None, None]
    lo, hi = volume.bounds
    corners = [
        d[0] * cx + d[1] * cy + d[2] * cz
        for cx in (lo[0], hi[0])
        for cy in (lo[1], hi[1])
        for cz in (lo[2], hi[2])
    ]
    pmin, pmax = min(corners), max(corners)
    t = (proj - pmin) / (pmax - pmin)
    return volume.with_field(t.astype(np.dtype(volume.dtype)), name=name)


def default_scene(*, n: int = 64) -> Volume:
    """The bundled default scene: Marschner–Lobb density and its gradient magnitude, fields
    `(2, n, n, n)`.

    Two fields on [-1, 1]³ (float32): `"density"` in [0, 1] and `"gradient_magnitude"`
    (`|∇ρ|` in world units by finite differences). Needs no data files; deterministic.
    """
    return marschner_lobb(n).with_gradient_magnitude(field=0, name="gradient_magnitude")


# --------------------------------------------------------------------------------------------
# Real data (DESIGN §6)


def _apt_missing(what: str, path: str, package: str) -> FileNotFoundError:
    return FileNotFoundError(
        f"{what}: {path} not found. It ships in the Debian package {package}: install it with "
        f"`apt-get install -y --no-install-recommends {package}` (as root, after "
        f"`apt-get update`; where /usr/share/doc is excluded, `apt-get download {package}` and "
        f"`dpkg -x` the .deb into /), or pass path= to a copy."
    )


def _check_downsample(downsample) -> int:
    if isinstance(downsample, bool) or not isinstance(downsample, (int, np.integer)):
        raise ValueError(f"downsample must be an integer >= 1; got {downsample!r}")
    if downsample < 1:
        raise ValueError(f"downsample must be an integer >= 1; got {downsample!r}")
    return int(downsample)


def ct_head(*, downsample: int = 1, path: str | None = None) -> Volume:
    """CT head (InVesalius `Cranium.inv3`), Hounsfield units as float32.

    Full size `(108, 256, 256)` (z, y, x), spacing `(0.957, 0.957, 1.5)` mm (x, y, z) from the
    file, values −1024 … 2986 HU; one field `"ct"`. From the Debian package
    `invesalius-examples` (GPL-2, not vendored). `downsample` is a block-mean factor.
    """
    downsample = _check_downsample(downsample)
    path = CT_HEAD_PATH if path is None else os.fspath(path)
    if not os.path.exists(path):
        raise _apt_missing("ct_head", path, "invesalius-examples")
    return io.read_inv3(path).downsampled(downsample)


def mri_head(*, downsample: int = 1, path: str | None = None) -> Volume:
    """MRI T1 head with scalp (ITK `KmeansTest_T1UCharRaw.nii.gz`) as float32.

    Read with `io.read_nifti`, which honours the file's affine in ITK's LPS frame (as every
    reader, and as SimpleITK reads the file): the file stores coronal slices (index axes along
    +x, +z, −y of LPS), so the volume is `(128, 62, 128)` (z, y, x) in LPS, spacing `(2, 3, 2)`
    mm (x, y, z), origin `(0, 71, 0)` mm, head up along +z.
    One field `"t1"`. From the Debian package `insighttoolkit5-examples` (Apache-2.0).
    """
    downsample = _check_downsample(downsample)
    path = MRI_HEAD_PATH if path is None else os.fspath(path)
    if not os.path.exists(path):
        raise _apt_missing("mri_head", path, "insighttoolkit5-examples")
    return io.read_nifti(path, names=("t1",)).downsampled(downsample)


def mni152(*, downsample: int = 1, path: str | None = None) -> Volume:
    """MNI ICBM152 2009a T1 brain template (shipped inside the PyPI `nilearn` wheel), float32.

    Full size `(189, 233, 197)` (z, y, x), spacing 1 mm, origin `(−98, −98, −72)` mm: the
    file's affine (MNI space, voxel `(0, 0, 0)` at RAS `(−98, −134, −72)`) in ITK's LPS frame,
    where the x and y index axes run backwards and so are flipped; one field `"t1"`. The file
    is found in the installed `nilearn` package without importing it (`pip install nilearn`);
    `path=` reads a copy elsewhere.
    """
    downsample = _check_downsample(downsample)
    if path is None:
        spec = importlib.util.find_spec("nilearn")
        if spec is None or not spec.submodule_search_locations:
            raise FileNotFoundError(
                "mni152: the template ships in the PyPI package nilearn, which is not installed: "
                "pip install nilearn (or pass path= to "
                "mni_icbm152_t1_tal_nlin_sym_09a_converted.nii.gz)"
            )
        path = os.path.join(list(spec.submodule_search_locations)[0], MNI152_RELATIVE_PATH)
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(
            f"mni152: {path} not found; it ships in the PyPI package nilearn: pip install nilearn"
        )
    return io.read_nifti(path, names=("t1",)).downsampled(downsample)


def climate(
    *,
    variable: str = "t",
    downsample: int = 1,
    spacing: Sequence[float] = (1.0, 1.0, 1.0),
    path: str | None = None,
) -> Volume:
    """A climate simulation field (NCL `rectilinear_grid_3D.nc`), float32.

    `variable` is `"t"` (temperature, K), `"rhumidity"` (relative humidity) or `"var3"`.
    Full size `(17, 96, 192)` (level, latitude, longitude) on the index grid scaled by
    `spacing` (the file's pressure levels and Gaussian latitudes are not uniform); one field
    named `variable`. From the Debian package `libncarg-data`.
    """
    downsample = _check_downsample(downsample)
    path = CLIMATE_PATH if path is None else os.fspath(path)
    if not os.path.exists(path):
        raise _apt_missing("climate", path, "libncarg-data")
    return io.read_netcdf(path, variable, spacing=spacing).downsampled(downsample)
