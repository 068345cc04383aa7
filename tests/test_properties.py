"""Generated inputs over the public API (issue 27): for finite input in the documented ranges
(extinction from 0 to float32's largest; cameras from `look_at` with the eye inside the volume
to 1e6 away, any up, widths 1e-5 .. 1e5, fields of view 0.5 .. 170 degrees; field values inside
and outside the TF's domain at scales 1e-30 .. 1e30), `preintegrate`, `render` (every method,
slicing and table lookup; gradients w.r.t. the TF and the volume), `render_reference` and one
`fit` step return finite values with finite gradients, or raise a `ValueError` that names the
argument. Never a NaN.

The shapes are fixed (a 5³ volume, 4 x 4 images) so that each combination compiles once and
the examples only change values. Examples are drawn deterministically (`derandomize`), so a
failure reproduces. The default run takes view-aligned renders and one solver (about a minute
on 2 cores); `-m slow` adds object-aligned slicing (shear-warp compiles per view direction),
every table dimension with every method, the other solvers, and more examples.
"""

import os
import re

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import jaxvr

F32_MAX = float(np.finfo(np.float32).max)
N = 5  # voxels per axis
IMAGE = (4, 4)

# `JAXVR_PROPERTY_EXAMPLES` draws more (the slow test below sets its own count)
EXAMPLES = int(os.environ.get("JAXVR_PROPERTY_EXAMPLES", "3"))
# no shrinking by default: every shrink step is a render (minutes); `JAXVR_PROPERTY_SHRINK=1`
# shrinks a failure to its simplest form
_PHASES = (Phase.explicit, Phase.generate) + (
    (Phase.shrink,) if os.environ.get("JAXVR_PROPERTY_SHRINK") else ())
PROPERTY = settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
                    phases=_PHASES, print_blob=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

# the names a ValueError may give for these calls' inputs
ARGUMENTS = ("field", "slicing", "eye", "target", "up", "width", "fov_y", "tau", "color",
             "domain", "s_front", "s_back", "d", "volume", "camera", "targets", "n_slices", "tf")


def _names_an_argument(err: ValueError) -> bool:
    return any(re.search(rf"\b{name}\b", str(err)) for name in ARGUMENTS)


def f32(x: float) -> float:
    return float(np.float32(x))


taus = st.floats(0.0, F32_MAX, width=32)  # hypothesis draws 0, the largest and subnormals
unit = st.floats(0.0, 1.0, width=32)


@st.composite
def fields(draw):
    """A 5³ field: values in about [-1, 2] (the domain is [0, 1]) times a scale 1e-30 .. 1e30,
    so the gradient magnitude (the 2-D TF's second field) ranges as widely."""
    base = draw(hnp.arrays(np.float32, (N, N, N), elements=st.floats(-1.0, 2.0, width=32)))
    scale = 10.0 ** draw(st.integers(-30, 30))
    return (base * np.float32(scale)).astype(np.float32)


@st.composite
def tables(draw, shape):
    tau = draw(hnp.arrays(np.float32, shape, elements=taus))
    color = draw(hnp.arrays(np.float32, shape + (3,), elements=unit))
    return tau, color


@st.composite
def cameras(draw, perspective=True):
    """`look_at` with the eye anywhere from inside the volume to far outside it, any up, either
    projection, a width or field of view from tiny to huge. `look_at` may refuse (eye on the
    target, up along the view): that is a ValueError naming the argument."""
    direction = np.array(draw(st.tuples(*[st.floats(-1, 1)] * 3)))
    distance = draw(st.one_of(st.floats(0.0, 3.0), st.floats(3.0, 1e6)))
    norm = np.linalg.norm(direction)
    eye = direction / norm * distance if norm > 1e-6 else direction
    target = np.array(draw(st.tuples(*[st.floats(-1, 1)] * 3)))
    up = draw(st.tuples(*[st.floats(-1, 1)] * 3))
    if not perspective or draw(st.booleans()):
        return dict(eye=tuple(eye), target=tuple(target), up=up, projection="orthographic",
                    width=draw(st.floats(1e-5, 1e5)))
    return dict(eye=tuple(eye), target=tuple(target), up=up, projection="perspective",
                fov_y=draw(st.floats(0.5, 170.0)))


def _volume(field, n_dims):
    # spacing 0.5: the box is [-1, 1]³ around the origin, so the cameras' targets lie in it
    vol = jaxvr.Volume(field, spacing=(0.5, 0.5, 0.5), origin=(-1.0, -1.0, -1.0))
    return vol.with_gradient_magnitude() if n_dims == 2 else vol


def _grid(tau, color, vol):
    # one domain for every example (a domain is static: another would compile again); the
    # gradient magnitudes fall inside it or beyond it on either side
    domain = [(0.0, 1.0)] * vol.n_fields
    return jaxvr.Grid.from_table(tau, color, domain=domain, parameterization="bounded")


def _assert_finite_image(img, *, bounded=True):
    img = np.asarray(img)
    assert np.all(np.isfinite(img)), f"{np.count_nonzero(~np.isfinite(img))} non-finite values"
    assert img.min() >= -1e-6, img.min()
    assert not bounded or img.max() <= 1 + 1e-5, img.max()


def _assert_finite_tree(tree, what):
    for leaf in jax.tree_util.tree_leaves(eqx.filter(tree, eqx.is_inexact_array)):
        leaf = np.asarray(leaf)
        assert np.all(np.isfinite(leaf)), (
            f"{what}: {np.count_nonzero(~np.isfinite(leaf))} non-finite of {leaf.size}")


# --- preintegrate ---------------------------------------------------------------------------

@pytest.mark.parametrize("lookup", ["linear", "nearest"])
@pytest.mark.parametrize("formula", jaxvr.FORMULAS)
@PROPERTY
@given(table=tables((6,)), s=hnp.arrays(np.float32, (2, 16), elements=st.floats(
    f32(-1e30), f32(1e30), width=32)), d=hnp.arrays(np.float32, (16,), elements=st.floats(
        0.0, 1e6, width=32)))
def test_preintegrate_is_finite_with_finite_gradients(formula, lookup, table, s, d):
    tau, color = table
    tf = jaxvr.Grid.from_table(tau, color, domain=[(0.0, 1.0)], parameterization="bounded")

    def total(tf):
        c, a = jaxvr.preintegrate(tf, s[0][:, None], s[1][:, None], d, formula=formula,
                                  lookup=lookup)
        return jnp.sum(c) + jnp.sum(a), (c, a)

    grad, (c, a) = jax.grad(total, has_aux=True)(tf)
    _assert_finite_image(a)
    if formula == "engel":
        # Eq. 6, C = d mean(tau c), is unbounded: it overflows only where d tau c does
        assert not np.any(np.isnan(np.asarray(c)))
        if float(np.max(d)) * float(np.max(tau)) < F32_MAX:
            _assert_finite_image(c, bounded=False)
            _assert_finite_tree(grad, "gradient")
        return
    _assert_finite_image(c)
    _assert_finite_tree(grad, "gradient")


# --- render ---------------------------------------------------------------------------------

COMBINATIONS = [(m, s, lk) for m in jaxvr.METHODS for s in ("view", "object")
                for lk in ("linear", "nearest")]


def _check_render(method, slicing, lookup, field, n_dims, data):
    try:
        vol = _volume(field, n_dims)
    except ValueError as err:  # a gradient magnitude beyond the dtype
        assert _names_an_argument(err), err
        return
    tau, color = data.draw(tables((6,) if n_dims == 1 else (4, 4)))
    tf = _grid(tau, color, vol)
    integration = jaxvr.Integration(lookup=lookup)

    def total(tf, vol):
        img = jaxvr.render(vol, tf, cam, method=method, slicing=slicing, n_slices=6,
                           integration=integration)
        return jnp.sum(img), img

    try:  # object-aligned slicing takes orthographic cameras only (a ValueError says so)
        cam = jaxvr.look_at(**data.draw(cameras(perspective=slicing == "view")),
                            image_size=IMAGE)
        (g_tf, g_vol), img = jax.grad(total, argnums=(0, 1), has_aux=True)(tf, vol)
    except ValueError as err:
        assert _names_an_argument(err), err
        return
    _assert_finite_image(img)
    _assert_finite_tree(g_tf, "gradient w.r.t. the TF")
    _assert_finite_tree(g_vol, "gradient w.r.t. the volume")


def _ids(combos):
    return ["-".join(c) for c in combos]


VIEW = [c for c in COMBINATIONS if c[1] == "view"]
OBJECT = [c for c in COMBINATIONS if c[1] == "object"]


# Each combination, with a 2-D TF for linear lookups and a 1-D TF for nearest ones (every
# program compiled costs seconds): in the default run each method once (the frustum with
# fitting's 2-D linear lookups), the others under -m slow; the slow test below crosses them all
# with more examples.
DEFAULT_VIEW = {("frustum", "view", "linear"), ("segment", "view", "nearest"),
                ("post", "view", "nearest")}


@pytest.mark.parametrize(("method", "slicing", "lookup"), [
    c if c in DEFAULT_VIEW else pytest.param(*c, marks=pytest.mark.slow) for c in VIEW],
    ids=_ids(VIEW))
@PROPERTY
@given(field=fields(), data=st.data())
def test_render_is_finite_with_finite_gradients(method, slicing, lookup, field, data):
    _check_render(method, slicing, lookup, field, 2 if lookup == "linear" else 1, data)


# shear-warp compiles per view direction (its axis order and intermediate image), tens of
# seconds per combination: opt-in
@pytest.mark.slow
@pytest.mark.parametrize(("method", "slicing", "lookup"), OBJECT, ids=_ids(OBJECT))
@settings(PROPERTY, max_examples=max(EXAMPLES, 20))
@given(field=fields(), data=st.data())
def test_object_aligned_render_is_finite_with_finite_gradients(method, slicing, lookup, field,
                                                               data):
    _check_render(method, slicing, lookup, field, 2 if lookup == "linear" else 1, data)


@pytest.mark.slow
@pytest.mark.parametrize(("method", "slicing", "lookup"), COMBINATIONS,
                         ids=_ids(COMBINATIONS))
@settings(PROPERTY, max_examples=max(EXAMPLES, 40))
@given(field=fields(), n_dims=st.sampled_from([1, 2]), data=st.data())
def test_render_is_finite_with_finite_gradients_for_every_table(method, slicing, lookup, field,
                                                                n_dims, data):
    _check_render(method, slicing, lookup, field, n_dims, data)


# --- render_reference -----------------------------------------------------------------------

@PROPERTY
@given(field=fields(), n_dims=st.sampled_from([1, 2]), data=st.data())
def test_render_reference_is_finite(field, n_dims, data):
    vol = _volume(field.astype(np.float64), n_dims)
    shape = (6,) if n_dims == 1 else (4, 4)
    tau, color = data.draw(tables(shape))
    tf = _grid(tau, color, vol)
    try:
        cam = jaxvr.look_at(**data.draw(cameras()), image_size=IMAGE, dtype=jnp.float64)
    except ValueError as err:
        assert _names_an_argument(err), err
        return
    _assert_finite_image(jaxvr.render_reference(vol, tf, cam, subpixels=1))


# --- one fit step ---------------------------------------------------------------------------

@pytest.mark.parametrize("solver", ["lm", pytest.param("adam", marks=pytest.mark.slow),
                                    pytest.param("lbfgsb", marks=pytest.mark.slow)])
@settings(PROPERTY, max_examples=2)  # a fit compiles its own programs
@given(field=fields(), data=st.data())
def test_one_fit_step_is_finite(solver, field, data):
    vol = _volume(field, 2)
    tau, color = data.draw(tables((4, 4)))
    tf = _grid(tau, color, vol)
    target = data.draw(hnp.arrays(np.float32, IMAGE + (4,), elements=unit))
    cam = jaxvr.look_at((2.6, -1.8, 1.6), (0, 0, 0), image_size=IMAGE, width=2.9)
    res = jaxvr.fit(vol, cam, target, tf, solver=solver, method="segment", n_slices=6,
                    max_steps=1, progress=False)
    assert np.isfinite(res.loss), (res.status, res.loss)
    assert res.status in ("max_steps", "converged"), res.status
    _assert_finite_tree(res.tf, "fitted TF")
