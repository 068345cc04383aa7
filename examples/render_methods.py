"""Render one data set with every sampling method and colour formula; write a PNG per render.

    python examples/render_methods.py                 # default scene, 256^2, 128 slices
    python examples/render_methods.py --small         # 48^2, 32 slices, one per method
    python examples/render_methods.py --dataset ct_head --out out/ct

The default scene has two fields (density, gradient magnitude), rendered through a 2-D
Gaussian-mixture TF; the CT head (Debian `invesalius-examples`) through a 1-D bone + skin TF.
"""

import argparse
import os
import sys
import time

import jax
import numpy as np

import jaxvr

# every (method, formula) pair the renderer supports
COMBINATIONS = [("post", "kraus"), ("segment", "kraus"), ("segment", "engel"),
                ("segment", "exact"), ("frustum", "kraus"), ("frustum", "engel")]
SMALL = [("post", "kraus"), ("segment", "exact"), ("frustum", "kraus")]  # one per method


def scene(name: str, small: bool):
    """The volume, a TF for it and a camera looking at it."""
    if name == "default":
        vol = jaxvr.datasets.default_scene(n=32 if small else 64)
        (g0, g1) = vol.value_range(field=1)
        tf = jaxvr.GaussianMixture(
            means=[[0.35, 0.5 * g1], [0.75, 0.25 * g1]],
            covariances=[[0.05, 0.15 * g1], [0.05, 0.1 * g1]],
            amplitudes=[6.0, 3.0], colors=[[1.0, 0.55, 0.2], [0.2, 0.55, 1.0]],
            domain=[(0.0, 1.0), (0.0, g1)], resolution=(64, 64))
    elif name == "ct_head":
        vol = jaxvr.datasets.ct_head(downsample=4 if small else 1)
        vol = vol.normalized("ct", -1024.0, 2986.0)  # HU -> [0, 1]
        hu = lambda v: (v + 1024.0) / 4010.0  # noqa: E731
        tf = jaxvr.GaussianMixture(
            means=[[hu(-300.0)], [hu(1000.0)]], covariances=[[0.02], [0.06]],
            amplitudes=[0.02, 0.08], colors=[[0.9, 0.65, 0.5], [1.0, 1.0, 0.92]],
            domain=[(0.0, 1.0)], resolution=(256,))
    else:
        raise SystemExit(f"unknown dataset {name!r}")
    size = 48 if small else 256
    centre = np.asarray(vol.center)
    cam = jaxvr.look_at(centre + vol.diagonal * np.array([0.9, -0.6, 0.45]), centre,
                        image_size=(size, size), width=1.05 * vol.diagonal)
    return vol, tf, cam


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dataset", default="default", choices=["default", "ct_head"])
    p.add_argument("--slices", type=int, default=None, help="slices (default 128, small 32)")
    p.add_argument("--out", default="out/render_methods")
    p.add_argument("--small", action="store_true", help="tiny sizes for a smoke test")
    args = p.parse_args(argv)
    try:
        vol, tf, cam = scene(args.dataset, args.small)
    except FileNotFoundError as err:
        print(f"skipping: {err}")
        return 0
    n_slices = args.slices or (32 if args.small else 128)
    os.makedirs(args.out, exist_ok=True)
    print(f"{args.dataset}: volume {vol.shape} x {vol.n_fields} fields, "
          f"{cam.image_size} image, {n_slices} slices")
    for method, formula in SMALL if args.small else COMBINATIONS:
        t0 = time.perf_counter()
        img = jaxvr.render(vol, tf, cam, method=method, formula=formula, n_slices=n_slices)
        jax.block_until_ready(img)
        t1 = time.perf_counter()
        img = jaxvr.render(vol, tf, cam, method=method, formula=formula, n_slices=n_slices)
        jax.block_until_ready(img)
        t2 = time.perf_counter()
        path = os.path.join(args.out, f"{args.dataset}_{method}_{formula}.png")
        jaxvr.io.write_png(path, np.asarray(img), background=(1.0, 1.0, 1.0))
        print(f"  {method:8s} {formula:6s} first call {t1 - t0:6.2f} s, then {t2 - t1:6.3f} s, "
              f"mean alpha {float(np.mean(img[..., 3])):.3f} -> {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
