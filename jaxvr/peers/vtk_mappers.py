"""Peers `vtk_fixed_point` and `vtk_gpu`: VTK's volume ray casters (DESIGN §7), offscreen.

- `vtk_fixed_point`: `vtkFixedPointVolumeRayCastMapper`, VTK's C++ CPU ray caster (multi-
  threaded, 15-bit fixed-point compositing, scalars quantised to 16 bits over the data range);
  1-D TFs only (its two-component mode is colour-from-one, opacity-from-other, not a 2-D TF).
- `vtk_gpu`: `vtkGPUVolumeRayCastMapper`, VTK's GLSL ray caster, here on Mesa's llvmpipe (the
  CPU OpenGL driver). 1-D TFs, and 2-D TFs through `vtkVolumeProperty` transfer-function mode
  2D with the second field as the TF's y axis (`SetTransfer2DYAxisArray`), so the 2-D TF is
  the same one jaxvr renders (VTK's own 2-D mode would use *its* gradient magnitude).

Rendering is offscreen: OSMesa (`apt-get install libosmesa6`, window class
`vtkOSOpenGLRenderWindow`, chosen through `VTK_DEFAULT_OPENGL_WINDOW` unless already set) or,
with `VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow`, EGL.

The equivalent of a jaxvr scene (what each step matches):

- volume: a `vtkImageData` on the same grid (VTK's bounds are the voxel centres, like jaxvr's
  renderable box), float32 point scalars, trilinear interpolation;
- camera: the same eye, view direction and up; orthographic: parallel projection with parallel
  scale `H p / 2`; perspective: vertical view angle `2 atan(H p / 2)`; the window `(W, H)`; the
  clipping range covers the volume's bounding sphere;
- TF (`jaxvr.tf.to_vtk_volume_property`, the one place for the rule; docs/tf-format.md): the
  table's piecewise-constant bins, clamped outside the domain. Colour `c = tau_c / tau`;
  opacity per sample `1 - exp(-tau h)`, with the sample distance `h` = jaxvr's slice distance
  for `n_slices` (`jaxvr.slice_depths`) set as both `SampleDistance` and
  `ScalarOpacityUnitDistance` (so VTK's opacity correction is the identity; both default to 1
  world unit). 1-D: piecewise functions with a step at every bin edge. 2-D: an RGBA float
  image sampling the bins at texel centres over the data range, `TEXELS_2D` texels per axis
  or more (VTK looks the 2-D TF up with linear texture filtering over the data range, which
  smooths the bins over one texel: on the thin-curve scene at 64^2 and 1024 samples the RMSE
  floor was 0.0157 with one texel per bin, 0.0074 with 4, 0.0011 with 16);
- no shading, no gradient opacity, no jittering, no automatic sample-distance adjustment,
  one ray per pixel (`ImageSampleDistance` 1);
- read back: the RGBA colour buffer as floats (an 8-bit buffer: values are multiples of
  1/255), premultiplied over transparent black, rows flipped to jaxvr's top-first order.

Time: `Render()` then `WaitForCompletion()` (glFinish), median of `repeats` renders after the
first; the first render (pipeline update, shader compile, texture upload) minus that median is
reported as the compile time.

Used by `jaxvr run configs/peers.yaml` and `configs/time_vs_error*.yaml`; on its own:

    python -m jaxvr.peers.vtk_mappers   # both mappers on Marschner-Lobb: time and RMSE
"""

from __future__ import annotations

import ctypes.util
import importlib.util
import os
import statistics
import time

import numpy as np

from .._slicing import slice_depths
from ..tf import to_vtk_volume_property

TEXELS_2D = 2048  # at least this many texels per axis of the 2-D TF image (whole texels per bin)


def _vtk() -> dict:
    """The VTK classes used here, by name (imported on first use: vtk is optional)."""
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkOSOpenGLRenderWindow")
    import vtkmodules.vtkRenderingOpenGL2  # noqa: F401  (registers the OpenGL overrides)
    import vtkmodules.vtkRenderingVolumeOpenGL2  # noqa: F401
    from vtkmodules import vtkCommonCore, vtkCommonDataModel, vtkRenderingCore
    from vtkmodules import vtkRenderingVolume as vol
    from vtkmodules.util import numpy_support

    return {"numpy_support": numpy_support, "vtkFloatArray": vtkCommonCore.vtkFloatArray,
            "vtkImageData": vtkCommonDataModel.vtkImageData,
            **{k: getattr(vtkRenderingCore, k) for k in (
                "vtkRenderer", "vtkRenderWindow", "vtkVolume",
                "vtkVolumeProperty")},
            **{k: getattr(vol, k) for k in ("vtkFixedPointVolumeRayCastMapper",
                                            "vtkGPUVolumeRayCastMapper")}}


def _image_data(V, volume):
    f = np.asarray(volume.fields, np.float32)  # (F, nz, ny, nx)
    img = V["vtkImageData"]()
    nz, ny, nx = f.shape[1:]
    img.SetDimensions(int(nx), int(ny), int(nz))
    img.SetSpacing(*(float(x) for x in np.asarray(volume.spacing, np.float64)))
    img.SetOrigin(*(float(x) for x in np.asarray(volume.origin, np.float64)))
    names = []
    for k in range(f.shape[0]):
        arr = V["numpy_support"].numpy_to_vtk(np.ascontiguousarray(f[k].ravel()), deep=True)
        name = f"field{k}"
        arr.SetName(name)
        names.append(name)
        if k == 0:
            img.GetPointData().SetScalars(arr)
        else:
            img.GetPointData().AddArray(arr)
    ranges = [(float(f[k].min()), float(f[k].max())) for k in range(f.shape[0])]
    return img, names, ranges


def offscreen_unavailable() -> str | None:
    """Why VTK cannot render offscreen here, or None."""
    if importlib.util.find_spec("vtk") is None:
        return "`import vtk` fails (optional extra: pip install -e '.[peers]')"
    window = os.environ.get("VTK_DEFAULT_OPENGL_WINDOW", "vtkOSOpenGLRenderWindow")
    lib = {"vtkOSOpenGLRenderWindow": "OSMesa", "vtkEGLRenderWindow": "EGL"}.get(window)
    if lib and ctypes.util.find_library(lib) is None:
        return (f"lib{lib} not found for {window} (apt-get install "
                f"{'libosmesa6' if lib == 'OSMesa' else 'libegl1 libegl-mesa0'})")
    return None


class VTKPeer:
    """One VTK mapper as a time_vs_error peer (`NAME`, `unavailable`, `measure`)."""

    def __init__(self, name: str, mapper: str, ndims: tuple[int, ...]):
        self.NAME = name
        self.mapper = mapper
        self.ndims = ndims

    def unavailable(self, ndim: int) -> str | None:
        why = offscreen_unavailable()
        if why:
            return why
        if ndim not in self.ndims:
            return f"{self.mapper} renders {' or '.join(f'{d}-D' for d in self.ndims)} TFs only"
        return None

    def setup(self, volume, table, camera, n_slices: int):
        """The render window, ready to `Render()` (keeps every VTK object alive)."""
        V = _vtk()
        depths = np.asarray(slice_depths(volume, camera, n_slices=n_slices), np.float64)
        h = float(depths[1] - depths[0])
        img, names, ranges = _image_data(V, volume)
        prop = V["vtkVolumeProperty"]()
        prop.ShadeOff()
        prop.SetInterpolationTypeToLinear()
        prop.DisableGradientOpacityOn()
        # the TF -> VTK rule lives in jaxvr.tf (docs/tf-format.md): 1-D step functions, 2-D an
        # RGBA image over the data ranges, opacity per unit distance h = the sample distance
        to_vtk_volume_property(table, prop, unit_distance=h, ranges=ranges,
                               texels=TEXELS_2D)
        mapper = V[self.mapper]()
        mapper.SetInputData(img)
        mapper.AutoAdjustSampleDistancesOff()
        mapper.SetSampleDistance(h)
        if self.mapper == "vtkFixedPointVolumeRayCastMapper":
            mapper.SetInteractiveSampleDistance(h)
            mapper.SetImageSampleDistance(1.0)
            mapper.LockSampleDistanceToInputSpacingOff()
            mapper.SetNumberOfThreads(len(os.sched_getaffinity(0)))
        else:
            mapper.SetImageSampleDistance(1.0)
            mapper.UseJitteringOff()
            mapper.LockSampleDistanceToInputSpacingOff()
            if table.ndim == 2:
                mapper.SetTransfer2DYAxisArray(names[1])
        vol = V["vtkVolume"]()
        vol.SetMapper(mapper)
        vol.SetProperty(prop)
        ren = V["vtkRenderer"]()
        ren.SetBackground(0.0, 0.0, 0.0)
        ren.SetBackgroundAlpha(0.0)
        ren.AddVolume(vol)
        rw = V["vtkRenderWindow"]()
        rw.SetOffScreenRendering(1)
        rw.SetAlphaBitPlanes(1)
        rw.SetMultiSamples(0)
        rw.AddRenderer(ren)
        hgt, wid = camera.image_size
        rw.SetSize(int(wid), int(hgt))
        cam = ren.GetActiveCamera()
        eye, fwd, up = (np.asarray(getattr(camera, k), np.float64) for k in
                        ("eye", "forward", "up"))
        centre, radius = _sphere(volume)
        p = float(camera.pixel_size)
        if camera.projection == "orthographic":
            cam.ParallelProjectionOn()
            cam.SetParallelScale(0.5 * hgt * p)
            # the image does not depend on where along the view the eye is: put it in front
            zc = float((centre - eye) @ fwd)
            eye = eye + (zc - 2.0 * radius) * fwd
        else:
            cam.ParallelProjectionOff()
            cam.SetViewAngle(float(np.degrees(2.0 * np.arctan(0.5 * hgt * p))))
        cam.SetPosition(*eye)
        cam.SetFocalPoint(*(eye + fwd))
        cam.SetViewUp(*up)
        zc = float((centre - eye) @ fwd)
        cam.SetClippingRange(max(zc - 1.01 * radius, 1e-3 * radius), zc + 1.01 * radius)
        self._keep = (V, img, prop, mapper, vol, ren, rw)
        return rw, V

    def read(self, rw, V, camera):
        hgt, wid = camera.image_size
        arr = V["vtkFloatArray"]()
        rw.GetRGBAPixelData(0, 0, int(wid) - 1, int(hgt) - 1, 0, arr)
        img = V["numpy_support"].vtk_to_numpy(arr).reshape(int(hgt), int(wid), 4)
        return np.ascontiguousarray(img[::-1], np.float32)

    def measure(self, volume, table, camera, n_slices: int, repeats: int):
        """The time_vs_error interface: `(image (H, W, 4), timings)`."""
        t0 = time.perf_counter()
        rw, V = self.setup(volume, table, camera, n_slices)
        rw.Render()
        rw.WaitForCompletion()
        first = time.perf_counter() - t0
        runs = []
        for _ in range(int(repeats)):
            t0 = time.perf_counter()
            rw.Render()
            rw.WaitForCompletion()
            runs.append(time.perf_counter() - t0)
        img = self.read(rw, V, camera)
        rw.Finalize()  # release the OpenGL context now, not at garbage collection
        self._keep = None
        med = statistics.median(runs) if runs else first
        return img, {"first_call_s": first, "run_s": med, "compile_s": max(first - med, 0.0),
                     "runs_s": runs}


def _sphere(volume):
    """Centre and radius of the sphere around the box of voxel centres (jaxvr's)."""
    lo, hi = (np.asarray(b, np.float64) for b in volume.bounds)
    return 0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo))


PEERS = {
    "vtk_fixed_point": VTKPeer("vtk_fixed_point", "vtkFixedPointVolumeRayCastMapper", (1,)),
    "vtk_gpu": VTKPeer("vtk_gpu", "vtkGPUVolumeRayCastMapper", (1, 2)),
}


if __name__ == "__main__":
    import jaxvr

    vol = jaxvr.datasets.marschner_lobb(32)
    tf = jaxvr.GaussianMixture([[0.5]], [[0.02]], [30.0], [[0.9, 0.6, 0.2]],
                               domain=[(0.0, 1.0)], resolution=(64,)).table()
    cam = jaxvr.look_at((2.6, -1.8, 1.6), (0, 0, 0), image_size=(64, 64), width=2.9)
    ref = jaxvr.render_reference(vol, tf, cam, subpixels=1)
    for peer in PEERS.values():
        img, tm = peer.measure(vol, tf, cam, 128, 3)
        print(f"{peer.NAME}: {tm['run_s']:.4f} s (first {tm['first_call_s']:.3f} s), "
              f"RMSE {float(np.sqrt(np.mean((img - ref) ** 2))):.4g}")
