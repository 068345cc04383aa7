"""Named scenes for experiments: a volume, a continuous TF tabulated at any resolution, a camera.

- `default`: Marschner-Lobb density x gradient magnitude (`datasets.default_scene`); a 2-D
  TF of two Gaussians.
- `marschner_lobb`: Marschner-Lobb density; a 1-D TF, a narrow and a wide Gaussian.
- `two_field`: radius x height (`datasets.two_field_circles`); a 2-D TF of narrow peaks, each a
  thin circle in 3-D (paper Fig. 5).
- `ct_head`: CT (HU normalised to [0, 1] over -1024..2000) x gradient magnitude; a 2-D TF of
  skin and bone (needs the Debian package invesalius-examples).

TFs are Gaussian mixtures (`jaxvr.GaussianMixture`), so the same TF can be tabulated at any
resolution (`Scene.tf(resolution)`); a coarse table is the box mean of a fine one when the fine
resolution is a multiple (`Scene.tf_box_mean`), which is what a TF-resolution sweep compares.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from functools import partial

import jax.numpy as jnp
import numpy as np

import jaxvr

from .config import SceneConfig

__all__ = ["Scene", "make_scene"]


@dataclasses.dataclass(frozen=True)
class Scene:
    """A volume, a TF factory and a camera (one `SceneConfig`)."""

    config: SceneConfig
    volume: jaxvr.Volume
    mixture: Callable[[int], jaxvr.GaussianMixture]  # resolution -> the TF
    camera: jaxvr.Camera
    label: str

    @property
    def ndim(self) -> int:
        return self.volume.n_fields

    def tf(self, resolution: int | None = None) -> jaxvr.TFTable:
        """The TF table with `resolution` bins per axis (default: the config's)."""
        r = self.config.tf_resolution if resolution is None else int(resolution)
        return self.mixture(resolution=r).table()

    def tf_box_mean(self, resolution: int) -> jaxvr.TFTable:
        """The config's table box-averaged down to `resolution` bins per axis (a divisor)."""
        fine = self.tf()
        k = self.config.tf_resolution // int(resolution)
        if k * int(resolution) != self.config.tf_resolution:
            raise ValueError(f"{resolution} does not divide {self.config.tf_resolution}")
        if k == 1:
            return fine

        def down(a, extra):
            shape = []
            for r in a.shape[: self.ndim]:
                shape += [r // k, k]
            b = a.reshape(*shape, *extra)
            return b.mean(axis=tuple(range(1, 2 * self.ndim, 2)))

        return jaxvr.TFTable(down(fine.tau, ()), down(fine.tau_c, (3,)), fine.domain)


def _mixture(means, sd, amp, colors, *, domain, dt, ndim, resolution):
    return jaxvr.GaussianMixture(means, sd, amp, colors, domain=domain,
                                 resolution=(resolution,) * ndim, parameterization="bounded",
                                 dtype=dt)


def _camera(cfg: SceneConfig, dt):
    return jaxvr.look_at((2.6, -1.8, 1.6), (0, 0, 0), image_size=(cfg.image_size,) * 2,
                         width=2.9, dtype=dt)


def make_scene(cfg: SceneConfig) -> Scene:
    """Build the scene named by `cfg` (float32 or float64 per `cfg.dtype`)."""
    dt = jnp.float64 if cfg.dtype == "float64" else jnp.float32
    if cfg.name == "marschner_lobb":
        vol = jaxvr.datasets.marschner_lobb(cfg.size, dtype=dt)
        tf = partial(_mixture,
            np.array([[0.5], [0.8]]), np.array([[0.02], [0.05]]), [30.0, 8.0],
            [[0.95, 0.6, 0.2], [0.2, 0.5, 0.95]], domain=[(0.0, 1.0)], dt=dt, ndim=1)
        return Scene(cfg, vol, tf, _camera(cfg, dt), "Marschner-Lobb, 1-D TF")
    if cfg.name == "two_field":
        vol = jaxvr.datasets.two_field_circles(cfg.size, dtype=dt)
        tf = partial(_mixture,
            np.array([[0.7, 0.3], [0.9, -0.4]]), np.array([[0.015, 0.015], [0.02, 0.02]]),
            [200.0, 100.0], [[0.95, 0.6, 0.2], [0.2, 0.5, 0.95]],
            domain=[(0.0, math.sqrt(3.0)), (-1.0, 1.0)], dt=dt, ndim=2)
        return Scene(cfg, vol, tf, _camera(cfg, dt), "two-field thin curves, 2-D TF")
    if cfg.name == "ct_head":
        lo, hi = -1024.0, 2000.0
        vol = jaxvr.datasets.ct_head(downsample=cfg.downsample).normalized(0, lo, hi)
        vol = vol.with_gradient_magnitude(field=0, name="gradient_magnitude")
        if dt == jnp.float64:
            vol = jaxvr.Volume(np.asarray(vol.fields, np.float64), spacing=vol.spacing,
                               origin=vol.origin, names=vol.names)
        gmax = float(np.quantile(np.asarray(vol.fields[1]), 0.995))
        skin, bone = (-300.0 - lo) / (hi - lo), (900.0 - lo) / (hi - lo)
        tf = partial(_mixture,
            np.array([[skin, 0.4 * gmax], [bone, 0.5 * gmax]]),
            np.array([[0.04, 0.3 * gmax], [0.08, 0.4 * gmax]]), [0.05, 0.6],
            [[0.9, 0.55, 0.45], [0.95, 0.92, 0.85]], domain=[(0.0, 1.0), (0.0, gmax)],
            dt=dt, ndim=2)
        c = np.asarray(vol.center)
        cam = jaxvr.look_at(c + np.array([0.0, -2.2, 0.4]) * vol.diagonal, c, up=(0, 0, 1),
                            image_size=(cfg.image_size,) * 2, width=vol.diagonal * 0.8, dtype=dt)
        return Scene(cfg, vol, tf, cam, "CT head, 2-D TF (HU x gradient magnitude)")
    # default
    vol = jaxvr.datasets.default_scene(n=cfg.size)
    if dt == jnp.float64:
        vol = jaxvr.Volume(np.asarray(vol.fields, np.float64), spacing=vol.spacing,
                           origin=vol.origin, names=vol.names)
    gmax = float(vol.value_range(field=1)[1])
    tf = partial(_mixture,
        np.array([[0.5, 0.25 * gmax], [0.75, 0.1 * gmax]]),
        np.array([[0.03, 0.1 * gmax], [0.05, 0.05 * gmax]]), [40.0, 10.0],
        [[0.95, 0.6, 0.2], [0.2, 0.5, 0.95]], domain=[(0.0, 1.0), (0.0, gmax)],
        dt=dt, ndim=2)
    return Scene(cfg, vol, tf, _camera(cfg, dt), "default scene (density x |grad|), 2-D TF")
