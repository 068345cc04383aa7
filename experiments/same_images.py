"""Renders, gradients and the float64 reference of a fixed set of small scenes, saved to one .npz,
and the comparison of two such files: run it on two commits (for example before and after a
refactor) and compare, to show that a change of structure changed no number.

    python experiments/same_images.py out/after.npz
    git worktree add /tmp/before <commit> && (cd /tmp/before && python \
        /path/to/experiments/same_images.py /tmp/before.npz)
    python experiments/same_images.py --compare /tmp/before.npz out/after.npz

Only the public API is used, so the script runs on any commit that has it. Cases: every method
(post, segment, frustum), each formula it takes, both lookups, view- and object-aligned slicing,
surfaceness and shading, skipping on and off, a batched camera, a perspective camera, the
gradient of a loss w.r.t. the TF, and `render_reference` (1- and 2-D TF).
"""

import argparse
import sys

import jax
import jax.numpy as jnp
import numpy as np

import jaxvr


def scene():
    n = 20
    z, y, x = np.meshgrid(*(np.linspace(-1, 1, n),) * 3, indexing="ij")
    f = np.exp(-2 * (x**2 + 1.5 * y**2 + 0.7 * z**2)) + 0.2 * np.sin(3 * x + 2 * y)
    vol = jaxvr.Volume(np.stack([f, np.abs(np.gradient(f)[0])]).astype(np.float32),
                       spacing=(1.0, 1.0, 1.0))
    vol1 = jaxvr.Volume(f.astype(np.float32), spacing=(1.0, 1.0, 1.0))
    rng = np.random.default_rng(0)
    tau = np.where(rng.random((12, 10)) < 0.3, 0.0, rng.random((12, 10)) * 0.6)
    col = rng.random((12, 10, 3))
    dom = [(float(f.min()), float(f.max())), (0.0, float(vol.fields[1].max()))]
    tf2 = jaxvr.Grid.from_table(tau.astype(np.float32), col.astype(np.float32), domain=dom,
                                parameterization="bounded")
    tf1 = jaxvr.Grid.from_table(tau[:, 3].astype(np.float32), col[:, 3].astype(np.float32),
                                domain=dom[:1], parameterization="bounded")
    c = np.asarray(vol.center)
    ortho = jaxvr.look_at(c + np.array([30.0, 12.0, 9.0]), c, image_size=(24, 20), width=30.0)
    persp = jaxvr.look_at(c + np.array([25.0, -14.0, 6.0]), c, image_size=(18, 22),
                          fov_y=40.0, projection="perspective")
    batch = jaxvr.orbit(3, center=c, radius=30.0, image_size=(16, 16), width=30.0)
    return vol, vol1, tf1, tf2, ortho, persp, batch


def cases():
    vol, vol1, tf1, tf2, ortho, persp, batch = scene()
    surf = jaxvr.Surfaceness(np.full((2, 6), 0.6), domain=tf2.domain, g0=(0.2, 0.1))
    out = {}
    for method, formulas in (("post", ("kraus",)), ("segment", ("kraus", "engel", "exact")),
                             ("frustum", ("kraus", "engel"))):
        for formula in formulas:
            for lookup in ("linear", "nearest") if formula != "exact" else ("linear",):
                for skip in (True, False):
                    key = f"{method}.{formula}.{lookup}.skip{int(skip)}"
                    out[f"2d.{key}"] = jaxvr.render(vol, tf2, ortho, method=method,
                                                    formula=formula, lookup=lookup, n_slices=40,
                                                    skip_empty=skip)
                    out[f"1d.{key}"] = jaxvr.render(vol1, tf1, ortho, method=method,
                                                    formula=formula, lookup=lookup, n_slices=40,
                                                    skip_empty=skip)
        out[f"persp.{method}"] = jaxvr.render(vol, tf2, persp, method=method, n_slices=40)
        out[f"batch.{method}"] = jaxvr.render(vol, tf2, batch, method=method, n_slices=30)
        out[f"object.{method}"] = jaxvr.render(vol, tf2, ortho, method=method, slicing="object")
        out[f"early.{method}"] = jaxvr.render(vol, tf2, ortho, method=method, n_slices=40,
                                              early_termination=0.05, tile=8)
        out[f"tolerance.{method}"] = jaxvr.render(vol, tf2, ortho, method=method, n_slices=40,
                                                  empty_tolerance=1e-2, tile=8)
    out["frustum.shading"] = jaxvr.render(vol, tf2, ortho, n_slices=40, shading=jaxvr.Phong())
    out["frustum.surfaceness"] = jaxvr.render(vol, tf2, ortho, n_slices=40, surfaceness=surf)
    for method in ("post", "segment", "frustum"):
        def loss(tf, method=method):
            return jnp.sum(jaxvr.render(vol, tf, ortho, method=method, n_slices=30,
                                        skip_empty=False) ** 2)
        g = jax.grad(loss)(tf2)
        out[f"grad.{method}.tau"] = g.raw_tau
        out[f"grad.{method}.colour"] = g.raw_color
    out["reference.2d"] = jaxvr.render_reference(vol, tf2, ortho, subpixels=1, step=0.25)
    out["reference.1d"] = jaxvr.render_reference(vol1, tf1, persp, subpixels=2, step=0.25)
    out["reference.surfaceness"] = jaxvr.render_reference(vol, tf2, ortho, subpixels=1, step=0.5,
                                                          surfaceness=surf)
    return {k: np.asarray(v) for k, v in out.items()}


def compare(a_path, b_path) -> int:
    a, b = np.load(a_path), np.load(b_path)
    worst = 0.0
    print("| case | bit-equal | max abs diff |\n|---|---|---|")
    for k in sorted(set(a.files) | set(b.files)):
        if k not in a.files or k not in b.files:
            print(f"| {k} | only in {'the second' if k not in a.files else 'the first'} | - |")
            continue
        d = float(np.max(np.abs(a[k].astype(np.float64) - b[k].astype(np.float64))))
        worst = max(worst, d)
        print(f"| {k} | {'yes' if np.array_equal(a[k], b[k]) else 'no'} | {d:.1e} |")
    print(f"\nlargest difference {worst:.1e} over {len(a.files)} cases")
    return 0 if worst <= 1e-6 else 1


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("paths", nargs="+", help="the .npz to write, or two to compare")
    p.add_argument("--compare", action="store_true", help="compare two .npz files")
    args = p.parse_args(argv)
    if args.compare:
        return compare(*args.paths)
    np.savez(args.paths[0], **cases())
    print(f"wrote {args.paths[0]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
