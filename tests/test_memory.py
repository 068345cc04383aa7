"""The memory estimate of a render and its gradient (`jaxvr.render_memory`, jaxvr/_memory.py):
within 2x of what XLA allocates for the compiled program, and a render or gradient beyond the
memory available refused before it is traced, naming `camera.image_size`, what it needs and
what there is. The whole grid of docs/memory.md (every method x forward/gradient x sizes,
slices, chunks, dtypes, tiles, cameras, object slicing) runs under `-m slow`."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import experiments.memory as memory
import jaxvr
from jaxvr import _checks
from jaxvr import _memory as memory_weights
from jaxvr import _render as renderer


def _within_2x(method, case, gradient):
    est, got, _ = memory.measure(method, case, gradient=gradient)
    assert 0.5 <= est / got <= 2.0, (method, case, gradient, est, got)


# cheap programs of the grid: post and frustum forward in one piece, post's gradient over tiles
@pytest.mark.parametrize("method, case, gradient", [
    ("post", (48, 32, 8, "float32", False, "view", 1), False),
    ("frustum", (32, 16, 8, "float32", False, "view", 1), False),
    ("post", (48, 32, 8, "float32", True, "view", 1), True)])
def test_the_estimate_is_within_2x_of_xlas_allocation(method, case, gradient):
    _within_2x(method, case, gradient)


def test_every_method_has_its_weights():
    assert set(memory_weights.FORWARD) == set(jaxvr.METHODS) == set(memory_weights.GRADIENT)


@pytest.mark.slow
@pytest.mark.parametrize("gradient", [False, True], ids=["forward", "gradient"])
@pytest.mark.parametrize("method", memory.METHODS)
@pytest.mark.parametrize("case", memory.CASES, ids=lambda c: "-".join(map(str, c)))
def test_every_case_of_the_grid_is_within_2x(method, case, gradient):
    _within_2x(method, case, gradient)


def _scene():
    vol = jaxvr.datasets.default_scene(n=16)
    g1 = float(vol.value_range(field=1)[1])
    tf = jaxvr.Grid.constant((8, 8), domain=[(0.0, 1.0), (0.0, g1)], tau=1.0,
                             color=(0.5, 0.5, 0.5))
    return vol, tf


def test_the_gradient_needs_more_and_grows_with_the_slices():
    vol, tf = _scene()
    cam = jaxvr.look_at((3.0, 0.0, 0.0), (0.0, 0.0, 0.0), image_size=(256, 256), width=2.4)
    for method in memory.METHODS:
        fwd = jaxvr.render_memory(vol, tf, cam, method=method, n_slices=128)
        grad = jaxvr.render_memory(vol, tf, cam, method=method, n_slices=128, gradient=True)
        more = jaxvr.render_memory(vol, tf, cam, method=method, n_slices=512, gradient=True)
        assert fwd < grad < more, method
        # forward memory does not grow with the slices: one chunk is marched at a time
        assert jaxvr.render_memory(vol, tf, cam, method=method, n_slices=512) == fwd


def test_a_render_beyond_the_memory_available_is_refused_before_it_is_traced(monkeypatch):
    monkeypatch.delenv(_checks.MEMORY_CHECK_ENV, raising=False)
    vol, tf = _scene()
    cam = jaxvr.look_at((3.0, 0.0, 0.0), (0.0, 0.0, 0.0), image_size=(2048, 2048), width=2.4)
    need = jaxvr.render_memory(vol, tf, cam, n_slices=256)  # estimates only, never refuses
    grad_need = jaxvr.render_memory(vol, tf, cam, n_slices=256, gradient=True)
    assert grad_need > 2 * need > 2**27
    # between the two: the forward render fits, its gradient does not
    monkeypatch.setattr(_checks, "available_memory", lambda device=None: (need + grad_need) // 2)
    traces = renderer.TRACES["render"]
    with pytest.raises(ValueError, match=r"camera\.image_size: a 2048 x 2048 frustum render and "
                                         r"its gradient .* 255 slice steps in chunks of 8, "
                                         r"float32\) needs about .* GiB, and this machine has "
                                         r".* GiB available; render fewer pixels"):
        jax.grad(lambda t: jnp.sum(jaxvr.render(vol, t, cam, n_slices=256)))(tf)
    with pytest.raises(ValueError, match="and its gradient"):  # also under jit
        jax.jit(jax.grad(lambda t: jnp.sum(jaxvr.render(vol, t, cam, n_slices=256))))(tf)
    assert renderer.TRACES["render"] == traces  # refused before the render's program
    # the forward render, and the gradient with the check turned off, pass it: traced only
    jax.eval_shape(lambda t: jaxvr.render(vol, t, cam, n_slices=256), tf)
    assert renderer.TRACES["render"] == traces + 1
    monkeypatch.setenv(_checks.MEMORY_CHECK_ENV, "0")
    jax.eval_shape(jax.grad(lambda t: jnp.sum(jaxvr.render(vol, t, cam, n_slices=256))), tf)


def test_a_batch_of_cameras_side_by_side_needs_as_many_times_the_memory():
    vol, tf = _scene()
    one = jaxvr.look_at((3.0, 0.0, 0.0), (0.0, 0.0, 0.0), image_size=(256, 256), width=2.4)
    four = jaxvr.orbit(4, radius=3.0, image_size=(256, 256), width=2.4)
    inputs = sum(int(np.prod(x.shape)) * x.dtype.itemsize
                 for x in jax.tree_util.tree_leaves((vol, jaxvr.integral_table(tf))))
    for skip in (False, True):  # side by side (vmap), or one camera after another
        a = jaxvr.render_memory(vol, tf, one, n_slices=64, skip_empty=skip) - inputs
        b = jaxvr.render_memory(vol, tf, four, n_slices=64, skip_empty=skip) - inputs
        assert (b == 4 * a) if not skip else (a < b < 4 * a), (skip, a, b)
