"""Steady-state and first-call times of the public API on one commit, to compare two commits side
by side (a refactor must not slow the renderer): run it alternately on both, then compare.

    python experiments/same_speed.py out/after-1.json          # on this commit
    (cd /tmp/before && python /path/to/experiments/same_speed.py /tmp/before-1.json)
    ...                                                        # alternate, 2+ rounds each
    python experiments/same_speed.py --before /tmp/before-*.json --after out/after-*.json

Cases: the default scene (n = 64), a 2-D 32 x 32 grid TF, 256^2, 128 slices: the forward render
of each method view-aligned, post and frustum object-aligned, and the frustum's TF gradient.
Per case the first call (trace + compile + run, from empty in-memory caches, no persistent
cache) and the median of 5 calls after it. Only the public API is used.
"""

import argparse
import json
import statistics
import sys
import time

import jax
import jax.numpy as jnp

import jaxvr

try:
    from experiments.compile_time import scene
except ImportError:  # run as a script from experiments/
    from compile_time import scene


def cases():
    vol, tf, cam = scene(256)  # issue 25's scene, as compile_time.py measures it
    out = {}
    for m in ("post", "segment", "frustum"):
        out[f"{m} view"] = lambda m=m: jaxvr.render(vol, tf, cam, method=m, n_slices=128)
    for m in ("post", "frustum"):
        out[f"{m} object"] = lambda m=m: jaxvr.render(vol, tf, cam, method=m, slicing="object")
    target = jnp.zeros((256, 256, 4), jnp.float32)
    grad = jax.grad(lambda t: jnp.sum((jaxvr.render(vol, t, cam, n_slices=128) - target) ** 2))
    out["frustum gradient"] = lambda: grad(tf)
    return out


def measure(repeats: int = 5) -> dict:
    res = {}
    for name, f in cases().items():
        jax.clear_caches()
        t0 = time.perf_counter()
        jax.block_until_ready(f())
        first = time.perf_counter() - t0
        runs = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(f())
            runs.append(time.perf_counter() - t0)
        res[name] = {"first": first, "run": statistics.median(runs)}
        print(f"{name}: first {first:.2f} s, run {res[name]['run']:.4f} s", flush=True)
    return res


def compare(before: list[str], after: list[str]) -> None:
    def load(paths):
        runs = [json.load(open(p)) for p in paths]
        return {k: {s: statistics.median(r[k][s] for r in runs) for s in ("first", "run")}
                for k in runs[0]}

    a, b = load(before), load(after)
    print("| case | run before (s) | run after (s) | after / before | first call before (s) "
          "| first call after (s) | after / before |\n|---|---|---|---|---|---|---|")
    for k in a:
        print(f"| {k} | {a[k]['run']:.4f} | {b[k]['run']:.4f} | {b[k]['run'] / a[k]['run']:.2f} "
              f"| {a[k]['first']:.2f} | {b[k]['first']:.2f} | "
              f"{b[k]['first'] / a[k]['first']:.2f} |")
    print(f"\nmedians over {len(before)} and {len(after)} runs")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("out", nargs="?", help="the .json to write")
    p.add_argument("--before", nargs="+", help="compare: the runs of the first commit")
    p.add_argument("--after", nargs="+", help="compare: the runs of the second commit")
    args = p.parse_args(argv)
    if args.before or args.after:
        compare(args.before, args.after)
        return 0
    res = measure()
    with open(args.out, "w") as f:
        json.dump(res, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
