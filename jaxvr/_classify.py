"""Classification of one slab from its samples, shared by both slicings: post-classification,
the segment's pre-integration, the frustum's box (paper Eq. 11-12) with its eye-space gradient
for surfaceness (Eq. 9-10), and Blinn-Phong shading; `Integration`, the options that say how."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from . import _checks
from ._numerics import select_max, select_min
from .integrals import LOOKUPS, point_value_planes
from .preintegrate import (
    DEFAULT_EPS,
    FORMULAS,
    check_eps,
    color_means,
    color_planes,
    exact_segment_unchecked,
    preintegrate_box_planes,
)
from .tf.surfaceness import Surfaceness


class Phong(eqx.Module):
    """Blinn-Phong shading with a headlight, from the frustum's eye-space gradient `(H, W, 3)`
    of field `field`: `C <- C (ambient + diffuse |n.l|) + specular |n.l|^shininess alpha`
    (white highlight, premultiplied), `n = -grad s / |grad s|`. All arguments keyword-only."""

    ambient: float = eqx.field(default=0.3, kw_only=True)
    diffuse: float = eqx.field(default=0.7, kw_only=True)
    specular: float = eqx.field(default=0.2, kw_only=True)
    shininess: float = eqx.field(default=32.0, kw_only=True)
    field: int = eqx.field(static=True, default=0, kw_only=True)

    def __check_init__(self):
        for name in ("ambient", "diffuse", "specular", "shininess"):
            value = getattr(self, name)
            if _checks.is_tracer(value):
                continue
            v = np.asarray(value)
            if not np.all(np.isfinite(v)) or np.any(v < 0):
                raise ValueError(f"Phong {name} must be finite and >= 0, got {value!r}")
        _checks.count(self.field, "Phong field", minimum=0)


class Integration(eqx.Module):
    """How each slab is integrated, the options that travel together from `render` (and `fit`,
    `render_sharded`, the runner) to the classification of every slab:

    - `formula`: `"kraus"` (the robust ε-ratio, Eq. 7-8), `"engel"` (Eq. 5-6) or `"exact"`
      (Eq. 1-2 along the segment; `method="segment"` only); `FORMULAS`;
    - `eps`: the ε of the ε-ratio, relative to the TF's largest extinction (>= 0; an array
      stays a traced argument; 0 is the literal Eq. 8, NaN in value and gradient in a box where
      the TF is empty -- what the default 1e-10 is for);
    - `lookup`: `"linear"` (exact integral tables) or `"nearest"` (the paper's GPU lookups);
      `min_texel`: the one-texel minimum box of nearest lookups (paper §4.1);
    - `surfaceness` (a `Surfaceness`, Eq. 10) and `shading` (a `Phong`), or None: they need the
      frustum's eye-space gradients.

    Checked on construction (one `ValueError` naming the field); the rules that also involve
    the method or the volume are `render`'s. All fields keyword-only."""

    formula: str = eqx.field(default="kraus", static=True, kw_only=True)
    eps: float = eqx.field(default=DEFAULT_EPS, kw_only=True)
    lookup: str = eqx.field(default="linear", static=True, kw_only=True)
    min_texel: bool = eqx.field(default=True, static=True, kw_only=True)
    surfaceness: Surfaceness | None = eqx.field(default=None, kw_only=True)
    shading: Phong | None = eqx.field(default=None, kw_only=True)

    def __check_init__(self):
        if self.formula not in FORMULAS:
            raise ValueError(f"formula must be one of {FORMULAS}, got {self.formula!r}")
        if self.lookup not in LOOKUPS:
            raise ValueError(f"lookup must be one of {LOOKUPS}, got {self.lookup!r}")
        check_eps(self.eps)
        if not isinstance(self.min_texel, bool):
            raise ValueError(f"min_texel must be True or False, got {self.min_texel!r}")
        if self.shading is not None and not isinstance(self.shading, Phong):
            raise ValueError(f"shading must be a jaxvr.Phong or None, got "
                             f"{type(self.shading).__name__}")
        if self.surfaceness is not None and not isinstance(self.surfaceness, Surfaceness):
            raise ValueError(f"surfaceness must be a jaxvr.Surfaceness or None, got "
                             f"{type(self.surfaceness).__name__}")

    @property
    def needs_gradient(self) -> bool:
        """Whether the frustum's eye-space gradients are needed (surfaceness or shading)."""
        return self.surfaceness is not None or self.shading is not None


def eye_gradient_frustum(front, back, pixel_front, pixel_back, dz):
    """Eye-space gradient `(H, W, F, 3)` from corner samples `(H + 1, W + 1, F)` of two slices:
    differences along the 4 parallel edges of each direction, averaged (paper §4.2)."""
    def dx(s, p):  # along +right (columns)
        e = s[:, 1:] - s[:, :-1]
        return 0.5 * (e[1:] + e[:-1]) / p[..., None]

    def dy(s, p):  # along +up (rows go down)
        e = s[:-1] - s[1:]
        return 0.5 * (e[:, 1:] + e[:, :-1]) / p[..., None]

    gx = 0.5 * (dx(front, pixel_front) + dx(back, pixel_back))
    gy = 0.5 * (dy(front, pixel_front) + dy(back, pixel_back))
    e = back - front
    gz = 0.25 * (e[1:, 1:] + e[1:, :-1] + e[:-1, 1:] + e[:-1, :-1]) / dz[..., None]
    return jnp.stack([gx, gy, gz], axis=-1)


def safe_norm(g):
    s = jnp.sum(g * g, axis=-1)
    pos = s > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, s, jnp.ones_like(s))), jnp.zeros_like(s))


def shade(rgb, alpha, grad, shading: Phong):
    g = grad[..., shading.field, :]
    norm = safe_norm(g)
    pos = norm > 0
    # headlight: l = -forward = (0, 0, -1) in eye space, n = -g/|g|, so n.l = g_z / |g|
    ndotl = jnp.abs(jnp.where(pos, g[..., 2] / jnp.where(pos, norm, jnp.ones_like(norm)), 1.0))
    lit = rgb * (shading.ambient + shading.diffuse * ndotl)[..., None]
    spec = shading.specular * ndotl**shading.shininess * alpha
    return lit + spec[..., None]


def box_of(samples):
    """Per-field `(min, max)` of a list of equal-shape sample arrays, by selections
    (`_numerics.select_max`): `jnp.min`'s derivative, which compares each sample with the
    result, is 0/0 = NaN where XLA recomputes a fused sample with other rounding (seen with
    object slicing)."""
    lo = hi = samples[0]
    for x in samples[1:]:
        lo, hi = select_min(x, lo), select_max(x, hi)
    return lo, hi


def classify(table, prev, cur, d, grad, *, method, integration: Integration, eps_abs):
    """Premultiplied colour `(r, g, b)` and `alpha`, arrays `(H, W)`, of one slab from its
    samples: `post` classifies `cur` `(H, W, F)`; `segment` pre-integrates the pair `prev`, `cur`
    `(H, W, F)`; `frustum` the box of the 8 corner samples `prev`, `cur` `(H + 1, W + 1, F)`,
    with the eye-space gradient `grad` `(H, W, F, 3)` (or None) for surfaceness and shading.
    `d` `(H, W)`: the slab's length along each pixel's ray; `eps_abs`: `integration.eps` in the
    table's units (`absolute_eps`). Shared by both slicings."""
    formula, lookup = integration.formula, integration.lookup
    surfaceness, shading = integration.surfaceness, integration.shading
    if method == "post":
        mean = point_value_planes(table, table.to_bin_planes(cur),
                                  interpolation="nearest" if lookup == "nearest" else "linear",
                                  channels=table.lookup_channels)
        return color_planes(mean[0], color_means(table, mean), d, formula="kraus",
                             eps_abs=eps_abs)
    if method == "segment" and formula == "exact":
        rgb, alpha = exact_segment_unchecked(table, prev, cur, d)
        return tuple(rgb[..., c] for c in range(3)), alpha
    if method == "segment":
        s_min, s_max = box_of([prev, cur])
    else:
        s_min, s_max = box_of([*corner_quads(prev), *corner_quads(cur)])
    rgb, alpha = preintegrate_box_planes(
        table, s_min, s_max, d, formula=formula, eps_abs=eps_abs, lookup=lookup,
        min_texel=integration.min_texel, surfaceness=surfaceness,
        gradient=None if surfaceness is None else safe_norm(grad),
    )
    if shading is not None:
        shaded = shade(jnp.stack(rgb, axis=-1), alpha, grad, shading)
        rgb = tuple(shaded[..., c] for c in range(3))
    return rgb, alpha


def corner_quads(s):
    """The 4 corner samples of each pixel, 4 arrays `(H, W, F)`, from a corner grid
    `(H+1, W+1, F)` (a list, not a stacked array: the min/max fuse with the slices)."""
    return [s[:-1, :-1], s[:-1, 1:], s[1:, :-1], s[1:, 1:]]


__all__ = ["Integration", "Phong", "box_of", "classify", "corner_quads", "eye_gradient_frustum",
           "safe_norm", "shade"]
