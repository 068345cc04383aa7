"""The exact reference (analytic ray splitting, `render_reference`'s default) against the older
fixed-step one (`render_reference(..., step=h)`): convergence of the old one to the new, and the
time of both on the CT head (issue 28). Writes its tables into docs/reference.md, between the
`<!-- reference_split:NAME -->` and `<!-- /reference_split:NAME -->` markers there.

    python experiments/reference_split.py [--old-size 256] [--sizes 512] [--full 512]
        [--skip-convergence] [--table timing]

(`--table NAME` writes the timing table between `NAME` markers, which docs/reference.md must
have: e.g. an old-against-new run at 512², `--skip-convergence --old-size 512 --sizes --full`.)

1. Convergence (`convergence`): Marschner-Lobb 33^3 (voxel spacing h = 1/16), a random 1-D
   table of 32 bins; 64^2 oblique views, orthographic and perspective, one ray per pixel. The old
   reference at steps h/2 ... h/32 (its default is h/16) against the exact image: max abs and
   RMSE.
2. Timing (`timing`): the runner's `ct_head` scene (CT /4, HU x gradient magnitude, 2-D TF of 64
   x 64 bins, `jaxvr.runner.scenes`), one ray per pixel: the old reference at its default step
   and the new one at `--old-size`, in this one process; the new one alone at `--sizes`; the
   full-resolution CT head (108 x 256 x 256, the same scene at downsample 1) at `--full`. Wall
   seconds of one call from cold in-memory caches (trace + compile + run) and, for the new one,
   of a second call; the old one runs once (minutes; its compile is ~1-2 s of it). The machine's
   load average is recorded: this is a shared machine.
"""

import argparse
import os
import re
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxvr
from jaxvr.runner.config import SceneConfig
from jaxvr.runner.scenes import make_scene

DOC = Path(__file__).resolve().parents[1] / "docs" / "reference.md"
STEPS = (2, 4, 8, 16, 32)


def errors(a, b):
    d = np.asarray(a, np.float64) - np.asarray(b, np.float64)
    return float(np.max(np.abs(d))), float(np.sqrt(np.mean(d * d)))


def convergence() -> str:
    vol = jaxvr.datasets.marschner_lobb(33, dtype=jnp.float64)
    rng = np.random.default_rng(28)
    tau = rng.uniform(0, 6, 32) * (rng.uniform(size=32) > 0.3)
    tf = jaxvr.Grid.from_table(jnp.asarray(tau), jnp.asarray(rng.uniform(0, 1, (32, 3))),
                               domain=[(0, 1)], parameterization="bounded")
    h = 2.0 / 32
    rows = []
    for proj, kw in (("orthographic", {"width": 2.8}), ("perspective", {"fov_y": 45.0})):
        cam = jaxvr.look_at((2.5, 1.5, 1.0), (0, 0, 0), image_size=(64, 64), projection=proj,
                            dtype=jnp.float64, **kw)
        t0 = time.perf_counter()
        exact = jaxvr.render_reference(vol, tf, cam, subpixels=1)
        t_new = time.perf_counter() - t0
        prev = None
        for m in STEPS:
            t0 = time.perf_counter()
            old = jaxvr.render_reference(vol, tf, cam, subpixels=1, step=h / m)
            t_old = time.perf_counter() - t0
            mx, rm = errors(old, exact)
            ratio = "" if prev is None else f"{prev / rm:.2f}"
            rows.append(f"| {proj} | h/{m}{' (default)' if m == 16 else ''} | {mx:.2e} | "
                        f"{rm:.2e} | {ratio} | {t_old:.1f} | {t_new:.1f} |")
            prev = rm
            print(rows[-1], flush=True)
    head = ("| view | old step | max abs (old - exact) | RMSE | RMSE ratio to the step before |"
            " old s | exact s |\n|---|---|---|---|---|---|---|")
    return head + "\n" + "\n".join(rows)


def timed(f):
    t0 = time.perf_counter()
    out = f()
    return out, time.perf_counter() - t0


def timing(old_size: int, sizes, full_sizes) -> str:
    rows = []

    def line(scene_name, size, which, first, second, err=None):
        e = "" if err is None else f"{err[0]:.2e} / {err[1]:.2e}"
        s2 = "" if second is None else f"{second:.1f}"
        rows.append(f"| {scene_name} | {size}² | {which} | {first:.1f} | {s2} | {e} |")
        print(rows[-1], flush=True)

    def scene(size, down):
        return make_scene(SceneConfig(name="ct_head", downsample=down, image_size=size,
                                      tf_resolution=64))

    def new(sc):
        return lambda: jaxvr.render_reference(sc.volume, sc.tf(), sc.camera, subpixels=1)

    if old_size:
        sc = scene(old_size, 4)
        exact, t1 = timed(new(sc))
        _, t2 = timed(new(sc))
        old, t_old = timed(lambda: jaxvr.render_reference(
            sc.volume, sc.tf(), sc.camera, subpixels=1, step=float(min(sc.volume.spacing)) / 16))
        line("CT /4 (27 x 64 x 64)", old_size, "old, step h/16 (its default)", t_old, None,
             errors(old, exact))
        line("CT /4 (27 x 64 x 64)", old_size, "exact", t1, t2)
        rows.append(f"| | | old / exact | {t_old / t1:.1f}x (first calls) | "
                    f"{t_old / t2:.1f}x (old / exact's second call) | |")
        print(rows[-1], flush=True)
    for size in sizes:
        sc = scene(size, 4)
        _, t1 = timed(new(sc))
        _, t2 = timed(new(sc))
        line("CT /4 (27 x 64 x 64)", size, "exact", t1, t2)
    for size in full_sizes:
        sc = scene(size, 1)
        _, t1 = timed(new(sc))
        _, t2 = timed(new(sc))
        line("CT full (108 x 256 x 256)", size, "exact", t1, t2)
    head = ("| volume | image | reference | s (first call) | s (second call) | "
            "max abs / RMSE (old - exact) |\n|---|---|---|---|---|---|")
    return head + "\n" + "\n".join(rows)


def write(name: str, text: str) -> None:
    doc = DOC.read_text()
    pattern = re.compile(
        rf"(<!-- reference_split:{name} -->\n).*?(<!-- /reference_split:{name} -->)", re.S)
    if not pattern.search(doc):
        raise SystemExit(f"{DOC}: no reference_split:{name} markers")
    DOC.write_text(pattern.sub(lambda m: m.group(1) + text + "\n" + m.group(2), doc))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old-size", type=int, default=256,
                    help="image size of the old-against-new timing (0: skip)")
    ap.add_argument("--sizes", type=int, nargs="*", default=[512],
                    help="image sizes of the new one alone, CT /4")
    ap.add_argument("--full", type=int, nargs="*", default=[512],
                    help="image sizes of the new one alone, full-resolution CT")
    ap.add_argument("--skip-convergence", action="store_true")
    ap.add_argument("--table", default="timing",
                    help="the marker name in docs/reference.md for the timing table")
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    machine = (f"{os.cpu_count()}-core CPU, JAX {jax.__version__} "
               f"({jax.devices()[0].platform}), load average at start "
               f"{os.getloadavg()[0]:.1f}")
    print(machine, flush=True)
    if not args.skip_convergence:
        write("convergence", convergence())
    table = timing(args.old_size, args.sizes, args.full)
    stamp = (f"\n\n{machine}, at end {os.getloadavg()[0]:.1f}; `python "
             f"experiments/reference_split.py {' '.join(sys.argv[1:])}`.")
    write(args.table, table + stamp)


if __name__ == "__main__":
    main()
