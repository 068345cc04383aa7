"""Data sets: analytic volumes against their formulas, the two-field circles, real data shapes."""

import importlib.util
import math
import os

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.io import netcdf_file

from jaxvr import datasets
from jaxvr.volume import Volume

from .helpers import assert_close

# ------------------------------------------------------------------------------------------
# Marschner-Lobb


def _ml_by_hand(x, y, z):
    """Marschner & Lobb (Vis '94), f_M = 6, alpha = 1/4, written out independently."""
    alpha, f_m = 0.25, 6.0
    r = math.hypot(x, y)
    rho_r = math.cos(2 * math.pi * f_m * math.cos(math.pi * r / 2))
    return (1 - math.sin(math.pi * z / 2) + alpha * (1 + rho_r)) / (2 * (1 + alpha))


def test_marschner_lobb_geometry_and_dtype():
    vol = datasets.marschner_lobb(17)
    assert vol.shape == (17, 17, 17) and vol.n_fields == 1 and vol.dtype == jnp.float32
    assert vol.spacing == (2 / 16,) * 3 and vol.origin == (-1.0, -1.0, -1.0)
    lo, hi = vol.bounds
    assert_close(lo, (-1, -1, -1), atol=0.0)
    assert_close(hi, (1, 1, 1), atol=1e-15)
    assert datasets.marschner_lobb(5, dtype=jnp.float64).dtype == jnp.float64


def test_marschner_lobb_values_against_the_formula():
    n = 65  # h = 1/32: the grid holds 0, ±0.5 and ±1 exactly
    vol = datasets.marschner_lobb(n, dtype=jnp.float64)
    f = np.asarray(vol.fields[0])
    idx = {-1.0: 0, -0.5: 16, 0.0: 32, 0.5: 48, 1.0: 64}
    hand = {
        (0.0, 0.0, 0.0): 0.6,  # (1 - 0 + 0.25·(1 + cos 12π)) / 2.5
        (0.0, 0.0, 1.0): 0.2,  # (1 - 1 + 0.5) / 2.5
        (0.0, 0.0, -1.0): 1.0,  # (1 + 1 + 0.5) / 2.5
        (1.0, 0.0, 0.0): 0.6,  # r = 1: cos(π/2) = 0, rho_r = 1
    }
    for (x, y, z), value in hand.items():
        assert_close(f[idx[z], idx[y], idx[x]], value, atol=1e-12, what=f"at {(x, y, z)}")
    rng = np.random.default_rng(0)
    h = 2 / (n - 1)
    for k, j, i in rng.integers(0, n, size=(20, 3)):
        x, y, z = -1 + i * h, -1 + j * h, -1 + k * h
        assert_close(f[k, j, i], _ml_by_hand(x, y, z), atol=1e-12, what=f"voxel {(k, j, i)}")
    assert 0.0 <= f.min() and f.max() <= 1.0
    np.testing.assert_allclose(
        datasets.marschner_lobb_function(0.5, -0.5, 0.5), _ml_by_hand(0.5, -0.5, 0.5), atol=1e-15
    )


def test_bad_grid_size_raises():
    with pytest.raises(ValueError, match="n must be"):
        datasets.marschner_lobb(1)
    with pytest.raises(ValueError, match="n must be"):
        datasets.two_field_circles(2.5)


# ------------------------------------------------------------------------------------------
# two-field circles


@pytest.mark.parametrize(("r0", "z0"), [(0.7, 0.3), (0.5, -0.2), (0.9, 0.0), (1.2, 0.8)])
def test_two_field_circle_points_lie_on_both_level_sets(r0, z0):
    n = 33
    vol = datasets.two_field_circles(n, dtype=jnp.float64)
    assert vol.names == ("radius", "height") and vol.shape == (n, n, n)
    pts = datasets.two_field_circles_curve(r0, z0, n_points=40)
    assert pts.shape == (40, 3)
    assert_close(np.linalg.norm(pts, axis=-1), r0, rtol=1e-14)
    assert_close(pts[:, 2], z0, atol=0.0)
    assert bool(np.all(np.asarray(vol.inside(pts))))
    vals = np.asarray(vol.sample(pts))
    # z is linear: trilinear reproduces it exactly.
    assert_close(vals[:, 1], z0, atol=1e-12, what="height on the circle")
    # r = |p| is reproduced to the trilinear error bound (h²/8)·Σ|∂²r/∂x_i²| = h²/(4 r).
    h = 2 / (n - 1)
    bound = h * h / (4 * (r0 - math.sqrt(3) * h))
    assert np.max(np.abs(vals[:, 0] - r0)) <= bound
    # and the level sets really constrain: a circle at another radius samples differently.
    other = datasets.two_field_circles_curve(r0 * 0.8, z0 * 0.8, n_points=40)
    assert np.min(np.abs(np.asarray(vol.sample(other))[:, 0] - r0)) > 10 * bound


@pytest.mark.parametrize(
    ("r0", "z0", "match"), [(0.5, 0.5, "r0"), (0.3, -0.6, "r0"), (2.0, 0.1, "outside")]
)
def test_two_field_circles_curve_rejects_impossible_circles(r0, z0, match):
    with pytest.raises(ValueError, match=match):
        datasets.two_field_circles_curve(r0, z0)


# ------------------------------------------------------------------------------------------
# textured isosurface and default scene


@pytest.mark.parametrize("direction", [(0.0, 0.0, 1.0), (1.0, -2.0, 0.5)])
def test_textured_isosurface_appends_a_normalised_linear_coordinate(direction):
    base = Volume(np.zeros((5, 6, 7)), spacing=(0.5, 1.0, 2.0), origin=(1.0, -1.0, 0.0))
    vol = datasets.textured_isosurface(base, direction=direction)
    assert vol.n_fields == 2 and vol.names == ("field0", "texture") and vol.dtype == base.dtype
    d = np.asarray(direction) / np.linalg.norm(direction)
    lo, hi = (np.asarray(b) for b in base.bounds)
    corners = np.array(
        [[a, b, c] for a in (lo[0], hi[0]) for b in (lo[1], hi[1]) for c in (lo[2], hi[2])]
    )
    pmin, pmax = (corners @ d).min(), (corners @ d).max()
    rng = np.random.default_rng(1)
    pts = lo + rng.uniform(size=(30, 3)) * (hi - lo)
    assert_close(np.asarray(vol.sample(pts))[:, 1], (pts @ d - pmin) / (pmax - pmin), atol=1e-12)
    assert_close(vol.value_range(field=1), (0.0, 1.0), atol=1e-12)
    with pytest.raises(ValueError, match="direction"):
        datasets.textured_isosurface(base, direction=(0, 0, 0))


def test_textured_isosurface_on_marschner_lobb_is_float32():
    vol = datasets.textured_isosurface(datasets.marschner_lobb(9))
    assert vol.dtype == jnp.float32 and vol.n_fields == 2
    z = -1 + (2 / 8) * np.arange(9)
    assert_close(vol.fields[1][:, 0, 0], (z + 1) / 2, atol=1e-7)


def test_default_scene_is_deterministic_two_field_and_float32():
    a, b = datasets.default_scene(), datasets.default_scene()
    assert a.shape == (64, 64, 64) and a.n_fields == 2 and a.dtype == jnp.float32
    assert a.names == ("density", "gradient_magnitude")
    np.testing.assert_array_equal(np.asarray(a.fields), np.asarray(b.fields))
    ml = datasets.marschner_lobb(64)
    np.testing.assert_array_equal(np.asarray(a.fields[0]), np.asarray(ml.fields[0]))
    np.testing.assert_array_equal(np.asarray(a.fields[1]), np.asarray(ml.gradient_magnitude()))


# ------------------------------------------------------------------------------------------
# real data (DESIGN §6): these files are installed on the project machines and in CI


def _require(path, how):
    if not os.path.exists(path):
        pytest.skip(f"{path} absent: {how}")


def test_ct_head_shape_spacing_and_hounsfield_range():
    _require(datasets.CT_HEAD_PATH, "apt-get install invesalius-examples")
    vol = datasets.ct_head()
    assert vol.shape == (108, 256, 256) and vol.dtype == jnp.float32 and vol.names == ("ct",)
    assert_close(vol.spacing, (0.957, 0.957, 1.5), atol=5e-4)
    assert vol.value_range(field=0) == (-1024.0, 2986.0)
    small = datasets.ct_head(downsample=4)
    assert small.shape == (27, 64, 64)
    assert_close(small.spacing, np.asarray(vol.spacing) * 4, rtol=1e-12)


def test_mri_head_shape_spacing_and_orientation():
    """The file stores coronal slices (affine: i -> -x, j -> +z, k -> +y, RAS; in ITK's LPS
    frame i -> +x, j -> +z, k -> -y); read_nifti places them in LPS as SimpleITK does, so the
    volume's axes are world (LPS) x, y, z with the head up along +z."""
    _require(datasets.MRI_HEAD_PATH, "apt-get install insighttoolkit5-examples")
    import SimpleITK as sitk

    vol = datasets.mri_head()
    assert vol.shape == (128, 62, 128) and vol.dtype == jnp.float32 and vol.names == ("t1",)
    # LPS: y = 254 - 3 k runs backwards, so the origin is k = 61's y, 254 - 183
    assert vol.spacing == (2.0, 3.0, 2.0) and vol.origin == (0.0, 71.0, 0.0)
    lo, hi = vol.value_range(field=0)
    assert lo >= 0.0 and hi > 100.0
    img = sitk.ReadImage(datasets.MRI_HEAD_PATH)  # the independent reference: ITK's reader
    raw = sitk.GetArrayFromImage(img)  # (k, j, i)
    values = np.asarray(vol.fields[0])
    rng = np.random.default_rng(0)
    for i, j, k in rng.integers(0, (128, 128, 62), size=(20, 3)):
        point = img.TransformIndexToPhysicalPoint((int(i), int(j), int(k)))
        ix, iy, iz = ((np.array(point) - vol.origin) / vol.spacing).round().astype(int)
        assert values[iz, iy, ix] == raw[k, j, i]
    assert datasets.mri_head(downsample=2).shape == (64, 31, 64)


def test_mni152_shape_or_install_message(monkeypatch):
    spec = importlib.util.find_spec("nilearn")
    if spec is None:
        with pytest.raises(FileNotFoundError, match="pip install nilearn"):
            datasets.mni152()
        pytest.skip("nilearn not installed (pip install nilearn): the template is absent")
    vol = datasets.mni152(downsample=3)
    assert vol.shape == (63, 77, 65) and vol.dtype == jnp.float32
    # the file's affine (MNI space, voxel 0 at RAS (-98, -134, -72)) in LPS: x and y flipped,
    # the origin at the far corner in i and j (LPS x = 98 - i, y = 134 - j)
    assert datasets.mni152().origin == (-98.0, -98.0, -72.0)


def test_mni152_message_when_nilearn_absent(monkeypatch):
    real_find_spec = importlib.util.find_spec

    def no_nilearn(name, *args):
        return None if name == "nilearn" else real_find_spec(name, *args)

    monkeypatch.setattr(importlib.util, "find_spec", no_nilearn)
    with pytest.raises(FileNotFoundError, match="PyPI package nilearn.*pip install nilearn"):
        datasets.mni152()


@pytest.mark.parametrize("variable", ["t", "rhumidity", "var3"])
def test_climate_variables(variable):
    _require(datasets.CLIMATE_PATH, "apt-get install libncarg-data")
    vol = datasets.climate(variable=variable)
    assert vol.shape == (17, 96, 192) and vol.names == (variable,) and vol.dtype == jnp.float32
    with netcdf_file(datasets.CLIMATE_PATH, "r", mmap=False) as f:
        ref = np.array(f.variables[variable].data[0], dtype=np.float32)
    np.testing.assert_array_equal(np.asarray(vol.fields[0]), ref)


@pytest.mark.parametrize(
    ("loader", "package"),
    [
        (datasets.ct_head, "apt-get install -y --no-install-recommends invesalius-examples"),
        (datasets.mri_head, "apt-get install -y --no-install-recommends insighttoolkit5-examples"),
        (datasets.climate, "apt-get install -y --no-install-recommends libncarg-data"),
        (datasets.mni152, "pip install nilearn"),
    ],
)
def test_missing_files_name_the_package_and_install_command(tmp_path, loader, package):
    with pytest.raises(FileNotFoundError, match=package.replace("-", r"\-")):
        loader(path=str(tmp_path / "absent"))


def test_bad_downsample_raises():
    with pytest.raises(ValueError, match="downsample"):
        datasets.ct_head(downsample=0)
    with pytest.raises(ValueError, match="downsample"):
        datasets.climate(downsample=1.5)
