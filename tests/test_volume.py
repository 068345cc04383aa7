"""Volume: construction and its checks, geometry, gradient magnitude, the reference sampler."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.ndimage

from jaxvr.volume import Volume

from .helpers import assert_close, assert_finite, check_jvp_against_fd

SPACING = (0.5, 1.25, 2.0)
ORIGIN = (-1.0, 3.0, 0.25)


def _random_volume(rng, shape=(5, 6, 7), n_fields=2, dtype=np.float64):
    fields = rng.standard_normal((n_fields, *shape)).astype(dtype)
    return fields, Volume(fields, spacing=SPACING, origin=ORIGIN)


def _index_coords(points, spacing=SPACING, origin=ORIGIN):
    """World (..., 3) xyz -> (3, ...) array-index coordinates (k, j, i) for map_coordinates."""
    p = np.asarray(points, dtype=np.float64)
    i = (p[..., 0] - origin[0]) / spacing[0]
    j = (p[..., 1] - origin[1]) / spacing[1]
    k = (p[..., 2] - origin[2]) / spacing[2]
    return np.stack([k, j, i])


def _random_points(rng, vol, shape, *, margin=0.0):
    lo, hi = (np.asarray(b) for b in vol.bounds)
    span = hi - lo
    u = rng.uniform(-margin, 1.0 + margin, size=(*shape, 3))
    return lo + u * span


# ------------------------------------------------------------------------------------------
# construction


def test_constructor_accepts_single_stacked_and_sequence():
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((2, 3, 4, 5))
    one = Volume(a)
    stacked = Volume(np.stack([a, b]))
    seq = Volume([a, jnp.asarray(b)])
    assert one.n_fields == 1 and one.shape == (3, 4, 5)
    assert stacked.n_fields == 2 and seq.n_fields == 2
    np.testing.assert_array_equal(np.asarray(seq.fields), np.asarray(stacked.fields))
    np.testing.assert_array_equal(np.asarray(one.fields[0]), a)
    assert one.names == ("field0",) and seq.names == ("field0", "field1")
    assert Volume(a, names=("density",)).names == ("density",)


def test_float_dtype_kept_and_integers_become_float32():
    a = np.arange(2 * 3 * 4).reshape(2, 3, 4)
    assert Volume(a.astype(np.float32)).dtype == jnp.float32
    assert Volume(a.astype(np.float64)).dtype == jnp.float64
    assert Volume(jnp.asarray(a, dtype=jnp.float32)).dtype == jnp.float32
    assert Volume(a.astype(np.int16)).dtype == jnp.float32
    assert Volume(a.astype(np.uint8) > 3).dtype == jnp.float32
    # A sequence takes the first field's dtype.
    assert Volume([a.astype(np.float32), a.astype(np.int32)]).dtype == jnp.float32


@pytest.mark.parametrize(
    ("fields", "match"),
    [
        (np.zeros((4, 4)), "fields"),
        (np.zeros((1, 2, 3, 4, 5)), "fields"),
        (np.zeros((4, 3, 3, 3)), "F in 1..3"),
        (np.zeros((3, 1, 4)), "fields.*>= 2"),
        ([np.zeros((3, 3, 3)), np.zeros((3, 3, 4))], r"fields\[1\].*\(3, 3, 4\).*\(3, 3, 3\)"),
        ([np.zeros((3, 3, 3))] * 4, "fields"),
        (np.zeros((2, 2, 2), dtype=np.complex64), "fields.*complex"),
    ],
)
def test_bad_shapes_raise_naming_fields(fields, match):
    with pytest.raises(ValueError, match=match):
        Volume(fields)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_values_raise(bad):
    a = np.zeros((3, 3, 3))
    a[1, 2, 0] = bad
    with pytest.raises(ValueError, match="fields.*non-finite"):
        Volume(a)
    with pytest.raises(ValueError, match="fields.*non-finite"):
        Volume(jnp.asarray(a))


def test_finite_check_skipped_for_tracers():
    a = np.zeros((3, 3, 3))
    a[0, 0, 0] = np.nan
    out = jax.jit(lambda f: Volume(f).fields)(a)  # no concrete values: no check, no error
    assert out.shape == (1, 3, 3, 3)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"spacing": (1.0, 0.0, 1.0)}, "spacing.*> 0"),
        ({"spacing": (1.0, -2.0, 1.0)}, "spacing.*> 0"),
        ({"spacing": (1.0, 1.0)}, "spacing.*3 entries"),
        ({"spacing": (1.0, np.nan, 1.0)}, "spacing.*finite"),
        ({"origin": (0.0, np.inf, 0.0)}, "origin.*finite"),
        ({"origin": 3.0}, "origin"),
        ({"names": ("a", "b")}, "names"),
        ({"names": ("a",) * 1}, None),
    ],
)
def test_bad_geometry_and_names_raise(kwargs, match):
    a = np.zeros((3, 3, 3))
    if match is None:
        Volume(a, **kwargs)
        return
    with pytest.raises(ValueError, match=match):
        Volume(a, **kwargs)


def test_duplicate_names_raise():
    a = np.zeros((3, 3, 3))
    with pytest.raises(ValueError, match="names.*distinct"):
        Volume([a, a], names=("x", "x"))


def test_volume_is_a_pytree_with_static_geometry():
    _, vol = _random_volume(np.random.default_rng(1))
    leaves, treedef = jax.tree_util.tree_flatten(vol)
    assert len(leaves) == 1 and leaves[0].shape == (2, 5, 6, 7)
    rebuilt = jax.tree_util.tree_unflatten(treedef, [leaves[0] * 2])
    assert rebuilt.spacing == SPACING and rebuilt.origin == ORIGIN and rebuilt.names == vol.names


# ------------------------------------------------------------------------------------------
# geometry


def test_bounds_center_diagonal():
    vol = Volume(np.zeros((5, 6, 7)), spacing=SPACING, origin=ORIGIN)
    lo, hi = vol.bounds
    expected_hi = (
        ORIGIN[0] + 6 * SPACING[0],
        ORIGIN[1] + 5 * SPACING[1],
        ORIGIN[2] + 4 * SPACING[2],
    )
    assert lo == ORIGIN
    assert_close(hi, expected_hi, rtol=1e-15)
    assert_close(vol.center, 0.5 * (np.asarray(lo) + np.asarray(expected_hi)), rtol=1e-15)
    assert_close(vol.extent, np.asarray(expected_hi) - np.asarray(ORIGIN), rtol=1e-15)
    assert_close(vol.diagonal, np.linalg.norm(np.asarray(expected_hi) - ORIGIN), rtol=1e-15)


def test_inside_mask_is_the_closed_box():
    vol = Volume(np.zeros((5, 6, 7)), spacing=SPACING, origin=ORIGIN)
    lo, hi = (np.asarray(b) for b in vol.bounds)
    pts = np.stack([lo, hi, 0.5 * (lo + hi), lo - [1e-9, 0, 0], hi + [0, 0, 1e-9], lo + [0, -1, 0]])
    np.testing.assert_array_equal(np.asarray(vol.inside(pts)), [1, 1, 1, 0, 0, 0])
    rng = np.random.default_rng(2)
    p = _random_points(rng, vol, (50,), margin=0.3)
    ref = np.all((p >= lo) & (p <= hi), axis=-1)
    np.testing.assert_array_equal(np.asarray(vol.inside(p)), ref)


# ------------------------------------------------------------------------------------------
# sampling


def test_sample_matches_scipy_trilinear_at_random_points():
    rng = np.random.default_rng(3)
    fields, vol = _random_volume(rng)
    pts = _random_points(rng, vol, (4, 25))
    got = np.asarray(vol.sample(pts))
    assert got.shape == (4, 25, 2)
    coords = _index_coords(pts)
    for f in range(2):
        ref = scipy.ndimage.map_coordinates(fields[f], coords, order=1)
        assert_close(got[..., f], ref, atol=1e-12, what=f"field {f}")


def test_sample_exact_at_voxel_centres():
    rng = np.random.default_rng(4)
    fields, vol = _random_volume(rng)
    k, j, i = np.meshgrid(*(np.arange(n) for n in vol.shape), indexing="ij")
    pts = np.stack(
        [ORIGIN[0] + i * SPACING[0], ORIGIN[1] + j * SPACING[1], ORIGIN[2] + k * SPACING[2]],
        axis=-1,
    )
    got = np.asarray(vol.sample(pts))
    assert_close(np.moveaxis(got, -1, 0), fields, atol=1e-12)


def test_sample_clamps_outside_points_to_the_box():
    rng = np.random.default_rng(5)
    fields, vol = _random_volume(rng)
    pts = _random_points(rng, vol, (60,), margin=0.5)
    lo, hi = (np.asarray(b) for b in vol.bounds)
    clamped = np.clip(pts, lo, hi)
    got = np.asarray(vol.sample(pts))
    assert_close(got, np.asarray(vol.sample(clamped)), atol=0.0)
    ref = scipy.ndimage.map_coordinates(fields[0], _index_coords(pts), order=1, mode="nearest")
    assert_close(got[..., 0], ref, atol=1e-12)


def test_sample_keeps_float32_and_casts_points():
    rng = np.random.default_rng(6)
    _, vol = _random_volume(rng, dtype=np.float32)
    pts = _random_points(rng, vol, (10,))  # float64 points
    out = vol.sample(pts)
    assert out.dtype == jnp.float32
    assert vol.gradient_magnitude().dtype == jnp.float32
    assert vol.sample(np.zeros((3,), dtype=np.int32)).shape == (2,)


def test_sample_rejects_bad_points():
    _, vol = _random_volume(np.random.default_rng(7))
    with pytest.raises(ValueError, match="points.*\\(\\.\\.\\., 3\\)"):
        vol.sample(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="points"):
        vol.inside(np.zeros((3, 4)))


def test_sample_is_jit_and_vmap_friendly():
    rng = np.random.default_rng(8)
    _, vol = _random_volume(rng)
    pts = jnp.asarray(_random_points(rng, vol, (6, 9)))
    eager = vol.sample(pts)
    jitted = jax.jit(lambda v, p: v.sample(p))(vol, pts)
    mapped = jax.vmap(vol.sample)(pts)
    assert_close(jitted, eager, atol=1e-14)
    assert_close(mapped, eager, atol=1e-14)


def test_sample_derivative_wrt_fields_matches_finite_differences():
    rng = np.random.default_rng(9)
    fields, vol = _random_volume(rng)
    pts = jnp.asarray(_random_points(rng, vol, (12,)))

    @jax.jit
    def f(x):
        return Volume(x, spacing=SPACING, origin=ORIGIN).sample(pts)

    x = jnp.asarray(fields)
    v = jnp.asarray(rng.standard_normal(fields.shape))
    check_jvp_against_fd(f, x, v)
    # Reverse mode: the weights of a point sum to one per field.
    g = jax.grad(lambda x: f(x)[0, 1])(x)
    assert_close(jnp.sum(g[1]), 1.0, atol=1e-12)
    assert_close(jnp.sum(g[0]), 0.0, atol=1e-12)


# ------------------------------------------------------------------------------------------
# gradient magnitude and derived fields


def _world_grid(shape, spacing=SPACING, origin=ORIGIN):
    k, j, i = np.meshgrid(*(np.arange(n, dtype=np.float64) for n in shape), indexing="ij")
    return origin[0] + i * spacing[0], origin[1] + j * spacing[1], origin[2] + k * spacing[2]


def test_gradient_magnitude_of_a_linear_field_is_the_closed_form():
    x, y, z = _world_grid((5, 6, 7))
    a, b, c = 0.7, -1.3, 2.1
    vol = Volume(a * x + b * y + c * z + 0.5, spacing=SPACING, origin=ORIGIN)
    g = np.asarray(vol.gradient_magnitude())
    assert g.shape == (5, 6, 7)
    assert_close(g, np.full(g.shape, np.sqrt(a * a + b * b + c * c)), rtol=1e-12)


def test_gradient_magnitude_matches_numpy_gradient():
    x, y, z = _world_grid((6, 5, 8))
    f = np.sin(x) * y**2 + np.cos(z * x)
    vol = Volume(f, spacing=SPACING, origin=ORIGIN)
    gz, gy, gx = np.gradient(f, SPACING[2], SPACING[1], SPACING[0])  # edge_order=1
    assert_close(vol.gradient_magnitude(), np.sqrt(gx**2 + gy**2 + gz**2), rtol=1e-12, atol=1e-14)


def test_gradient_magnitude_derivative_finite_on_flat_field():
    flat = jnp.ones((1, 3, 4, 5))
    g = jax.grad(lambda f: jnp.sum(Volume(f).gradient_magnitude()))(flat)
    assert_finite(g, what="d|grad f|/df at |grad f| = 0")


def test_with_field_and_with_gradient_magnitude():
    rng = np.random.default_rng(10)
    fields, vol = _random_volume(rng, n_fields=1)
    two = vol.with_gradient_magnitude()
    assert two.n_fields == 2 and two.names == ("field0", "|grad field0|")
    assert two.spacing == vol.spacing and two.origin == vol.origin
    assert_close(two.fields[1], vol.gradient_magnitude(), atol=0.0)
    three = two.with_field(np.arange(5 * 6 * 7).reshape(5, 6, 7), name="index")
    assert three.dtype == vol.dtype and three.names[-1] == "index"
    with pytest.raises(ValueError, match="array.*at most 3"):
        three.with_field(fields[0], name="four")
    with pytest.raises(ValueError, match=r"array.*\(5, 6, 6\).*\(5, 6, 7\)"):
        two.with_field(np.zeros((5, 6, 6)), name="bad")
    with pytest.raises(ValueError, match="names.*distinct"):
        two.with_field(fields[0], name="field0")


def test_field_selection_by_index_and_name():
    rng = np.random.default_rng(11)
    fields, vol = _random_volume(rng)
    vol = Volume(fields, names=("a", "b"))
    assert vol.value_range(field="b") == vol.value_range(field=1) == vol.value_range(field=-1)
    assert vol.value_range(field=0) == (float(fields[0].min()), float(fields[0].max()))
    with pytest.raises(ValueError, match="field"):
        vol.value_range(field=2)
    with pytest.raises(ValueError, match="field 'c'"):
        vol.gradient_magnitude(field="c")


def test_normalized_maps_lo_hi_to_zero_one():
    rng = np.random.default_rng(12)
    fields, vol = _random_volume(rng)
    lo, hi = vol.value_range(field=1)
    norm = vol.normalized(1, lo, hi)
    assert_close(norm.value_range(field=1), (0.0, 1.0), atol=1e-14)
    assert_close(norm.fields[0], fields[0], atol=0.0)
    assert_close(vol.normalized(0, -2.0, 2.0).fields[0], (fields[0] + 2.0) / 4.0, rtol=1e-15)
    with pytest.raises(ValueError, match="lo and hi"):
        vol.normalized(0, 1.0, 1.0)
    with pytest.raises(ValueError, match="lo and hi"):
        vol.normalized(0, 0.0, np.nan)


def test_downsampled_is_a_block_mean_with_consistent_geometry():
    rng = np.random.default_rng(13)
    fields, vol = _random_volume(rng, shape=(7, 8, 9))
    d = vol.downsampled(2)
    assert d.shape == (3, 4, 4)
    ref = fields[:, :6, :8, :8].reshape(2, 3, 2, 4, 2, 4, 2).mean(axis=(2, 4, 6))
    assert_close(d.fields, ref, atol=1e-14)
    # A linear field's block mean is its value at the block centre: geometry must agree.
    x, y, z = _world_grid((7, 8, 9))
    lin = Volume(x - 2 * y + 0.5 * z, spacing=SPACING, origin=ORIGIN)
    lind = lin.downsampled(2)
    xd, yd, zd = _world_grid(lind.shape, lind.spacing, lind.origin)
    assert_close(lind.fields[0], xd - 2 * yd + 0.5 * zd, atol=1e-12)
    assert vol.downsampled(1) is vol
    with pytest.raises(ValueError, match="downsample"):
        vol.downsampled(4)  # leaves nz = 1
    with pytest.raises(ValueError, match="downsample"):
        vol.downsampled(0)
