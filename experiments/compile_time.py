"""Where the time to the first image and the first gradient goes: per method x slicing x {first
render, first TF gradient, first fit step}, the seconds JAX spends tracing, lowering to MLIR and
compiling in XLA's backend, the number of programs compiled and which `jit` made each, and the
size of the render's optimised HLO. Writes docs/compile-time.md.

    python experiments/compile_time.py                  # issue 25's scene: 256^2, 128 slices
    python experiments/compile_time.py --quick          # 64^2, 32 slices: checks the script
    python experiments/compile_time.py --cache DIR      # with a persistent cache (run it twice:
                                                        # the second run is a warm second process)

Each case starts from empty in-memory caches (`jax.clear_caches()`), so it measures what a new
process pays for it; without `--cache` no persistent cache is used. Scene: the default scene
(n = 64, 2 fields), a 2-D 32 x 32 grid TF, an orthographic camera.
"""

import argparse
import collections
import contextlib
import os
import platform
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxvr

EVENTS = {"/jax/core/compile/jaxpr_trace_duration": "trace",
          "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
          "/jax/core/compile/backend_compile_duration": "compile"}


@contextlib.contextmanager
def compile_events():
    """Collect JAX's compile-duration events while the block runs: a dict with the seconds per
    stage (`trace`, `lower`, `compile`), and `programs`, a Counter of the backend compiles by
    function name."""
    out = {"trace": 0.0, "lower": 0.0, "compile": 0.0, "programs": collections.Counter(),
           "cache_hits": 0}

    def on_duration(event, duration, **kw):
        stage = EVENTS.get(event)
        if stage is not None:
            out[stage] += duration
            if stage == "compile":
                out["programs"][kw.get("fun_name", "?")] += 1

    def on_event(event, **kw):
        if event == "/jax/compilation_cache/cache_hits":
            out["cache_hits"] += 1

    jax.monitoring.register_event_duration_secs_listener(on_duration)
    jax.monitoring.register_event_listener(on_event)
    try:
        yield out
    finally:
        jax.monitoring.unregister_event_duration_listener(on_duration)
        jax.monitoring.unregister_event_listener(on_event)


def scene(size: int):
    vol = jaxvr.datasets.default_scene(n=64)
    g1 = float(vol.value_range(field=1)[1])
    rng = np.random.default_rng(0)
    tf = jaxvr.Grid.from_table(rng.uniform(0.0, 3.0, (32, 32)).astype(np.float32),
                               rng.uniform(0.1, 0.9, (32, 32, 3)).astype(np.float32),
                               domain=[(0.0, 1.0), (0.0, g1)])
    cam = jaxvr.look_at((2.6, -1.8, 1.6), (0, 0, 0), image_size=(size, size), width=2.9)
    return vol, tf, cam


def measure(what, method, slicing, vol, tf, cam, n_slices):
    """One case from empty in-memory caches: wall seconds of the first call, of the second, and
    the compile events of the first."""
    kw = dict(method=method, n_slices=n_slices, slicing=slicing)
    if what == "render":
        def call():
            return jaxvr.render(vol, tf, cam, **kw)
    elif what == "gradient":
        target = jnp.zeros(cam.image_size + (4,), vol.dtype)

        def loss(t):
            return jnp.sum((jaxvr.render(vol, t, cam, **kw) - target) ** 2)

        grad = jax.grad(loss)

        def call():
            return grad(tf)
    else:  # one step of jaxvr.fit (LM), 2 views
        cams = jaxvr.orbit(2, radius=3.0, image_size=cam.image_size, width=2.9)
        targets = np.asarray(jaxvr.render(vol, tf, cams, **kw, skip_empty=False, tile=None))

        def call():
            return jaxvr.fit(vol, cams, targets, tf, solver="lm", max_steps=1, progress=False,
                             **kw)
    jax.clear_caches()
    with compile_events() as ev:
        t0 = time.perf_counter()
        jax.block_until_ready(call())
        first = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(call())
    second = time.perf_counter() - t0
    return first, second, ev


def hlo_size(method, slicing, vol, tf, cam, n_slices) -> int:
    """Characters of the optimised HLO of the forward render's program."""
    f = jax.jit(lambda t: jaxvr.render(vol, t, cam, method=method, n_slices=n_slices,
                                       slicing=slicing))
    return len(f.lower(tf).compile().as_text())


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="64^2, 32 slices")
    p.add_argument("--cache", metavar="DIR", help="use a persistent compilation cache in DIR")
    p.add_argument("--methods", default="post,segment,frustum")
    p.add_argument("--what", default="render,gradient,fit", help="cases: render,gradient,fit")
    p.add_argument("--slicings", default="view,object")
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "..", "docs",
                                                 "compile-time.md"))
    args = p.parse_args(argv)
    if args.cache:
        jaxvr.compile_cache.enable(args.cache)
    size, n_slices = (64, 32) if args.quick else (256, 128)
    vol, tf, cam = scene(size)
    rows, programs = [], {}
    for what in args.what.split(","):
        for method in args.methods.split(","):
            for slicing in args.slicings.split(","):
                first, second, ev = measure(what, method, slicing, vol, tf, cam, n_slices)
                n = sum(ev["programs"].values())
                rows.append((what, method, slicing, first, second, ev["trace"], ev["lower"],
                             ev["compile"], n, ev["cache_hits"]))
                programs[(what, method, slicing)] = ev["programs"]
                print(f"{what} {method} {slicing}: first {first:.2f} s (trace {ev['trace']:.2f},"
                      f" lower {ev['lower']:.2f}, compile {ev['compile']:.2f}; {n} programs, "
                      f"{ev['cache_hits']} cache hits), next {second:.3f} s", flush=True)
    sizes = {}
    if "render" in args.what.split(","):
        for method in args.methods.split(","):
            for slicing in args.slicings.split(","):
                sizes[(method, slicing)] = hlo_size(method, slicing, vol, tf, cam, n_slices)
    lines = [
        "# Compile time: the first image, the first gradient, the first fit step", "",
        f"`python experiments/compile_time.py{' --quick' if args.quick else ''}"
        f"{' --cache DIR' if args.cache else ''}` on {platform.node() or 'this machine'} "
        f"({os.cpu_count()} cores, JAX {jax.__version__} {jax.default_backend().upper()}, "
        f"jaxvr at {_commit()}). The default scene (n = 64, 2 fields), a 2-D 32 x 32 grid "
        f"TF, {size}^2, {n_slices} slices, defaults otherwise; each case from empty in-memory "
        f"caches{', with the persistent cache in DIR' if args.cache else ', no persistent cache'}."
        " Seconds from JAX's own compile events: tracing to jaxprs, lowering to MLIR, XLA's "
        "backend compile; programs: backend compiles.", "",
        "| case | method | slicing | first call (s) | next call (s) | trace (s) | lower (s) "
        "| compile (s) | programs | cache hits |",
        "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r[0]} | {r[1]} | {r[2]} | {r[3]:.2f} | {r[4]:.3f} | {r[5]:.2f} | "
                     f"{r[6]:.2f} | {r[7]:.2f} | {r[8]} | {r[9]} |")
    if sizes:
        lines += ["", "Optimised HLO of the forward render (characters of `compiled.as_text()`):",
                  "", "| method | slicing | HLO (k chars) |", "|---|---|---|"]
        lines += [f"| {m} | {s} | {v / 1e3:.0f} |" for (m, s), v in sizes.items()]
    lines += ["", "Programs compiled per case (function name x count):", ""]
    for (what, method, slicing), c in programs.items():
        top = ", ".join(f"`{k}` x{v}" for k, v in c.most_common())
        lines.append(f"- {what} {method} {slicing}: {top}")
    notes = ""  # a hand-written "## Notes" section of the existing file is kept
    if os.path.exists(args.out):
        old = open(args.out).read()
        if "\n## Notes" in old:
            notes = old[old.index("\n## Notes"):]
    with open(args.out + ".tmp", "w") as f:
        f.write("\n".join(lines) + "\n" + notes)
    os.replace(args.out + ".tmp", args.out)
    print(f"wrote {args.out}")
    return 0


def _commit() -> str:
    import subprocess

    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=True,
                              cwd=os.path.dirname(os.path.abspath(__file__))).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "?"


if __name__ == "__main__":
    sys.exit(main())
