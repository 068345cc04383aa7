"""The float64 ground-truth renderer (DESIGN §4).

Each pixel is the average of `S x S` sub-pixel rays (area-averaged ground truth; `S = 1` gives
the point-sampled one). Each ray is clipped exactly to the box of voxel centres.

By default (`step=None`) a ray is integrated *exactly* by analytic ray splitting
(`_ray_splitting.py`, Weiss & Westermann, EuroVis 2021): walked cell by cell, cut where the
trilinear field (a cubic along the ray inside a cell) crosses a TF bin edge, each piece
composited in closed form. Nothing is approximated along the ray: the only approximation is the
finite number of sub-pixel rays (docs/reference.md).

With a `step` (or with `surfaceness`, whose gradient-magnitude factor is not piecewise constant
along a ray) the older fixed-step path runs: the ray is cut into steps no longer than `step`, and
on each step the TF is integrated exactly (paper Eq. 1-2 in closed form for the piecewise-constant
TF) between the trilinear samples at its ends, i.e. the field is taken as *linear* within a step
(error O(step^2), and a feature thinner than a step near a voxel plane can be missed).

Sub-pixel convergence, measured on a 17^3 Marschner-Lobb test (tests/test_render.py): doubling S
changes the image by RMS 1.5e-2 (S 2 -> 4), 2.9e-3 (4 -> 8), 7e-4 (8 -> 16): second order in RMS
but only first order at silhouettes (max abs 4.5e-3 at S 8 -> 16), so an area-averaged reference
is accurate to ~1e-3, not 1e-4; the point-sampled one (S = 1) is exact.
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import _checks
from ._ray_splitting import integrate_rays
from .camera import Camera
from .integrals import IntegralTable, check_fields
from .tf._base import AbstractTF, TFTable
from .tf.surfaceness import Surfaceness
from .volume import Volume

# The ground truth shares no code with the renderer it judges (jaxvr.render and the modules it
# uses): its ray clipping, its TF tables and its segment integral are its own, below, so that a
# bug in one of the renderer's would not cancel out in every render-against-reference test.


class _Bins(eqx.Module):
    """A piecewise-constant TF as the reference reads it: `tau` `(R_1, ..., R_F)`, `tau_c`
    `(R_1, ..., R_F, 3)` (premultiplied), over `domain` (static)."""

    tau: jax.Array
    tau_c: jax.Array
    domain: tuple[tuple[float, float], ...] = eqx.field(static=True)

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(self.tau.shape)

    @property
    def ndim(self) -> int:
        return len(self.domain)


def _bins_of(tf) -> _Bins:
    """The TF's bins, from a TF module, a `TFTable` or an `IntegralTable` (its bin table)."""
    if isinstance(tf, AbstractTF):
        tf = tf.table()
    if isinstance(tf, TFTable):
        return _Bins(jnp.asarray(tf.tau), jnp.asarray(tf.tau_c), tuple(tf.domain))
    if isinstance(tf, IntegralTable):
        return _Bins(tf.table[..., 0], tf.table[..., 1:], tuple(tf.domain))
    raise ValueError(f"tf must be a transfer function, TFTable or IntegralTable, got "
                     f"{type(tf).__name__}")


def _clip_to_box(origin, direction, lo, hi):
    """Ray parameters `(t_enter, t_leave)` `(...)` of rays `origin + t direction` `(..., 3)` in
    the closed box `[lo, hi]` (Kay-Kajiya slabs; `t_enter >= t_leave` where a ray misses). A
    ray parallel to a slab is inside it for every t, or for none."""
    shape = (1,) * (origin.ndim - 1) + (3,)
    lo, hi = (jnp.asarray(b, origin.dtype).reshape(shape) for b in (lo, hi))
    parallel = direction == 0
    inv = 1.0 / jnp.where(parallel, 1.0, direction)
    t_lo, t_hi = (lo - origin) * inv, (hi - origin) * inv
    within = (origin >= lo) & (origin <= hi)
    enter = jnp.where(parallel, jnp.where(within, -jnp.inf, jnp.inf), jnp.minimum(t_lo, t_hi))
    leave = jnp.where(parallel, jnp.where(within, jnp.inf, -jnp.inf), jnp.maximum(t_lo, t_hi))
    return jnp.max(enter, axis=-1), jnp.min(leave, axis=-1)


def _segment(bins: _Bins, s_a, s_b, length, max_cuts: int):
    """Paper Eq. 1-2 in closed form along the segment from values `s_a` to `s_b` `(..., F)`
    (linear between them) of world length `length` `(...)`: premultiplied `(rgb (..., 3),
    alpha (...))`. The segment is cut where any field crosses an interior bin edge (the first
    `max_cuts` above its lower end per field, enough by `_max_cuts`); on each piece the TF is
    constant and the piece composites exactly. Values outside the domain take the edge bins."""
    cuts = [jnp.zeros(s_a.shape[:-1] + (1,)), jnp.ones(s_a.shape[:-1] + (1,))]
    u_a, u_b = [], []
    for f, ((lo, hi), r) in enumerate(zip(bins.domain, bins.shape, strict=True)):
        a = (s_a[..., f] - lo) * (r / (hi - lo))
        b = (s_b[..., f] - lo) * (r / (hi - lo))
        u_a.append(a)
        u_b.append(b)
        n = min(max_cuts, r - 1)
        if n < 1:
            continue
        k = jnp.arange(float(n)).reshape((1,) * a.ndim + (n,))
        if n == r - 1:
            edge = 1.0 + k
        else:
            edge = jnp.floor(jnp.minimum(a, b))[..., None] + 1.0 + k
        span = (b - a)[..., None]
        moving = span != 0
        w = (edge - a[..., None]) / jnp.where(moving, span, 1.0)
        keep = moving & (w > 0) & (w < 1) & (edge >= 1) & (edge <= r - 1)
        cuts.append(jnp.where(keep, w, 1.0))
    w = jnp.sort(jnp.concatenate(cuts, axis=-1), axis=-1)
    piece = jnp.diff(w, axis=-1)  # (..., P)
    centre = 0.5 * (w[..., 1:] + w[..., :-1])
    index = tuple(
        jnp.clip(jnp.floor(a[..., None] + centre * (b - a)[..., None]), 0, r - 1).astype(int)
        for a, b, r in zip(u_a, u_b, bins.shape, strict=True))
    tau, tau_c = bins.tau[index], bins.tau_c[index]  # (..., P), (..., P, 3)
    piece_len = length[..., None] * piece
    depth = tau * piece_len
    # emission of a piece: tau c l (1 - e^-x) / x, x -> 0: tau c l
    grow = jnp.where(depth > 0, -jnp.expm1(-depth) / jnp.where(depth > 0, depth, 1.0), 1.0)
    # shifted, not cumsum - depth, which cancels to 0 behind a very deep piece
    before = jnp.concatenate(
        [jnp.zeros_like(depth[..., :1]), jnp.cumsum(depth, axis=-1)[..., :-1]], axis=-1)
    rgb = jnp.sum(tau_c * (piece_len * grow * jnp.exp(-before))[..., None], axis=-2)
    return rgb, -jnp.expm1(-jnp.sum(depth, axis=-1))


def _subpixel_rays(camera: Camera, s: int, dt):
    """Rays through `S x S` sub-pixel centres: origin, direction `(H, W, S*S, 3)`."""
    h, w = camera.image_size
    off = (jnp.arange(s, dtype=dt) + 0.5) / s
    cols = (jnp.arange(w, dtype=dt)[:, None] + off[None, :] - w / 2).reshape(-1)  # (W*S,)
    rows = (h / 2 - jnp.arange(h, dtype=dt)[:, None] - off[None, :]).reshape(-1)  # (H*S,)
    p = camera.pixel_size.astype(dt)
    u = jnp.broadcast_to(cols[None, :] * p, (h * s, w * s))
    v = jnp.broadcast_to(rows[:, None] * p, (h * s, w * s))
    right, up, fwd, eye = (x.astype(dt) for x in (camera.right, camera.up, camera.forward,
                                                   camera.eye))
    offset = u[..., None] * right[None, None] + v[..., None] * up[None, None]
    if camera.projection == "orthographic":
        origin = eye[None, None] + offset
        direction = jnp.broadcast_to(fwd[None, None], offset.shape)
    else:
        origin = jnp.broadcast_to(eye[None, None], offset.shape)
        direction = fwd[None, None] + offset
    return origin, direction


@eqx.filter_jit
def _reference_impl(volume: Volume, bins: _Bins, camera: Camera, n_steps: int, s: int,
                    surfaceness, grad_volume, max_cuts):
    dt = jnp.float64
    origin, direction = _subpixel_rays(camera, s, dt)
    lo, hi = volume.bounds
    t_in, t_out = _clip_to_box(origin, direction, lo, hi)
    if camera.projection == "perspective":
        t_in = jnp.maximum(t_in, 0.0)
    hit = t_out > t_in
    t0 = jnp.where(hit, t_in, 0.0)
    h = jnp.where(hit, (t_out - t_in) / n_steps, 0.0)
    ray_len = jnp.sqrt(jnp.sum(direction * direction, axis=-1))
    seg_len = h * ray_len

    def sample(t):
        return volume.sample(origin + t[..., None] * direction)

    def step(carry, k):
        acc, prev = carry
        t = t0 + (k + 1.0) * h
        cur = sample(t)
        if surfaceness is None:
            d = seg_len
        else:
            t_mid = t - 0.5 * h
            gmag = grad_volume.sample(origin + t_mid[..., None] * direction)
            d = seg_len * surfaceness.extinction_scale(0.5 * (prev + cur), gmag)
        rgb, alpha = _segment(bins, prev, cur, d, max_cuts)
        seg = jnp.concatenate([rgb, alpha[..., None]], axis=-1)
        return (acc + (1.0 - acc[..., 3:]) * seg, cur), None

    acc0 = jnp.zeros((*origin.shape[:-1], 4), dt)
    (acc, _), _ = jax.lax.scan(step, (acc0, sample(t0)), jnp.arange(n_steps, dtype=dt))
    hh, ww = camera.image_size
    return acc.reshape(hh, s, ww, s, 4).mean(axis=(1, 3))


def _split_impl(volume: Volume, bins: _Bins, camera: Camera, s: int) -> np.ndarray:
    """The exact path: every sub-pixel ray by analytic ray splitting, averaged per pixel."""
    origin, direction = _subpixel_rays(camera, s, jnp.float64)  # (H S, W S, 3)
    lo, hi = volume.bounds
    t_in, t_out = _clip_to_box(origin, direction, lo, hi)
    if camera.projection == "perspective":
        t_in = jnp.maximum(t_in, 0.0)
    rgba = integrate_rays(volume.fields, volume.spacing, volume.origin, bins.tau, bins.tau_c,
                          bins.domain, origin.reshape(-1, 3), direction.reshape(-1, 3),
                          t_in.reshape(-1), t_out.reshape(-1))
    hh, ww = camera.image_size
    return np.asarray(rgba).reshape(hh, s, ww, s, 4).mean(axis=(1, 3))


def _max_cuts(volume: Volume, bins: _Bins, step: float) -> int:
    """A bound on the bin boundaries one step can cross on any TF axis.

    Along a ray the trilinear interpolant changes by at most `step * sum_a max|d f / d x_a|`,
    and the largest partial derivative of a trilinear interpolant is the largest difference of
    neighbouring voxels over the spacing; in bin units times `R_f / (hi_f - lo_f)`.
    """
    f = np.asarray(volume.fields, np.float64)
    worst = 0
    for k, ((lo, hi), r) in enumerate(zip(bins.domain, bins.shape, strict=True)):
        slope = sum(float(np.max(np.abs(np.diff(f[k], axis=ax)), initial=0.0)) / sp
                    for ax, sp in zip((2, 1, 0), volume.spacing, strict=True))
        worst = max(worst, int(math.ceil(step * slope * r / (hi - lo))) + 1)
    return worst


def render_reference(
    volume: Volume,
    tf,
    camera: Camera,
    *,
    subpixels: int = 2,
    step: float | None = None,
    surfaceness: Surfaceness | None = None,
) -> np.ndarray:
    """Float64 ground-truth render, a numpy array `(H, W, 4)` (premultiplied linear RGBA), of
    `volume` through `tf` (a TF module, `TFTable` or `IntegralTable`) seen by one `camera`.

    `subpixels` S: S x S rays per pixel, averaged. `step=None` (the default): every ray exactly,
    by analytic ray splitting (no step, float64 rounding only). A `step` (world units, > 0)
    selects the fixed-step path instead, the field linear within each step. That path stays for
    `surfaceness` (paper Eq. 10 with the gradient magnitude of each field, central differences,
    world units, at the middle of each step: that factor is not piecewise constant along a ray,
    so there is no exact split), where `step=None` means 1/16 of the smallest voxel spacing, and
    for the callers that pass a step (the runner's `paper` kind, experiments/same_images.py, the
    convergence table of docs/reference.md). Runs with float64 enabled for its duration,
    whatever the global setting; `tf` and `volume` are converted to float64.
    """
    if not isinstance(volume, Volume):
        raise ValueError(f"volume must be a jaxvr.Volume, got {type(volume).__name__}")
    if not isinstance(camera, Camera) or camera.eye.ndim != 1:
        raise ValueError("camera must be a single (unbatched) jaxvr.Camera")
    s = _checks.count(subpixels, "subpixels")
    exact = step is None and surfaceness is None
    if step is None:
        step = float(min(volume.spacing)) / 16
    step = _checks.real(step, "step", lo=0, lo_open=True)
    bins0 = _bins_of(tf)
    check_fields(volume, bins0, surfaceness)
    if exact:
        with jax.enable_x64(True):
            to64 = lambda x: x.astype(jnp.float64) if eqx.is_inexact_array(x) else x  # noqa: E731
            return _split_impl(jax.tree_util.tree_map(to64, volume),
                               jax.tree_util.tree_map(to64, bins0),
                               jax.tree_util.tree_map(to64, camera), s)
    lo, hi = (np.asarray(b, np.float64) for b in volume.bounds)
    n_steps = max(1, int(math.ceil(float(np.linalg.norm(hi - lo)) / step)))
    max_cuts = _max_cuts(volume, bins0, step)
    with jax.enable_x64(True):
        to64 = lambda x: x.astype(jnp.float64) if eqx.is_inexact_array(x) else x  # noqa: E731
        vol64 = jax.tree_util.tree_map(to64, volume)
        bins = jax.tree_util.tree_map(to64, bins0)
        cam64 = jax.tree_util.tree_map(to64, camera)
        surf64 = None if surfaceness is None else jax.tree_util.tree_map(to64, surfaceness)
        grad_volume = None
        if surfaceness is not None:
            grads = [np.asarray(vol64.gradient_magnitude(field=f)) for f in range(vol64.n_fields)]
            grad_volume = Volume(np.stack(grads), spacing=vol64.spacing, origin=vol64.origin)
        return np.asarray(_reference_impl(vol64, bins, cam64, n_steps, s, surf64, grad_volume,
                                          max_cuts))


__all__ = ["render_reference"]
