"""Fit a 2-D transfer function (CT value x gradient magnitude) to views of the CT head.

The targets are renders of the head through a known bone + skin TF (a Gaussian mixture);
a dense grid TF is fitted to them from a flat start and checked on views it never saw.

    python examples/fit_2d_ct_head.py              # 64^2 views, 32 x 32 grid, 30 LM steps
    python examples/fit_2d_ct_head.py --small      # tiny: a smoke test
    python examples/fit_2d_ct_head.py --solver lbfgsb --steps 100 --out out/head

Data: Debian package `invesalius-examples` (`apt-get install invesalius-examples`); without it
the script says so and exits.
"""

import argparse
import os
import sys

import numpy as np

import jaxvr
from jaxvr.fitting import FIT_SCHEDULE, fit

HU_LO, HU_HI = -1024.0, 2986.0


def hu(v):
    """Hounsfield units -> the normalised value axis [0, 1] of the TF."""
    return (np.asarray(v, np.float64) - HU_LO) / (HU_HI - HU_LO)


def load_head(downsample: int):
    """The CT head with two fields: CT value in [0, 1] and its gradient magnitude (per mm)."""
    vol = jaxvr.datasets.ct_head(downsample=downsample)
    vol = vol.normalized("ct", HU_LO, HU_HI)
    return vol.with_gradient_magnitude(field="ct", name="gradient_magnitude")


def bone_skin_tf(vol, resolution=(64, 64)):
    """Ground truth: skin (the air/tissue boundary: values between air and tissue, high
    gradient) in a skin tone, bone (dense values) in ivory; extinction per mm."""
    gmax = float(np.percentile(np.asarray(vol.fields[1]), 99.5))
    return jaxvr.GaussianMixture(
        means=[[hu(-450.0), 0.55 * gmax], [hu(1100.0), 0.35 * gmax]],
        covariances=[[0.03, 0.2 * gmax], [0.08, 0.35 * gmax]],
        amplitudes=[0.08, 0.25],
        colors=[[0.92, 0.66, 0.52], [1.0, 0.97, 0.88]],
        domain=[(0.0, 1.0), (0.0, gmax)], resolution=resolution)


def views(vol, n: int, size: int, *, held_out: bool):
    """`n` orthographic views on a sphere around the head (held-out ones rotated off the
    training lattice)."""
    centre = np.asarray(vol.center)
    r = vol.diagonal
    if not held_out:
        return jaxvr.orbit(n, center=centre, radius=r, image_size=(size, size), width=r)
    cams = []
    for k in range(n):
        phi = 2 * np.pi * (k + 0.5) / n + 0.3
        d = np.array([np.cos(phi), np.sin(phi), 0.35 * (-1) ** k])
        cams.append(jaxvr.look_at(centre + r * d / np.linalg.norm(d), centre,
                                  image_size=(size, size), width=r))
    return jaxvr.stack_cameras(cams)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--small", action="store_true", help="tiny sizes for a smoke test")
    p.add_argument("--solver", default="lm")
    p.add_argument("--steps", type=int, default=None)
    p.add_argument("--bins", type=int, default=None, help="grid bins per axis")
    p.add_argument("--out", default="out/fit_2d_ct_head")
    args = p.parse_args(argv)
    small = args.small
    try:
        vol = load_head(downsample=4 if small else 2)
    except FileNotFoundError as err:
        print(f"skipping: the CT head is not installed here.\n{err}")
        return 0
    size, n_views, n_slices = (16, 4, 24) if small else (64, 8, 64)
    bins = args.bins or (8 if small else 32)
    steps = args.steps or (4 if small else 30)
    truth = bone_skin_tf(vol)
    render = dict(method="frustum", formula="kraus", n_slices=n_slices)
    cams = views(vol, n_views, size, held_out=False)
    vcams = views(vol, n_views, size, held_out=True)  # as many (one compiled render)
    targets = jaxvr.render(vol, truth, cams, **render, schedule=FIT_SCHEDULE)
    vtargets = jaxvr.render(vol, truth, vcams, **render, schedule=FIT_SCHEDULE)

    start = jaxvr.Grid.constant((bins, bins), domain=truth.domain, tau=0.02,
                                color=(0.5, 0.5, 0.5))
    result = fit(vol, cams, targets, start, solver=args.solver, max_steps=steps,
                 validation=(vcams, vtargets), ground_truth_tf=truth, progress=not small,
                 checkpoint=os.path.join(args.out, "checkpoint.npz"), **render)
    print(result.summary())

    os.makedirs(args.out, exist_ok=True)
    for name, imgs in (("target", vtargets), ("fit", result.val_renders)):
        for i, img in enumerate(np.asarray(imgs)):
            jaxvr.io.write_png(os.path.join(args.out, f"heldout{i}_{name}.png"), img)
    print(f"held-out views, targets and fits: {args.out}/heldout*_{{target,fit}}.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
