"""Your own data, end to end: a TF fitted to VTK's renders, handed back to VTK.

What a VTK user has, made here with VTK alone: the real CT head as a `.vti` file
(vtkXMLImageDataWriter), renders of it by VTK's GPU ray caster (vtkGPUVolumeRayCastMapper,
offscreen) through a TF set up the way VTK users do (piecewise-linear opacity and colour
ramps: skin and bone; or a 2-D value x gradient-magnitude TF image), saved as PNG screenshots
(vtkWindowToImageFilter + vtkPNGWriter: framebuffer values, no gamma encoding) with a cameras
file (`jaxvr.views.vtk_camera_entry` of each vtkCamera), 8 training views and 4 held out.

Then `jaxvr fit` runs from those files alone (`--encoding linear`, the screenshots' encoding),
and the fitted TF's export (ParaView JSON for 1-D, a 2-D TF image for 2-D) is loaded back into
VTK and rendered at the held-out cameras. Reported (and written to `OUT/results.json`):

- held-out PSNR: jaxvr's render with the fitted TF against VTK's held-out images;
- round trip: VTK with the exported TF against VTK with the original TF, held-out views;
- the cap: the two renderers with the *same* piecewise-constant TF (the fitted one: jaxvr's
  render against VTK's of the export), the part of the error that is the renderers' own
  difference.

`OUT/<case>_held_out.png` shows the held-out views: VTK with the original TF, jaxvr with the
fitted TF, VTK with the exported TF (one row each).

    python examples/fit_from_vtk.py                 # 1-D and 2-D, 128^2 px (minutes)
    python examples/fit_from_vtk.py --tf 2d --size 96 --steps 20 --out out/vtk
    python examples/fit_from_vtk.py --small         # tiny: the smoke test's version

Needs vtk (`pip install -e '.[peers]'`), offscreen OpenGL (`apt-get install libosmesa6`) and
the CT head (`apt-get install invesalius-examples`); without them it says so and exits.
"""

from __future__ import annotations

import argparse
import ctypes.util
import importlib.util
import json
import os
import sys
import time

import numpy as np

HU_SKIN, HU_BONE = -500.0, 400.0  # where the original TF's ramps start (Hounsfield units)


def unavailable() -> str | None:
    """Why this example cannot run here, or None."""
    if importlib.util.find_spec("vtk") is None:
        return "vtk is not installed (pip install -e '.[peers]')"
    if (os.environ.get("VTK_DEFAULT_OPENGL_WINDOW", "vtkOSOpenGLRenderWindow")
            == "vtkOSOpenGLRenderWindow" and ctypes.util.find_library("OSMesa") is None):
        return "libOSMesa not found for offscreen rendering (apt-get install libosmesa6)"
    import jaxvr.datasets

    if not os.path.exists(jaxvr.datasets.CT_HEAD_PATH):
        return "the CT head is missing (apt-get install invesalius-examples)"
    return None


def _vtk():
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkOSOpenGLRenderWindow")
    import vtkmodules.all as vtk
    import vtkmodules.vtkRenderingOpenGL2  # noqa: F401  (registers the OpenGL overrides)
    import vtkmodules.vtkRenderingVolumeOpenGL2  # noqa: F401

    return vtk


# --------------------------------------------------------------------------------------------
# the VTK user's side: a volume file, a TF, renders and a cameras file


def write_volume(vtk, volume, path) -> None:
    """The CT head as a VTK XML image file, written by VTK (the user's data file)."""
    from vtkmodules.util import numpy_support

    f = np.ascontiguousarray(np.asarray(volume.fields[0], np.float32))
    img = vtk.vtkImageData()
    nz, ny, nx = f.shape
    img.SetDimensions(nx, ny, nz)
    img.SetSpacing(*volume.spacing)
    img.SetOrigin(*volume.origin)
    arr = numpy_support.numpy_to_vtk(f.ravel(), deep=True)
    arr.SetName("ct")
    img.GetPointData().SetScalars(arr)
    w = vtk.vtkXMLImageDataWriter()
    w.SetFileName(str(path))
    w.SetInputData(img)
    w.Write()


def read_volume_vtk(vtk, path, *, gradient: bool):
    """The user's volume read back by VTK, with VTK's own gradient magnitude as a second array
    (`vtkImageGradientMagnitude`, central differences in world units) for 2-D TFs."""
    r = vtk.vtkXMLImageDataReader()
    r.SetFileName(str(path))
    r.Update()
    img = r.GetOutput()
    if not gradient:
        return img
    g = vtk.vtkImageGradientMagnitude()
    g.SetInputData(img)
    g.SetDimensionality(3)
    g.HandleBoundariesOn()
    g.Update()
    grad = g.GetOutput().GetPointData().GetScalars()
    grad.SetName("gradient")
    out = vtk.vtkImageData()
    out.DeepCopy(img)
    out.GetPointData().AddArray(grad)
    return out


def original_tf_1d(vtk, prop):
    """Skin and bone as VTK users set them: piecewise-linear ramps (opacity per unit distance
    1 mm, VTK's default unit)."""
    otf, ctf = vtk.vtkPiecewiseFunction(), vtk.vtkColorTransferFunction()
    for x, a in ((-1024, 0.0), (HU_SKIN, 0.0), (HU_SKIN + 150, 0.04), (HU_BONE - 100, 0.04),
                 (HU_BONE, 0.0), (HU_BONE + 1, 0.0), (HU_BONE + 400, 0.5), (3000, 0.6)):
        otf.AddPoint(x, a)
    for x, rgb in ((-1024, (0.9, 0.55, 0.45)), (HU_SKIN, (0.9, 0.55, 0.45)),
                   (HU_BONE - 100, (0.95, 0.7, 0.55)), (HU_BONE + 100, (0.95, 0.92, 0.85)),
                   (3000, (1.0, 1.0, 0.95))):
        ctf.AddRGBPoint(x, *rgb)
    prop.SetScalarOpacity(otf)
    prop.SetColor(ctf)
    return otf, ctf


def original_tf_2d(vtk, prop, ranges, texels=(256, 128)):
    """A 2-D TF image over (value, gradient magnitude), as a VTK user builds one for
    `SetTransferFunction2D`: skin where the gradient is large (the skin surface), bone
    everywhere above 400 HU. Float RGBA texels over the arrays' data ranges."""
    from vtkmodules.util import numpy_support

    (v0, v1), (g0, g1) = ranges
    v = v0 + (np.arange(texels[0]) + 0.5) / texels[0] * (v1 - v0)
    g = g0 + (np.arange(texels[1]) + 0.5) / texels[1] * (g1 - g0)
    V, G = np.meshgrid(v, g, indexing="ij")
    gn = G / max(g1, 1e-9)
    skin = np.exp(-0.5 * ((V - (HU_SKIN + 150)) / 120) ** 2) * np.clip(4 * gn, 0, 1)
    bone = np.clip((V - HU_BONE) / 400, 0, 1)
    a = np.clip(0.05 * skin + 0.5 * bone, 0, 1)
    rgb = np.where((bone > 0)[..., None], [0.95, 0.92, 0.85], [0.9, 0.55, 0.45])
    rgba = np.concatenate([rgb, a[..., None]], -1).astype(np.float32)  # (nv, ng, 4)
    img = vtk.vtkImageData()
    img.SetDimensions(texels[0], texels[1], 1)
    data = np.ascontiguousarray(rgba.transpose(1, 0, 2).reshape(-1, 4))
    img.GetPointData().SetScalars(numpy_support.numpy_to_vtk(data, deep=True))
    prop.SetTransferFunctionMode(1)  # vtkVolumeProperty::TF_2D
    prop.SetTransferFunction2D(img)
    return img


class VTKScene:
    """A VTK render window with one volume, as a VTK user sets it up (offscreen)."""

    def __init__(self, vtk, image, prop, size, *, two_d: bool, sample_distance: float):
        self.vtk = vtk
        mapper = vtk.vtkGPUVolumeRayCastMapper()
        mapper.SetInputData(image)
        mapper.AutoAdjustSampleDistancesOff()
        mapper.SetSampleDistance(sample_distance)
        mapper.UseJitteringOff()
        if two_d:
            mapper.SetTransfer2DYAxisArray("gradient")
        prop.ShadeOff()
        prop.SetInterpolationTypeToLinear()
        volume = vtk.vtkVolume()
        volume.SetMapper(mapper)
        volume.SetProperty(prop)
        ren = vtk.vtkRenderer()
        ren.SetBackground(0.0, 0.0, 0.0)
        ren.AddVolume(volume)
        rw = vtk.vtkRenderWindow()
        rw.SetOffScreenRendering(1)
        rw.SetMultiSamples(0)
        rw.AddRenderer(ren)
        rw.SetSize(size, size)
        self.ren, self.rw, self.size = ren, rw, size
        self._keep = (image, prop, mapper, volume)

    def shoot(self, position, focal_point, view_up, path) -> dict:
        """Render from a camera, save the screenshot as PNG (VTK's writer); return the
        camera's entry for the cameras file."""
        import jaxvr.views

        vtk = self.vtk
        cam = self.ren.GetActiveCamera()
        cam.SetPosition(*position)
        cam.SetFocalPoint(*focal_point)
        cam.SetViewUp(*view_up)
        cam.SetViewAngle(30.0)
        self.ren.ResetCameraClippingRange()
        self.rw.Render()
        grab = vtk.vtkWindowToImageFilter()
        grab.SetInput(self.rw)
        grab.SetInputBufferTypeToRGB()
        grab.ReadFrontBufferOff()
        grab.Update()
        w = vtk.vtkPNGWriter()
        w.SetFileName(str(path))
        w.SetInputConnection(grab.GetOutputPort())
        w.Write()
        return jaxvr.views.vtk_camera_entry(cam, (self.size, self.size),
                                            os.path.basename(path))


def orbit_cameras(centre, distance, n, *, offset=0.0):
    """`n` (position, focal point, view up) on a tilted ring around `centre` (z up)."""
    out = []
    for i in range(n):
        phi = 2 * np.pi * (i + offset) / n
        elev = 0.35 * np.sin(3 * phi + offset)
        d = np.array([np.cos(phi) * np.cos(elev), np.sin(phi) * np.cos(elev), np.sin(elev)])
        out.append((tuple(centre + distance * d), tuple(centre), (0.0, 0.0, 1.0)))
    return out


def shoot_all(scene, cams, folder, prefix) -> list[dict]:
    os.makedirs(folder, exist_ok=True)
    return [scene.shoot(*c, os.path.join(folder, f"{prefix}{i:02d}.png"))
            for i, c in enumerate(cams)]


def write_cameras(path, entries) -> None:
    with open(path, "w") as f:
        json.dump({"cameras": entries}, f, indent=1)


# --------------------------------------------------------------------------------------------
# the round trip: the exported TF back in VTK


def exported_property(vtk, files, *, two_d: bool):
    """A vtkVolumeProperty from jaxvr's export, as a ParaView/VTK user applies it: the
    ParaView JSON's points for 1-D, the 2-D TF image file for 2-D, with its unit distance."""
    prop = vtk.vtkVolumeProperty()
    if not two_d:
        (preset,) = read_json(files["paraview"])
        otf, ctf = vtk.vtkPiecewiseFunction(), vtk.vtkColorTransferFunction()
        p = preset["Points"]
        for k in range(0, len(p), 4):
            otf.AddPoint(p[k], p[k + 1], p[k + 2], p[k + 3])
        c = preset["RGBPoints"]
        for k in range(0, len(c), 4):
            ctf.AddRGBPoint(c[k], c[k + 1], c[k + 2], c[k + 3])
        prop.SetScalarOpacity(otf)
        prop.SetColor(ctf)
        prop.SetScalarOpacityUnitDistance(float(preset["jaxvr"]["unit_distance"]))
    else:
        r = vtk.vtkXMLImageDataReader()
        r.SetFileName(files["tf2d"])
        r.Update()
        img = r.GetOutput()
        unit = float(img.GetFieldData().GetArray("jaxvr_unit_distance").GetValue(0))
        prop.SetTransferFunctionMode(1)
        prop.SetTransferFunction2D(img)
        prop.SetScalarOpacityUnitDistance(unit)
    return prop


def read_json(path):
    with open(path) as f:
        return json.load(f)


def montage(path, rows) -> None:
    """A PNG of image rows (each a list of linear RGB `(H, W, 3)`), sRGB-encoded."""
    import imageio.v3 as iio

    import jaxvr.io

    grid = np.concatenate([np.concatenate(r, axis=1) for r in rows], axis=0)
    iio.imwrite(path, np.round(255 * jaxvr.io.srgb_encode(grid)).astype(np.uint8),
                extension=".png")


def vol_ranges(jaxvr, path):
    """The (value, gradient magnitude) ranges of the volume file as jaxvr computes them."""
    v = jaxvr.io.read_volume(path).with_gradient_magnitude(field=0)
    return [tuple(v.value_range(field=k)) for k in (0, 1)]


def psnr(a, b) -> float:
    mse = float(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2))
    return float(10 * np.log10(1.0 / mse)) if mse > 0 else float("inf")


def read_rgb(paths):
    import jaxvr.views

    return np.asarray(jaxvr.views.read_images(paths, encoding="linear")[0])[..., :3]


# --------------------------------------------------------------------------------------------


def run_case(vtk, args, two_d: bool, out: str) -> dict:
    import jaxvr
    import jaxvr.cli
    import jaxvr.views

    t_case = time.perf_counter()
    case = "2d" if two_d else "1d"
    root = os.path.join(out, case)
    os.makedirs(root, exist_ok=True)
    vol = jaxvr.datasets.ct_head(downsample=args.downsample)
    vol_path = os.path.join(root, "head.vti")
    write_volume(vtk, vol, vol_path)
    image = read_volume_vtk(vtk, vol_path, gradient=two_d)
    h = float(min(vol.spacing)) / 2  # the user's sample distance: half a voxel
    prop = vtk.vtkVolumeProperty()
    if two_d:
        ranges = [image.GetPointData().GetArray(k).GetRange() for k in (0, 1)]
        tf_keep = original_tf_2d(vtk, prop, ranges)
    else:
        tf_keep = original_tf_1d(vtk, prop)
    scene = VTKScene(vtk, image, prop, args.size, two_d=two_d, sample_distance=h)
    scene.tf_objects = tf_keep  # VTK objects the property refers to, kept alive
    centre = np.asarray(vol.center)
    dist = 2.2 * vol.diagonal
    train = shoot_all(scene, orbit_cameras(centre, dist, args.views), os.path.join(root, "images"),
                      "train")
    held = shoot_all(scene, orbit_cameras(centre, dist, args.held_out, offset=0.37),
                     os.path.join(root, "held_out"), "held")
    write_cameras(os.path.join(root, "images", "cameras.json"), train)
    write_cameras(os.path.join(root, "held_out", "cameras.json"), held)
    t_vtk = time.perf_counter() - t_case

    # jaxvr from the files alone
    argv = ["fit", "--volume", vol_path, "--cameras", os.path.join(root, "images",
                                                                   "cameras.json"),
            "--validation-cameras", os.path.join(root, "held_out", "cameras.json"),
            "--encoding", "linear", "--fields", "value,gradient" if two_d else "value",
            "--method", args.method, "--slices", str(args.slices),
            "--tf-resolution", str(args.tf_resolution), "--steps", str(args.steps),
            "--solver", args.solver, "--unit-distance", repr(h),
            "--set", f"fit.cg_steps={args.cg_steps}",
            "--out", os.path.join(root, "runs"), "--no-progress", "--new"]
    runs = os.path.join(root, "runs")
    done = [os.path.join(runs, d) for d in os.listdir(runs)
            if os.path.exists(os.path.join(runs, d, "tf.json"))] if os.path.isdir(runs) else []
    t_fit = None
    if args.reuse_fit and done:
        run_dir = max(done, key=os.path.getmtime)
        print(f"reusing the fit in {run_dir}", flush=True)
    else:
        print("jaxvr " + " ".join(argv), flush=True)
        t0 = time.perf_counter()
        if jaxvr.cli.main(argv) != 0:
            raise SystemExit(f"jaxvr fit failed ({case})")
        t_fit = time.perf_counter() - t0
        run_dir = max((os.path.join(runs, d) for d in os.listdir(runs)), key=os.path.getmtime)
    metrics = read_json(os.path.join(run_dir, "metrics.json"))
    fit_row = next(t for t in metrics["tables"] if t["name"] == "fit")["rows"][0]
    cols = next(t for t in metrics["tables"] if t["name"] == "fit")["columns"]
    row = dict(zip(cols, fit_row, strict=True))

    # the round trip: the export rendered by VTK at the held-out cameras
    s = args.solver
    fitted = jaxvr.load_tf(os.path.join(run_dir, "tf.json"))
    files = {"paraview": os.path.join(run_dir, "tf", f"{s}.paraview.json"),
             "tf2d": os.path.join(run_dir, "tf", f"{s}.tf2d.vti")}
    names = [e["image"] for e in held]
    held_cams = [(e["position"], e["focal_point"], e["view_up"]) for e in held]
    vtk_orig = read_rgb([os.path.join(root, "held_out", n) for n in names])

    def vtk_round_trip(files, folder):
        back = VTKScene(vtk, image, exported_property(vtk, files, two_d=two_d), args.size,
                        two_d=two_d, sample_distance=h)
        shoot_all(back, held_cams, os.path.join(root, folder), "held")
        return read_rgb([os.path.join(root, folder, n) for n in names])

    extra = {}
    if two_d:
        # VTK stretches a 2-D TF image over its y-axis array's own range. The run directory's
        # export assumes jaxvr's gradient magnitude, whose boundary voxels differ from
        # vtkImageGradientMagnitude's (its range is larger); a VTK user re-exports over the
        # arrays' ranges. Both are measured, exported by this version's exporter.
        jranges = [vol_ranges(jaxvr, vol_path)[k] for k in (0, 1)]
        vtk_ranges = [image.GetPointData().GetArray(k).GetRange() for k in (0, 1)]
        for key, rng in (("jaxvr", jranges), ("vtk", vtk_ranges)):
            path = os.path.join(root, f"tf2d_{key}_ranges.vti")
            jaxvr.tf.export_vtk_tf2d(fitted, path, unit_distance=h, ranges=rng)
            back = vtk_round_trip({"tf2d": path}, f"round_trip_{key}_ranges")
            extra[f"round_trip_{key}_ranges_psnr_db"] = psnr(back, vtk_orig)
        extra["gradient_range_vtk"], extra["gradient_range_jaxvr"] = vtk_ranges[1], jranges[1]
        vtk_back = back  # the VTK user's export
    else:
        vtk_back = vtk_round_trip(files, "round_trip")
    round_trip = psnr(vtk_back, vtk_orig)

    # the cap: one piecewise-constant TF (the fitted one) in both renderers
    jvol = jaxvr.io.read_volume(vol_path)
    if two_d:
        jvol = jvol.with_gradient_magnitude(field=0)
    cams, _, _ = jaxvr.views.read_cameras(os.path.join(root, "held_out", "cameras.json"))
    jax_fitted = np.asarray(jaxvr.render(jvol, fitted, cams, method=args.method,
                                         n_slices=args.slices))[..., :3]
    cap = psnr(jax_fitted, vtk_back)
    # rows: VTK with the original TF, jaxvr with the fitted one, VTK with the exported one
    montage(os.path.join(out, f"{case}_held_out.png"),
            [list(vtk_orig), list(jax_fitted), list(vtk_back)])
    res = {"case": case, "image_size": args.size, "views": args.views, "cg_steps": args.cg_steps,
           "held_out": args.held_out, "method": args.method, "slices": args.slices,
           "tf_resolution": args.tf_resolution, "solver": s, "steps": args.steps,
           "status": row["status"], "train_psnr_db": row["train PSNR (dB)"],
           "held_out_psnr_db": row["held-out PSNR (dB)"], "round_trip_psnr_db": round_trip,
           "renderers_cap_psnr_db": cap, "vtk_seconds": t_vtk, "fit_seconds": t_fit,
           "run_dir": run_dir, **extra}
    print(json.dumps(res, indent=1), flush=True)
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tf", choices=("1d", "2d", "both"), default="both")
    ap.add_argument("--size", type=int, default=128, help="image size (default 128)")
    ap.add_argument("--views", type=int, default=8, help="training views (default 8)")
    ap.add_argument("--held-out", type=int, default=4, help="held-out views (default 4)")
    ap.add_argument("--downsample", type=int, default=2, help="CT head block-mean factor")
    ap.add_argument("--slices", type=int, default=96)
    ap.add_argument("--method", default="segment")
    ap.add_argument("--tf-resolution", type=int, default=48)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--cg-steps", type=int, default=20, help="CG iterations per LM step")
    ap.add_argument("--solver", default="lm")
    ap.add_argument("--small", action="store_true", help="tiny: 24^2 px, 3 + 1 views, "
                    "downsample 4, 16 slices, 3 steps")
    ap.add_argument("--reuse-fit", action="store_true", help="use the last completed fit "
                    "under OUT/<case>/runs instead of fitting again (VTK renders anew)")
    ap.add_argument("--out", default="out/fit_from_vtk")
    args = ap.parse_args(argv)
    if args.small:
        args.size, args.views, args.held_out, args.downsample = 24, 3, 1, 4
        args.slices, args.steps, args.tf_resolution = 16, 3, 12
    why = unavailable()
    if why:
        print(f"fit_from_vtk: skipping: {why}")
        return 0
    vtk = _vtk()
    cases = {"1d": [False], "2d": [True], "both": [False, True]}[args.tf]
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "results.json")
    for two_d in cases:  # each case's result is kept as soon as it exists
        res = run_case(vtk, args, two_d, args.out)
        old = read_json(path) if os.path.exists(path) else []
        prev = [r for r in old if r["case"] == res["case"]]
        if res["fit_seconds"] is None and prev:  # a reused fit keeps its measured time
            res["fit_seconds"] = prev[0].get("fit_seconds")
        results = [r for r in old if r["case"] != res["case"]] + [res]
        with open(path + ".tmp", "w") as f:
            json.dump(sorted(results, key=lambda r: r["case"]), f, indent=1)
        os.replace(path + ".tmp", path)
    results = [r for r in read_json(path) if r["case"] in
               [("2d" if t else "1d") for t in cases]]
    print("\n| TF | held-out PSNR (dB) | round-trip PSNR (dB) | renderers' cap (dB) |")
    print("|---|---|---|---|")
    for r in results:
        print(f"| {r['case']} | {r['held_out_psnr_db']:.2f} | {r['round_trip_psnr_db']:.2f} | "
              f"{r['renderers_cap_psnr_db']:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
