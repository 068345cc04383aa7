"""The issue's hardest matched-error point, timed alternated in one process: the CT head /4 at
512² (the runner's `ct_head` scene, 2-D TF of 64 bins), RMSE <= 0.003 against the float64
reference. The plain JAX marcher (`jaxvr.peers.plain_jax`) needs 256 slices for it
(RMSE 0.00245; 0.00303 at 224), jaxvr's post with nearest lookups 224 (0.00286), both figures
from `jaxvr run configs/perf_targets_512_skip.yaml`. Each round renders every variant once, in
turn, so that the machine's load falls on all of them alike (`perf.alternated`); medians (and
minima) over the rounds after a first, compiling render, and each variant's speed-up over the
plain marcher.

Variants: post with exact skipping (render's defaults), with `empty_tolerance=1e-3`, and with
`empty_tolerance=1e-3` in the skipping granularity of before 37f28e9 (32-px tiles, 16-slice
chunks). `--reference DIR/arrays/ct_head.reference.npy` (from a run of that config) adds each
image's RMSE.

Run: python experiments/matched_ct.py [--rounds 9] [--reference PATH]
"""

import argparse

import jax
import numpy as np

import jaxvr
from jaxvr.metrics import image_errors
from jaxvr.peers import plain_jax
from jaxvr.runner.config import SceneConfig
from jaxvr.runner.scenes import make_scene

try:
    from experiments.perf import alternated
except ImportError:  # run as a script from experiments/
    from perf import alternated


def variants(scene):
    """name -> a function rendering it, `(512, 512, 4)`."""
    vol, tf, cam = scene.volume, scene.tf(), scene.camera

    def post(**kw):
        return lambda: jaxvr.render(vol, tf, cam, method="post", lookup="nearest",
                                    n_slices=224, **kw)

    return {
        "plain JAX marcher, 256 slices": plain_jax.make_renderer(vol, tf, cam, 256),
        "post, 224 slices, exact skipping": post(),
        "post, 224 slices, empty_tolerance 1e-3": post(empty_tolerance=1e-3),
        "post, 224 slices, empty_tolerance 1e-3, 32-px tiles, 16-slice chunks":
            post(empty_tolerance=1e-3, tile=32, chunk=16),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--reference", default=None,
                    help="the float64 reference image (.npy, (512, 512, 4)) for RMSEs")
    args = ap.parse_args(argv)
    if args.rounds < 1:
        raise SystemExit(f"--rounds must be >= 1, got {args.rounds}")
    ref = None if args.reference is None else np.load(args.reference)
    scene = make_scene(SceneConfig(name="ct_head", downsample=4, image_size=512,
                                   tf_resolution=64))
    fs = variants(scene)
    rmse = {} if ref is None else {name: image_errors(f(), ref)["rmse"] for name, f in fs.items()}
    times = alternated(fs, args.rounds, compiled=ref is not None)
    base = next(iter(times))
    med0, min0 = np.median(times[base]), np.min(times[base])
    print(f"CT head /4, 512², {args.rounds} alternated rounds, {jax.devices()[0].platform}\n")
    print("| variant | median (s) | min (s) | x plain (medians) | x plain (minima) |"
          + (" RMSE |" if ref is not None else ""))
    print("|---|---|---|---|---|" + ("---|" if ref is not None else ""))
    for name, ts in times.items():
        line = (f"| {name} | {np.median(ts):.3f} | {np.min(ts):.3f} | "
                f"{med0 / np.median(ts):.2f} | {min0 / np.min(ts):.2f} |")
        if ref is not None:
            line += f" {rmse[name]:.5f} |"
        print(line)


if __name__ == "__main__":
    main()
