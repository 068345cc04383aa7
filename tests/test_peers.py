"""The VTK peers (jaxvr/peers/vtk_mappers.py) against `render_reference`: the image VTK renders of
the same scene, camera and TF matches the float64 ground truth, which is what proves the camera
and TF mapping right (a wrong sample distance, opacity unit, scalar range, projection or row
order each moves the RMSE by 0.05 or more at these sizes).

Tolerances are the measured RMSE at these settings (jax 0.10.2, vtk 9.7.2, Mesa 22.3.6
llvmpipe) with about 30 % headroom; the same scenes measured at 64 samples are 7-10x worse,
so the tolerances also pin down the sampling. `vtkFixedPointVolumeRayCastMapper` has an error
floor of its own (no convergence with the sample count: on Marschner-Lobb 0.066 at 24^2,
0.063 at 32^2, 0.029 at 64^2, 0.019 at 128^2; its silhouettes are blended over about one
pixel and its optical depth along oblique rays is ~3 % high on a constant TF), so its
tolerance is that floor; the GPU mapper, set up by the same code, converges to the 8-bit
read-back limit.
"""


import jax.numpy as jnp
import numpy as np
import pytest

import jaxvr

pytest.importorskip("vtk", reason="VTK peers need the optional extra: pip install -e '.[peers]'")

from jaxvr.peers import vtk_mappers as vtk_peer  # noqa: E402  (after the importorskip)

_why = vtk_peer.offscreen_unavailable()
pytestmark = pytest.mark.skipif(_why is not None, reason=f"VTK cannot render offscreen: {_why}")

SIZE, PIXELS = 12, 24


def _ml_tf(res):
    return jaxvr.GaussianMixture([[0.5], [0.8]], [[0.02], [0.05]], [30.0, 8.0],
                                 [[0.95, 0.6, 0.2], [0.2, 0.5, 0.95]], domain=[(0.0, 1.0)],
                                 resolution=(res,), dtype=jnp.float32).table()


def _camera(projection):
    kw = {"width": 2.9} if projection == "orthographic" else {"fov_y": 45.0}
    return jaxvr.look_at((2.6, -1.8, 1.6), (0, 0, 0), image_size=(PIXELS, PIXELS),
                         projection=projection, **kw)


def _rmse(img, ref):
    assert img.shape == ref.shape and img.dtype == np.float32
    assert np.all(np.isfinite(img))
    return float(np.sqrt(np.mean((np.asarray(img, np.float64) - ref) ** 2)))


@pytest.mark.parametrize("projection, tol", [("orthographic", 0.006), ("perspective", 0.006)])
def test_vtk_gpu_1d_matches_reference(projection, tol):
    # measured: 0.0044 orthographic, 0.0040 perspective (64 samples: 0.048, 0.033)
    vol = jaxvr.datasets.marschner_lobb(SIZE)
    tf, cam = _ml_tf(32), _camera(projection)
    ref = jaxvr.render_reference(vol, tf, cam, subpixels=1)
    img, tm = vtk_peer.PEERS["vtk_gpu"].measure(vol, tf, cam, 512, 1)
    assert _rmse(img, ref) < tol
    assert tm["run_s"] > 0 and tm["compile_s"] >= 0


def test_vtk_gpu_2d_matches_reference(monkeypatch):
    # two fields, the 2-D TF's y axis the second field; measured 0.0027 (64 samples: 0.013)
    monkeypatch.setattr(vtk_peer, "TEXELS_2D", 512)  # 64 texels per bin; 2048 is slower
    vol = jaxvr.datasets.two_field_circles(SIZE)
    tf = jaxvr.GaussianMixture([[0.7, 0.3], [0.9, -0.4]], [[0.03, 0.03], [0.04, 0.04]],
                               [60.0, 30.0], [[0.95, 0.6, 0.2], [0.2, 0.5, 0.95]],
                               domain=[(0.0, float(np.sqrt(3.0))), (-1.0, 1.0)],
                               resolution=(8, 8), dtype=jnp.float32).table()
    cam = _camera("orthographic")
    ref = jaxvr.render_reference(vol, tf, cam, subpixels=1)
    img, _ = vtk_peer.PEERS["vtk_gpu"].measure(vol, tf, cam, 512, 1)
    assert _rmse(img, ref) < 0.0035


def test_vtk_fixed_point_matches_reference():
    # measured: 0.066 at 512 samples, 0.070 at 64 (its floor, see the module docstring); the
    # total opacity 5.6 % above the reference's (a wrong opacity unit or sample distance moves
    # it by tens of per cent)
    vol = jaxvr.datasets.marschner_lobb(SIZE)
    tf, cam = _ml_tf(32), _camera("orthographic")
    ref = jaxvr.render_reference(vol, tf, cam, subpixels=1)
    img, _ = vtk_peer.PEERS["vtk_fixed_point"].measure(vol, tf, cam, 512, 1)
    assert _rmse(img, ref) < 0.085
    assert abs(img[..., 3].sum() / ref[..., 3].sum() - 1) < 0.1


def test_vtk_peer_availability():
    assert vtk_peer.PEERS["vtk_fixed_point"].unavailable(2) is not None  # 1-D TFs only
    assert vtk_peer.PEERS["vtk_fixed_point"].unavailable(1) is None
    assert vtk_peer.PEERS["vtk_gpu"].unavailable(2) is None
