"""The memory estimate of a render and of its gradient (`jaxvr.render_memory`) against what XLA
allocates for the compiled program (`memory_analysis()`: arguments + temporaries + output), per
method x {forward, gradient} over image sizes, slices, chunks, dtypes, skipping (tiles),
batched cameras and object-aligned slicing. Writes docs/memory.md (the table, the ratio range).

    python experiments/memory.py            # the whole grid, about 15 min on 2 cores
    python experiments/memory.py --quick    # 2 cases per method and mode: checks the script

Each program is compiled, not run. The volume and the TF are the program's arguments, so the
allocation counts them as the estimate does. Scene: the default scene (n = 32, 2 fields), a
16 x 16 grid TF of random extinction and colour, an orthographic camera.
"""

import argparse
import os
import platform
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxvr

METHODS = ("post", "segment", "frustum")
# (image edge, slices, chunk, dtype, skip_empty, slicing, cameras)
CASES = [
    (32, 64, 8, "float32", False, "view", 1),
    (96, 64, 8, "float32", False, "view", 1),
    (96, 192, 8, "float32", False, "view", 1),
    (96, 64, 32, "float32", False, "view", 1),
    (300, 64, 8, "float32", False, "view", 1),
    (600, 64, 8, "float32", False, "view", 1),
    (96, 64, 8, "float32", True, "view", 1),
    (300, 64, 8, "float32", True, "view", 1),
    (96, 384, 8, "float32", True, "view", 1),
    (96, 64, 8, "float64", False, "view", 1),
    (96, 64, 8, "float32", False, "view", 3),
    (96, 64, 8, "float32", True, "view", 3),
    (96, 64, 16, "float32", False, "object", 1),
    (96, 16, 16, "float32", False, "object", 1),
]
QUICK = [CASES[1], CASES[6]]


def scene(dtype):
    """The default scene (n = 32) in `dtype` and a random 16 x 16 grid TF on it."""
    vol = jaxvr.datasets.default_scene(n=32)
    vol = jaxvr.Volume(np.asarray(vol.fields, dtype), spacing=vol.spacing, origin=vol.origin,
                       names=vol.names)
    rng = np.random.default_rng(0)
    g1 = float(vol.value_range(field=1)[1])
    tf = jaxvr.Grid.from_table(rng.uniform(0, 4, (16, 16)), rng.uniform(0, 1, (16, 16, 3)),
                               domain=[(0.0, 1.0), (0.0, g1)], dtype=dtype)
    return vol, tf


def measure(method, case, *, gradient):
    """(estimate, XLA's allocation, compile seconds) of one case, in bytes."""
    size, n_slices, chunk, dtype, skip, slicing, n_cams = case
    vol, tf = scene(dtype)
    if n_cams == 1:
        cam = jaxvr.look_at((2.5, 1.2, 0.8), (0.0, 0.0, 0.0), image_size=(size, size),
                            width=2.0, dtype=dtype)
    else:
        cam = jaxvr.orbit(n_cams, radius=3.0, image_size=(size, size), width=2.0, dtype=dtype)
    opts = dict(method=method, n_slices=n_slices, chunk=chunk, skip_empty=skip, slicing=slicing)
    estimate = jaxvr.render_memory(vol, tf, cam, gradient=gradient, **opts)

    def image(t, v):
        return jaxvr.render(v, t, cam, **opts)

    f = jax.grad(lambda t, v: jnp.sum(image(t, v) ** 2)) if gradient else image
    t0 = time.perf_counter()
    m = jax.jit(f).lower(tf, vol).compile().memory_analysis()
    seconds = time.perf_counter() - t0
    allocated = m.argument_size_in_bytes + m.temp_size_in_bytes + m.output_size_in_bytes
    return estimate, allocated, seconds


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="2 cases per method and mode")
    ap.add_argument("--out", default=os.path.normpath(os.path.join(
        os.path.dirname(os.path.abspath(__file__)), "..", "docs", "memory.md")))
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)  # the float64 cases
    cases = QUICK if args.quick else CASES
    rows, ratios = [], []
    for gradient in (False, True):
        for method in METHODS:
            for case in cases:
                est, got, sec = measure(method, case, gradient=gradient)
                ratios.append(est / got)
                size, n_slices, chunk, dtype, skip, slicing, n_cams = case
                rows.append(f"| {'gradient' if gradient else 'forward'} | {method} | {size}^2 | "
                            f"{n_slices} | {chunk} | {dtype} | {'yes' if skip else 'no'} | "
                            f"{slicing} | {n_cams} | {got / 2**20:.2f} | {est / 2**20:.2f} | "
                            f"{est / got:.2f} |")
                print(rows[-1], f"({sec:.1f} s to compile)", flush=True)
    text = [
        "# The memory estimate of a render and its gradient",
        "",
        "`jaxvr.render_memory` (jaxvr/_memory.py) estimates what a render, or a render and its",
        "reverse mode, needs before anything is traced; `render` compares what it adds to the",
        "volume and table with the free memory of the volume's device (the host's `MemAvailable`",
        "on CPU; off CPU, where these weights were not fitted, only beyond twice that) and",
        "refuses a request beyond it with a `ValueError` naming `camera.image_size`, what it",
        "needs and what is available (`JAXVR_MEMORY_CHECK=0` turns the check off; `render_memory`",
        "itself only estimates). The estimate is a sum of",
        "four parts, in numbers of the volume's dtype: per image pixel, per pixel marched at once",
        "(a band of rows, a batch of tiles, the intermediate image of object-aligned slicing),",
        "and in reverse mode per pixel and chunk (the carry `jax.checkpoint` keeps) and per pixel",
        "in flight and slice of a chunk (the residuals of the chunk recomputed at a time), with",
        "per-method weights fitted to XLA's programs, plus the volume and the integral table.",
        "",
        "Below, the estimate against XLA's allocation for the compiled program",
        "(`memory_analysis()`: arguments + temporaries + output; compiled, not run), the volume",
        "(default scene, n = 32, 2 fields) and a 16 x 16 grid TF as its arguments, an",
        "orthographic camera; the gradient is w.r.t. the TF of the sum of squares of the image.",
        "",
        f"Made by `python experiments/memory.py{' --quick' if args.quick else ''}` "
        f"({platform.machine()}, {os.cpu_count()} cores, jax {jax.__version__}, "
        f"{jax.default_backend()}).",
        "",
        f"**Estimate / allocation: {min(ratios):.2f} .. {max(ratios):.2f}** over {len(ratios)}"
        " programs (the claim, checked by `tests/test_memory.py`: within 0.5 .. 2).",
        "",
        "| mode | method | image | slices | chunk | dtype | skipping (tiles) | slicing | "
        "cameras | XLA MiB | estimate MiB | ratio |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
        "Float64 needs 1.5-1.8x float32's allocation, not 2x (index and flag arrays keep their",
        "size): the estimate, in numbers of the dtype, is high there. The weights were fitted to",
        "the float32 view-aligned cases without tiles; the other rows test them. The weights",
        "come from XLA's CPU programs; on a GPU, whose compiler fuses differently, they have not",
        "been measured (no GPU was lent to the session that built this).",
    ]
    tmp = args.out + ".tmp"
    with open(tmp, "w") as f:
        f.write("\n".join(text) + "\n")
    os.replace(tmp, args.out)
    print(f"ratio {min(ratios):.2f} .. {max(ratios):.2f}; wrote {args.out}")
    return 0 if 0.5 <= min(ratios) and max(ratios) <= 2.0 else 1


if __name__ == "__main__":
    sys.exit(main())
