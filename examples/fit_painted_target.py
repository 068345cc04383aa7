"""Fit a 2-D transfer function to one painted target image (EXR).

A user paints what they want to see -- here, if no `--target` is given, the script makes such
a painting itself: it renders the default scene, repaints it (the warm structures turned
green, the outer shell faded) and writes that to `painted_target.exr`. The TF is then fitted
to the EXR file alone, composited over white (`loss="l2_over"`), with total-variation
smoothing because one view leaves much of the TF undetermined.

    python examples/fit_painted_target.py                      # paints its own target
    python examples/fit_painted_target.py --target my.exr      # your painting (RGBA or RGB)
    python examples/fit_painted_target.py --small              # a smoke test

A target of your own must be a view of the default scene from the script's camera
(`--size` pixels square), linear RGB(A) premultiplied.
"""

import argparse
import os
import sys

import numpy as np

import jaxvr
from jaxvr.fitting import FIT_SCHEDULE, fit


def camera(vol, size: int):
    """The one view the painting is made from."""
    centre = np.asarray(vol.center)
    return jaxvr.look_at(centre + vol.diagonal * np.array([0.8, -0.55, 0.5]), centre,
                         image_size=(size, size), width=0.95 * vol.diagonal)


def paint(vol, cam, n_slices: int) -> np.ndarray:
    """A 'painted' target: a render of the scene, edited as a user would in a paint program."""
    g1 = vol.value_range(field=1)[1]
    tf = jaxvr.GaussianMixture(
        means=[[0.35, 0.5 * g1], [0.75, 0.25 * g1]],
        covariances=[[0.05, 0.15 * g1], [0.05, 0.1 * g1]],
        amplitudes=[6.0, 3.0], colors=[[1.0, 0.55, 0.2], [0.2, 0.55, 1.0]],
        domain=[(0.0, 1.0), (0.0, g1)], resolution=(64, 64))
    img = np.asarray(jaxvr.render(vol, tf, cam, n_slices=n_slices, schedule=FIT_SCHEDULE),
                     np.float64)
    rgb, a = img[..., :3], img[..., 3:]
    warm = np.clip((rgb[..., 0] - rgb[..., 2]) / np.maximum(a[..., 0], 1e-6), 0, 1)[..., None]
    green = np.array([0.25, 0.85, 0.3]) * a  # repaint the warm parts green (premultiplied)
    rgb = (1 - warm) * rgb + warm * green
    h, w = a.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w]
    fade = np.where((yy / h) < 0.3, 0.5, 1.0)[..., None]  # the top of the image faded
    return np.concatenate([rgb * fade, a * fade], axis=-1).astype(np.float32)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--target", default=None, help="painted target EXR (default: paint one)")
    p.add_argument("--small", action="store_true", help="tiny sizes for a smoke test")
    p.add_argument("--size", type=int, default=None)
    p.add_argument("--solver", default="lm")
    p.add_argument("--steps", type=int, default=None)
    p.add_argument("--tv", type=float, default=1e-4, help="total-variation weight")
    p.add_argument("--out", default="out/fit_painted_target")
    args = p.parse_args(argv)
    small = args.small
    vol = jaxvr.datasets.default_scene(n=24 if small else 64)
    size = args.size or (16 if small else 96)
    n_slices = 24 if small else 96
    cam = camera(vol, size)
    os.makedirs(args.out, exist_ok=True)
    target = args.target
    if target is None:
        target = os.path.join(args.out, "painted_target.exr")
        jaxvr.io.write_exr(target, paint(vol, cam, n_slices))
        print(f"painted a target: {target}")

    g1 = vol.value_range(field=1)[1]
    bins = 8 if small else 32
    start = jaxvr.Grid.constant((bins, bins), domain=[(0.0, 1.0), (0.0, g1)], tau=1.0,
                                color=(0.5, 0.5, 0.5))
    result = fit(vol, cam, target, start, solver=args.solver, loss="l2_over",
                 background=(1.0, 1.0, 1.0), regularizers={"tv": args.tv},
                 max_steps=args.steps or (5 if small else 150), n_slices=n_slices,
                 progress=not small)
    print(result.summary())
    fitted = os.path.join(args.out, "fitted.png")
    jaxvr.io.write_png(fitted, result.renders[0], background=(1.0, 1.0, 1.0))
    jaxvr.io.write_png(os.path.join(args.out, "target.png"), jaxvr.io.read_exr(target),
                       background=(1.0, 1.0, 1.0))
    print(f"target and fitted render: {args.out}/target.png, {fitted}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
