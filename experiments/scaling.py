"""Scaling of `jaxvr.render_sharded` over forced host devices (issue 7, item 4).

For each device count k in `--devices` (default 1, 2, 4) a fresh worker process is started
with `XLA_FLAGS=--xla_force_host_platform_device_count=k` (the flag only acts before JAX is
imported) and measures, float32 throughout:

1. forward, views split: `--views` views at `--size`^2, frustum, `--slices` slices, render's
   default tiles and empty-space skipping -> views/s;
2. gradient of an L2 image loss w.r.t. a 2-D grid TF over the same views (fit's render
   defaults: one tile, no skipping) -> views/s;
3. one view at `2 --size`^2 cut into k tiles (`split="tiles"`) -> frames/s.

Each figure is the best of `--repeats` runs after a first (compiling) run; compile time is that
first run minus the best. The worker also renders with plain `render` (one device) and reports
the largest difference: images max abs, gradients max abs relative to the largest entry.
With k = 1, `render_sharded` is `render` itself.

Forced host devices share the machine's cores: on a 2-core machine the ideal speed-up is
capped at 2 however many devices are forced, and one XLA CPU device already spreads its work
over the cores. The figures show what splitting costs and gives here; real scaling needs
devices with their own compute (GPUs, hosts).

Run: python experiments/scaling.py [--devices 1 2 4] [--out docs/scaling.md]
"""

import argparse
import json
import os
import platform
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def best_time(f, repeats):
    import jax

    t0 = time.perf_counter()
    out = jax.block_until_ready(f())
    first = time.perf_counter() - t0
    runs = []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        jax.block_until_ready(f())
        runs.append((time.perf_counter() - t0, time.process_time() - c0))
    best, cpu = min(runs)
    return best, max(first - best, 0.0), out, cpu / best


def worker(args):
    import equinox as eqx
    import jax
    import jax.numpy as jnp
    import numpy as np

    import jaxvr

    k = len(jax.devices())
    vol = jaxvr.datasets.default_scene(n=args.volume)
    g1 = float(np.ceil(vol.value_range(field=1)[1] * 10) / 10)
    rng = np.random.default_rng(0)
    tf = jaxvr.Grid.from_table(rng.uniform(0.5, 4.0, (16, 16)),
                               rng.uniform(0.1, 0.9, (16, 16, 3)),
                               domain=[(0.0, 1.0), (0.0, g1)])
    cams = jaxvr.orbit(args.views, radius=3.0, image_size=(args.size, args.size), width=2.4)
    big = 2 * args.size
    one = jaxvr.look_at((2.4, 1.2, 1.3), (0.0, 0.0, 0.0), image_size=(big, big), width=2.4)
    fwd_kw = dict(method="frustum", n_slices=args.slices)
    grad_kw = dict(method="frustum", n_slices=args.slices, tile=None, skip_empty=False)
    rows = {"devices": k, "device_kind": jax.devices()[0].device_kind}

    # 1. forward, views split
    sharded = jax.jit(lambda t: jaxvr.render_sharded(vol, t, cams, split="views", **fwd_kw))
    t, c, img, cores = best_time(lambda: sharded(tf), args.repeats)
    ref = jaxvr.render(vol, tf, cams, **fwd_kw)
    rows["forward"] = {"s": t, "compile_s": c, "views_per_s": args.views / t, "cores": cores,
                       "max_diff": float(jnp.max(jnp.abs(img - ref)))}

    # 2. gradient of a loss over the views
    params, static = eqx.partition(tf, eqx.is_inexact_array)
    target = jnp.zeros((args.views, args.size, args.size, 4), jnp.float32)

    def loss(p, fn, **extra):
        im = fn(vol, eqx.combine(p, static), cams, **grad_kw, **extra)
        return jnp.mean((im - target) ** 2)

    g_sh = jax.jit(jax.grad(lambda p: loss(p, jaxvr.render_sharded, split="views")))
    t, c, g, cores = best_time(lambda: g_sh(params), args.repeats)
    g_ref = jax.jit(jax.grad(lambda p: loss(p, jaxvr.render)))(params)
    rel = max(float(jnp.max(jnp.abs(a - b)) / jnp.max(jnp.abs(b)))
              for a, b in zip(jax.tree.leaves(g), jax.tree.leaves(g_ref), strict=True))
    rows["gradient"] = {"s": t, "compile_s": c, "views_per_s": args.views / t, "cores": cores,
                        "max_rel_diff": rel}

    # 3. one big view, tiles split
    tiled = jax.jit(lambda t: jaxvr.render_sharded(vol, t, one, split="tiles", **fwd_kw))
    t, c, img, cores = best_time(lambda: tiled(tf), args.repeats)
    ref = jaxvr.render(vol, tf, one, **fwd_kw)
    rows["tiles"] = {"s": t, "compile_s": c, "frames_per_s": 1.0 / t, "cores": cores,
                     "max_diff": float(jnp.max(jnp.abs(img - ref)))}
    print("RESULT " + json.dumps(rows), flush=True)


def run_worker(k, argv):
    env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={k}",
               JAX_PLATFORMS="cpu", PYTHONPATH=ROOT)
    proc = subprocess.run([sys.executable, os.path.abspath(__file__), "--worker", *argv],
                          env=env, capture_output=True, text=True, cwd=ROOT)
    if proc.returncode != 0:
        raise RuntimeError(f"worker with {k} devices failed:\n{proc.stderr[-4000:]}")
    line = [x for x in proc.stdout.splitlines() if x.startswith("RESULT ")][-1]
    return json.loads(line[len("RESULT "):])


def report(results, args, load_before, load_after, wall):
    import jax

    base = results[0]
    lines = [
        "# Scaling over devices (measured by `python experiments/scaling.py`)",
        "",
        f"Command: `python experiments/scaling.py --devices {' '.join(map(str, args.devices))}"
        f" --views {args.views} --size {args.size} --slices {args.slices} --volume "
        f"{args.volume} --repeats {args.repeats}`",
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} CPU cores, forced host devices "
        f"({base['device_kind']}), JAX {jax.__version__}, float32. Each device count ran in "
        f"its own process. Load average (1 min) before / after: {load_before:.1f} / "
        f"{load_after:.1f} (other jobs share this machine); total {wall:.0f} s.",
        "",
        f"Scene: default scene {args.volume}^3 (2 fields), 16 x 16 grid TF, frustum, "
        f"{args.slices} slices. Times: best of {args.repeats} after a compiling run.",
        "",
        "**On this 2-core machine true scaling is capped at 2x**: forced host devices are "
        "threads sharing the same two cores. Where the cores-busy figures below stay under 1, "
        "other jobs left this run less than one core and no parallel gain can show: the rows "
        "then measure what the split costs (and that it changes nothing). Devices with their "
        "own compute (GPUs, hosts) are where the split pays.",
        "",
        f"| devices | forward, {args.views} views at {args.size}^2 (views/s) | speed-up | "
        f"gradient, {args.views} views (views/s) | speed-up | one view at {2 * args.size}^2, "
        f"tiles (frames/s) | speed-up |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results:
        f, g, t = r["forward"], r["gradient"], r["tiles"]
        lines.append(
            f"| {r['devices']} | {f['views_per_s']:.2f} | "
            f"{f['views_per_s'] / base['forward']['views_per_s']:.2f}x | "
            f"{g['views_per_s']:.2f} | {g['views_per_s'] / base['gradient']['views_per_s']:.2f}x"
            f" | {t['frames_per_s']:.2f} | "
            f"{t['frames_per_s'] / base['tiles']['frames_per_s']:.2f}x |")
    lines += [
        "",
        "Compile time (s) and agreement with one-device `render` in the same process "
        "(float32; images: max abs; gradients: max abs relative to the largest entry):",
        "",
        "| devices | compile forward / gradient / tiles (s) | cores busy forward / gradient / "
        "tiles | forward max diff | gradient max rel diff | tiles max diff |",
        "|---|---|---|---|---|---|",
    ]
    for r in results:
        f, g, t = r["forward"], r["gradient"], r["tiles"]
        lines.append(f"| {r['devices']} | {f['compile_s']:.1f} / {g['compile_s']:.1f} / "
                     f"{t['compile_s']:.1f} | {f['cores']:.2f} / {g['cores']:.2f} / "
                     f"{t['cores']:.2f} | {f['max_diff']:.1e} | {g['max_rel_diff']:.1e} | "
                     f"{t['max_diff']:.1e} |")
    lines += [
        "",
        "Cores busy: the worker's CPU time over wall time in the best run (2 at most here). "
        "With other jobs on the machine, more device threads also take a larger share of "
        "the contended cores, which flatters the multi-device rows; the load average above "
        "says how contended the run was.",
    ]
    lines += [
        "",
        "Views split: each device renders whole views (the view count is padded to a multiple "
        "of the device count). Tiles split: the view's image is cut into k tiles rendered by "
        "sub-cameras (see `jaxvr/sharding.py`).",
        "",
        "## Several GPUs or hosts",
        "",
        "The same calls run on any 1-D mesh of `jax.devices()`. On several hosts, start one "
        "process per host (or per GPU) with the same program:",
        "",
        "```python",
        "import jax",
        "jax.distributed.initialize()  # or (coordinator_address='host0:1234',",
        "                              #     num_processes=P, process_id=i)",
        "import numpy as np",
        "import jaxvr",
        "",
        "images = jaxvr.render_sharded(volume, tf, cameras)  # every process, same arguments",
        "np.asarray(images)  # eager calls return images replicated on every device: (N, H, W, 4)",
        "# inside your own jax.jit the output is laid out by XLA; gather it with",
        "# multihost_utils.process_allgather(images, tiled=True)",
        "result = jaxvr.fit(volume, cameras, targets, tf, devices=jaxvr.device_mesh())",
        "```",
        "",
        "`jax.distributed.initialize` must come before any other JAX call; on SLURM and cloud "
        "TPU it needs no arguments. Every process passes the same (host-local) volume, TF and "
        "cameras; `jit` treats them as replicated. Tested here with 2 processes x 2 CPU "
        "devices joined by `jax.distributed` (gloo): `pytest -m slow tests/test_sharding.py -k "
        "two_processes` (images and fit losses equal one device's).",
        "",
    ]
    return "\n".join(lines)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--devices", type=int, nargs="+", default=[1, 2, 4])
    p.add_argument("--views", type=int, default=8)
    p.add_argument("--size", type=int, default=64)
    p.add_argument("--slices", type=int, default=64)
    p.add_argument("--volume", type=int, default=64)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", default=os.path.join(ROOT, "docs", "scaling.md"))
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.worker:
        worker(args)
        return
    argv = ["--views", str(args.views), "--size", str(args.size), "--slices",
            str(args.slices), "--volume", str(args.volume), "--repeats", str(args.repeats)]
    load_before = os.getloadavg()[0]
    t0 = time.perf_counter()
    results = []
    for k in args.devices:
        r = run_worker(k, argv)
        print(json.dumps(r), flush=True)
        results.append(r)
    text = report(results, args, load_before, os.getloadavg()[0], time.perf_counter() - t0)
    with open(args.out, "w") as f:
        f.write(text)
    print(text)


if __name__ == "__main__":
    main()
