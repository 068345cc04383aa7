"""The `jaxvr` command line: a thin layer over the library.

    jaxvr info                         versions and devices
    jaxvr render [--out DIR] [...]     render the bundled default scene (or a data set) to EXR + PNG
"""

import argparse
import importlib.metadata
import os
import sys
import time


def _info(_args) -> int:
    import jax

    for pkg in ("jaxvr", "jax", "jaxlib", "equinox", "optimistix", "jaxopt", "numpy", "OpenEXR",
                "scikit-image"):
        try:
            print(f"{pkg:14s} {importlib.metadata.version(pkg)}")
        except importlib.metadata.PackageNotFoundError:
            print(f"{pkg:14s} (not installed)")
    print(f"{'devices':14s} {', '.join(str(d) for d in jax.devices())}")
    return 0


SCENES = ("default", "marschner_lobb", "ct_head")


def _scene(name: str):
    """Volume, TF and camera of a named scene."""
    import jax.numpy as jnp
    import numpy as np

    import jaxvr

    if name == "ct_head":
        vol = jaxvr.datasets.ct_head(downsample=2)
        lo, hi = -1024.0, 2000.0
        vol = vol.normalized(0, lo, hi)
        tau = np.zeros(128, np.float32)
        s = (np.arange(128) + 0.5) / 128 * (hi - lo) + lo
        tau[(s > -400) & (s < 200)] = 0.8  # skin
        tau[s > 500] = 40.0  # bone
        col = np.where((s > 500)[:, None], [0.95, 0.92, 0.85], [0.9, 0.55, 0.45]).astype(np.float32)
        tf = jaxvr.Grid.from_table(jnp.asarray(tau), jnp.asarray(col), domain=[(0.0, 1.0)],
                                   parameterization="bounded")
        c = np.asarray(vol.center)
        cam = jaxvr.look_at(c + np.array([0.0, -2.2, 0.4]) * vol.diagonal, c, up=(0, 0, 1),
                            image_size=(256, 256), width=vol.diagonal * 0.8)
        return vol, tf, cam
    if name == "marschner_lobb":
        vol = jaxvr.datasets.marschner_lobb(64)
        tau = np.where((np.arange(64) + 0.5) / 64 > 0.5, 30.0, 0.0).astype(np.float32)
        col = np.tile(np.array([[0.9, 0.7, 0.4]], np.float32), (64, 1))
        tf = jaxvr.Grid.from_table(jnp.asarray(tau), jnp.asarray(col), domain=[(0.0, 1.0)],
                                   parameterization="bounded")
    else:
        vol = jaxvr.datasets.default_scene(n=64)
        gmax = float(vol.value_range(field=1)[1])
        tf = jaxvr.GaussianMixture(
            jnp.asarray([[0.5, 0.25 * gmax], [0.75, 0.1 * gmax]], jnp.float32),
            np.array([[0.03, 0.1 * gmax], [0.05, 0.05 * gmax]]), [40.0, 10.0],
            [[0.95, 0.6, 0.2], [0.2, 0.5, 0.95]], domain=[(0.0, 1.0), (0.0, gmax)],
            resolution=(64, 64)).table()
    cam = jaxvr.look_at((2.6, -1.8, 1.6), (0, 0, 0), image_size=(256, 256), width=2.9)
    return vol, tf, cam


def _render(args) -> int:
    import numpy as np

    import jaxvr

    vol, tf, cam = _scene(args.scene)
    t0 = time.perf_counter()
    img = jaxvr.render(vol, tf, cam, method=args.method, n_slices=args.slices)
    img = np.asarray(img)
    elapsed = time.perf_counter() - t0
    os.makedirs(args.out, exist_ok=True)
    base = os.path.join(args.out, f"{args.scene}_{args.method}")
    jaxvr.io.write_exr(base + ".exr", img)
    jaxvr.io.write_png(base + ".png", img, background=(1.0, 1.0, 1.0))
    print(f"rendered {args.scene} ({args.method}, {args.slices} slices, "
          f"{img.shape[1]}x{img.shape[0]}) in {elapsed:.2f} s including compilation")
    print(f"wrote {base}.exr and {base}.png")
    return 0


def main(argv=None) -> int:
    """Entry point of the `jaxvr` console script; `argv` defaults to `sys.argv[1:]`."""
    parser = argparse.ArgumentParser(prog="jaxvr", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("info", help="versions and devices").set_defaults(func=_info)
    r = sub.add_parser("render", help="render a bundled scene to EXR and PNG")
    r.add_argument("--scene", choices=SCENES, default="default")
    r.add_argument("--method", choices=("post", "segment", "frustum"), default="frustum")
    r.add_argument("--slices", type=int, default=128)
    r.add_argument("--out", default="out")
    r.set_defaults(func=_render)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
