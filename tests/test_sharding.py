"""Rendering and fitting over several devices (`jaxvr.sharding`).

The multi-device checks need `XLA_FLAGS=--xla_force_host_platform_device_count=4`, which only
takes effect before JAX is imported, so they run in one subprocess (`MULTI_DEVICE`, below)
that reproduces this suite's strict settings (x64 on, rank and dtype promotion raise, warnings
are errors with the one jaxopt deprecation filtered) and prints its measurements as JSON; the
tests here assert on them. Everything is float64, so "equal to one device" can be asserted to
1e-12 on images; gradients and fits sum over views or devices in another order, so they get
relative 1e-10 (float64 round-off of sums of ~100 terms); measured: 0 (views), ~1e-15 (tiles,
gradients, fit). In float32 (the library default) tiles differ from the full render by about
1e-6 (the shifted tile origins round differently); `experiments/scaling.py` reports that
difference for its float32 renders.

The in-process tests (one device) check the tile geometry itself and the argument errors.
"""

import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxvr
from jaxvr.sharding import _choose_grid, device_mesh, render_sharded

from .helpers import assert_close

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
IMAGE_ATOL = 1e-12  # float64 images (values in [0, 1])
GRAD_RTOL = 1e-10  # float64 gradients and fitted parameters: summation order differs


def scene(dtype=jnp.float64):
    base = jaxvr.datasets.default_scene(n=12)
    vol = jaxvr.Volume(np.asarray(base.fields, np.dtype(dtype)), spacing=base.spacing,
                       origin=base.origin, names=base.names)
    g1 = float(vol.value_range(field=1)[1])
    rng = np.random.default_rng(1)
    tf = jaxvr.Grid.from_table(rng.uniform(0.5, 4.0, (4, 4)), rng.uniform(0.1, 0.9, (4, 4, 3)),
                               domain=[(0.0, 1.0), (0.0, g1)], dtype=dtype)
    return vol, tf


# --------------------------------------------------------------------------------------------
# one device: tile geometry and errors


def test_tiles_reassemble_the_full_render():
    """A 2 x 3 grid of sub-camera tiles (uneven: 9 x 7 pixels, padded tiles cropped) is the
    full render, frustum method (whose tiles recompute their shared edge samples). Perspective
    tiles are checked on four devices below."""
    vol, tf = scene()
    projection = "orthographic"
    cams = jaxvr.orbit(2, radius=3.0, image_size=(9, 7), width=2.4, dtype=jnp.float64)
    kw = dict(method="frustum", n_slices=8, tile=None, skip_empty=False)
    ref = jaxvr.render(vol, tf, cams, **kw)
    img = render_sharded(vol, tf, cams, devices=1, split="tiles", grid=(2, 3), **kw)
    assert img.shape == ref.shape == (2, 9, 7, 4)
    assert float(jnp.max(ref[..., 3])) > 0.1  # the scene is visible
    assert_close(img, ref, atol=IMAGE_ATOL, what=f"{projection} tiles vs full render")
    # one device, views: render itself
    assert_close(render_sharded(vol, tf, cams, devices=1, **kw), ref, atol=0.0,
                 what="one device")


def test_grid_choice():
    assert _choose_grid(4, 64, 64) == (2, 2)
    assert _choose_grid(2, 64, 64) == (2, 1)  # rows first on a tie
    assert _choose_grid(2, 32, 64) == (1, 2)  # square tiles
    assert _choose_grid(3, 10, 10) in ((3, 1), (1, 3))


def test_bad_arguments_raise():
    vol, tf = scene()
    cams = jaxvr.orbit(2, image_size=(4, 4), dtype=jnp.float64)
    n = len(jax.devices())
    with pytest.raises(ValueError, match="split must be one of"):
        render_sharded(vol, tf, cams, split="rows")
    with pytest.raises(ValueError, match="there are"):
        render_sharded(vol, tf, cams, devices=n + 1)
    with pytest.raises(ValueError, match="there are"):
        render_sharded(vol, tf, cams, devices=0)
    with pytest.raises(ValueError, match="grid applies to split='tiles'"):
        render_sharded(vol, tf, cams, split="views", grid=(2, 2))
    with pytest.raises(ValueError, match="more tiles than"):
        render_sharded(vol, tf, cams, devices=1, grid=(5, 1))
    with pytest.raises(ValueError, match="grid must be"):
        render_sharded(vol, tf, cams, grid=(0, 2))
    with pytest.raises(ValueError, match="not both"):
        render_sharded(vol, tf, cams, devices=1, split="tiles", n_slices=4,
                       depths=jnp.linspace(2.0, 4.0, 5))
    with pytest.raises(ValueError, match="needs slicing='view'"):
        render_sharded(vol, tf, cams, devices=1, split="tiles", slicing="object")
    with pytest.raises(ValueError, match="jaxvr.Camera"):
        render_sharded(vol, tf, [cams])
    with pytest.raises(ValueError, match="jax.Device"):
        device_mesh(devices=["cpu:0"])


# --------------------------------------------------------------------------------------------
# four devices, in a subprocess

MULTI_DEVICE = r"""
import json, os, time, warnings
warnings.simplefilter("error")
warnings.filterwarnings("ignore", "JAXopt is no longer maintained", DeprecationWarning)
import jax, jax.numpy as jnp, numpy as np, equinox as eqx
jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_numpy_dtype_promotion", "strict")
import jaxvr
from jaxvr import render, render_sharded
from tests.test_sharding import scene

t0 = time.perf_counter()
out = {"n_devices": len(jax.devices())}
maxdiff = lambda a, b: float(jnp.max(jnp.abs(jnp.asarray(a) - jnp.asarray(b))))
relerr = lambda a, b: max(float(jnp.max(jnp.abs(x - y)) / (jnp.max(jnp.abs(y)) + 1e-300))
                          for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))
vol, tf = scene()

# 6 perspective views on 4 devices, frustum with the default tiles and empty-space skipping:
# views split (padded to 8 views), and tiles (auto: 2 tiles per view, 12 items)
cams = jaxvr.orbit(6, radius=3.0, image_size=(9, 7), projection="perspective", fov_y=50.0,
                   dtype=jnp.float64)
kw = dict(method="frustum", n_slices=8)
ref = render(vol, tf, cams, **kw)
out["views"] = maxdiff(render_sharded(vol, tf, cams, split="views", **kw), ref)
# (the volume committed to one device: render_sharded copies it onto the mesh)
out["tiles_auto"] = maxdiff(render_sharded(jax.device_put(vol, jax.devices()[2]), tf, cams,
                                           **kw), ref)
out["alpha_max"] = float(jnp.max(ref[..., 3]))

# gradients of a loss over sharded renders, under jit, w.r.t. TF parameters and volume values
params, static = eqx.partition(tf, eqx.is_inexact_array)
gkw = dict(method="post", n_slices=6, tile=None, skip_empty=False)
gcams = jaxvr.orbit(4, radius=3.0, image_size=(5, 5), width=2.4, dtype=jnp.float64)
def loss(p, v, fn):
    img = fn(v, eqx.combine(p, static), gcams, **gkw)
    return jnp.sum(img * img)
g1 = jax.jit(jax.grad(lambda p, v: loss(p, v, render), argnums=(0, 1)))(params, vol)
g4 = jax.jit(jax.grad(lambda p, v: loss(p, v, render_sharded), argnums=(0, 1)))(params, vol)
out["grad_tf"] = relerr(g4[0], g1[0])
out["grad_volume"] = relerr(g4[1], g1[1])
out["grad_norm"] = float(jnp.sqrt(sum(jnp.sum(x * x) for x in jax.tree.leaves(g1))))

# fit with devices=4 vs one device: same history and parameters
fcams = jaxvr.orbit(4, radius=3.0, image_size=(5, 5), width=2.4, dtype=jnp.float64)
targets = np.asarray(render(vol, tf, fcams, method="post", n_slices=6, tile=None,
                            skip_empty=False))
start = jaxvr.Grid.constant((4, 4), domain=tf.domain, tau=1.0, dtype=jnp.float64)
fits = [jaxvr.fit(vol, fcams, targets, start, solver="adam", max_steps=3, method="post",
                  n_slices=6, progress=False, devices=d) for d in (None, 4)]
out["fit_loss"] = [list(map(float, f.history["loss"])) for f in fits]
out["fit_params"] = relerr(fits[1].params, fits[0].params)
out["fit_renders"] = maxdiff(fits[1].renders, fits[0].renders)

try:
    render_sharded(vol, tf, jaxvr.orbit(3, image_size=(4, 4), dtype=jnp.float64),
                   split="views", n_slices=4)
    out["few_views_error"] = None
except ValueError as err:
    out["few_views_error"] = str(err)
out["seconds"] = time.perf_counter() - t0
print("RESULT " + json.dumps(out))
"""


@pytest.fixture(scope="module")
def multi():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4",
               JAX_PLATFORMS="cpu", PYTHONPATH=ROOT)
    proc = subprocess.run([sys.executable, "-c", MULTI_DEVICE], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-4000:]
    line = [x for x in proc.stdout.splitlines() if x.startswith("RESULT ")][-1]
    return json.loads(line[len("RESULT "):])


def test_four_devices_are_there(multi):
    assert multi["n_devices"] == 4


def test_views_split_equals_one_device(multi):
    assert multi["alpha_max"] > 0.1
    assert multi["views"] <= IMAGE_ATOL


def test_tiles_split_equals_one_device(multi):
    assert multi["tiles_auto"] <= IMAGE_ATOL


def test_gradients_equal_one_device(multi):
    assert multi["grad_norm"] > 0
    assert multi["grad_tf"] <= GRAD_RTOL
    assert multi["grad_volume"] <= GRAD_RTOL


def test_fit_with_devices_equals_one_device(multi):
    one, four = multi["fit_loss"]
    assert len(one) == len(four) == 3
    assert_close(four, one, rtol=GRAD_RTOL, what="fit loss history, 4 devices vs 1")
    assert multi["fit_params"] <= GRAD_RTOL
    assert multi["fit_renders"] <= 1e-6  # FitResult.renders are float32


def test_fewer_views_than_devices_is_a_clear_error(multi):
    msg = multi["few_views_error"]
    assert msg is not None and "3 view(s), 4 devices" in msg and "devices=3" in msg


# --------------------------------------------------------------------------------------------
# two processes with two CPU devices each, joined by jax.distributed (gloo collectives)

MULTI_PROCESS = r"""
import json, sys, warnings
warnings.simplefilter("error")
warnings.filterwarnings("ignore", "JAXopt is no longer maintained", DeprecationWarning)
import jax
pid, port = int(sys.argv[1]), sys.argv[2]
jax.config.update("jax_num_cpu_devices", 2)
jax.distributed.initialize(coordinator_address=f"localhost:{port}", num_processes=2,
                           process_id=pid)
jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_numpy_dtype_promotion", "strict")
import jax.numpy as jnp, numpy as np
import jaxvr
from tests.test_sharding import scene

vol, tf = scene()
cams = jaxvr.orbit(4, radius=3.0, image_size=(6, 6), width=2.4, dtype=jnp.float64)
kw = dict(method="post", n_slices=6)
img = jaxvr.render_sharded(vol, tf, cams, **kw)  # over all 4 devices of both processes
ref = jaxvr.render(vol, tf, cams, **kw)  # this process, one device
start = jaxvr.Grid.constant((4, 4), domain=tf.domain, tau=1.0, dtype=jnp.float64)
fits = [jaxvr.fit(vol, cams, np.asarray(ref), start, solver="adam", max_steps=2, progress=False,
                  devices=d, **kw) for d in (None, jax.devices())]
out = {"processes": jax.process_count(), "devices": len(jax.devices()),
       "image": float(np.max(np.abs(np.asarray(img) - np.asarray(ref)))),
       "fit_loss": [list(map(float, f.history["loss"])) for f in fits]}
print("RESULT " + json.dumps(out), flush=True)
"""


@pytest.mark.slow
def test_two_processes_with_jax_distributed():
    """render_sharded and fit(devices=...) over 2 processes x 2 CPU devices equal one device
    (about 50 s here: two processes compile everything)."""
    import socket

    with socket.socket() as s:
        s.bind(("localhost", 0))
        port = str(s.getsockname()[1])
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=ROOT)
    env.pop("XLA_FLAGS", None)
    procs = [subprocess.Popen([sys.executable, "-c", MULTI_PROCESS, str(i), port], cwd=ROOT,
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for i in range(2)]
    results = []
    for p in procs:
        stdout, stderr = p.communicate(timeout=600)
        assert p.returncode == 0, stderr[-4000:]
        line = [x for x in stdout.splitlines() if x.startswith("RESULT ")][-1]
        results.append(json.loads(line[len("RESULT "):]))
    for r in results:
        assert r["processes"] == 2 and r["devices"] == 4
        assert r["image"] <= IMAGE_ATOL
        one, four = r["fit_loss"]
        assert_close(four, one, rtol=GRAD_RTOL, what="fit loss, 2 processes x 2 devices vs 1")
