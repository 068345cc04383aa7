"""The paper's section 5 scenes and measures (Kraus 2008): the smoothed CT head and its crops, the
isoline and stripe TFs, the side camera, and the image measures of Fig. 5 and 6 (isoline
coverage and closedness, high-frequency energy)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

import jaxvr


def smoothed_ct(*, smoothing_mm: float, downsample: int = 1) -> jaxvr.Volume:
    """The CT head in HU (`jaxvr.datasets.ct_head`), Gaussian-smoothed with standard deviation
    `smoothing_mm` (world mm, per axis divided by that axis's spacing; 0: none) at full
    resolution, then block-mean `downsample`d. One field `"ct"`, `(nz, ny, nx)` =
    `(108, 256, 256) // downsample`, float32."""
    from scipy import ndimage

    ct = jaxvr.datasets.ct_head()
    f = np.asarray(ct.fields[0], np.float64)
    if smoothing_mm > 0:
        sx, sy, sz = ct.spacing
        f = ndimage.gaussian_filter(f, sigma=(smoothing_mm / sz, smoothing_mm / sy,
                                              smoothing_mm / sx), mode="nearest")
    vol = jaxvr.Volume(f.astype(np.float32), spacing=ct.spacing, origin=ct.origin, names=("ct",))
    return vol.downsampled(int(downsample))


def crop(volume: jaxvr.Volume, start, size) -> jaxvr.Volume:
    """The sub-grid of `volume` with `size` `(nx, ny, nz)` voxels from voxel `start`
    `(x0, y0, z0)`: fields `(F, nz, ny, nx)`, same spacing, origin moved to the first kept
    voxel (so the crop sits where it was in world space)."""
    (x0, y0, z0), (nx, ny, nz) = (tuple(int(v) for v in start), tuple(int(v) for v in size))
    gz, gy, gx = volume.shape
    if min(x0, y0, z0) < 0 or x0 + nx > gx or y0 + ny > gy or z0 + nz > gz or min(nx, ny, nz) < 2:
        raise ValueError(f"crop start {start} size {size} (x, y, z) does not fit the grid "
                         f"{(gx, gy, gz)} (x, y, z)")
    f = volume.fields[:, z0:z0 + nz, y0:y0 + ny, x0:x0 + nx]
    (ox, oy, oz), (sx, sy, sz) = volume.origin, volume.spacing
    return jaxvr.Volume(f, spacing=volume.spacing, origin=(ox + x0 * sx, oy + y0 * sy,
                                                            oz + z0 * sz), names=volume.names)


def value_window(iso_hu: float, band_hu: float, value_bins: int) -> tuple[float, float]:
    """The TF's value domain `(lo, hi)`: `value_bins` (odd) bins of `band_hu`, the middle one
    `[iso - band/2, iso + band/2]`."""
    half = 0.5 * band_hu * value_bins
    return (iso_hu - half, iso_hu + half)


def with_clipped_gradient(volume: jaxvr.Volume, *, iso_hu: float, quantiles) -> tuple[
        jaxvr.Volume, tuple[float, float], np.ndarray]:
    """`volume` (field 0 in HU) with its gradient magnitude (HU per mm) appended as field 1,
    clipped to `(g_lo, g_hi)`, the `quantiles` `(q_lo, q_hi)` of the gradient magnitude on the
    voxels within 50 HU of `iso_hu`. Returns the volume `(2, nz, ny, nx)`, `(g_lo, g_hi)` and
    those voxels' gradient magnitudes `(n,)` (for placing isolines)."""
    g = np.asarray(volume.gradient_magnitude(field=0), np.float64)
    near = np.abs(np.asarray(volume.fields[0], np.float64) - iso_hu) < 50.0
    if near.sum() < 10:
        raise ValueError(f"fewer than 10 voxels within 50 HU of the isovalue {iso_hu} HU")
    on_iso = g[near]
    g_lo, g_hi = (float(v) for v in np.quantile(on_iso, quantiles))
    clipped = np.clip(g, g_lo, g_hi).astype(np.float32)
    return volume.with_field(clipped, name="gradient_magnitude"), (g_lo, g_hi), on_iso


def isoline_tf(*, value_domain, value_bins: int, gradient_domain, gradient_bins: int,
               line_gradients, skin_tau: float, line_tau: float, skin_color, line_color,
               dtype=jnp.float32) -> jaxvr.Grid:
    """Fig. 5's 2-D TF, a `Grid` `(value_bins, gradient_bins)`: the middle value bin is the
    skin (extinction `skin_tau`, `skin_color`), and in it the gradient bins holding each of
    `line_gradients` `(L,)` are isolines (`line_tau`, `line_color`); everything else is clear."""
    tau = np.zeros((value_bins, gradient_bins))
    col = np.zeros((value_bins, gradient_bins, 3))
    m = value_bins // 2
    tau[m, :] = skin_tau
    col[m, :] = skin_color
    g_lo, g_hi = gradient_domain
    for g in line_gradients:
        j = int(np.clip(np.floor((g - g_lo) / (g_hi - g_lo) * gradient_bins), 0,
                        gradient_bins - 1))
        tau[m, j] = line_tau
        col[m, j] = line_color
    return jaxvr.Grid.from_table(jnp.asarray(tau, dtype), jnp.asarray(col, dtype),
                                 domain=[tuple(value_domain), tuple(gradient_domain)],
                                 parameterization="bounded")


def stripe_tf(*, value_domain, value_bins: int, periods: int, tau: float, colors,
              dtype=jnp.float32) -> jaxvr.Grid:
    """Fig. 6's 2-D TF, a `Grid` `(value_bins, 2 periods)` over (HU, texture coordinate in
    [0, 1]): the middle value bin is the isosurface, with extinction `tau` everywhere on it and
    colour alternating between `colors[0]` and `colors[1]` bin by bin along the texture axis
    (`periods` stripe pairs, a square wave); everything else is clear."""
    r = 2 * int(periods)
    t = np.zeros((value_bins, r))
    col = np.zeros((value_bins, r, 3))
    m = value_bins // 2
    t[m, :] = tau
    col[m, 0::2] = colors[0]
    col[m, 1::2] = colors[1]
    return jaxvr.Grid.from_table(jnp.asarray(t, dtype), jnp.asarray(col, dtype),
                                 domain=[tuple(value_domain), (0.0, 1.0)],
                                 parameterization="bounded")


def side_camera(volume: jaxvr.Volume, direction, *, image_size: int, width_factor: float):
    """An orthographic camera looking at the volume's centre along `direction` `(3,)` (from
    outside the box, up = +z), its image `width_factor` times the box's largest extent wide."""
    d = np.asarray(direction, np.float64)
    d = d / np.linalg.norm(d)
    c = np.asarray(volume.center)
    return jaxvr.look_at(c - 2.0 * volume.diagonal * d, c, up=(0, 0, 1),
                         image_size=(image_size, image_size),
                         width=width_factor * max(volume.extent))


def line_strength(img) -> np.ndarray:
    """How much blue isoline a premultiplied linear RGBA image `(H, W, 4)` shows per pixel:
    blue minus red, `(H, W)` (the skin is reddish, B - R < 0; the isolines are blue)."""
    a = np.nan_to_num(np.asarray(img, np.float64))
    return a[..., 2] - a[..., 0]


def _dilate(mask: np.ndarray, radius: int) -> np.ndarray:
    if radius <= 0:
        return mask
    from scipy import ndimage

    return ndimage.binary_dilation(mask, structure=np.ones((3, 3), bool), iterations=radius)


def isoline_coverage(mask, ref_mask, *, tolerance: int = 0) -> float:
    """Fraction of the reference's curve pixels `ref_mask` `(H, W)` bool that `mask` `(H, W)`
    shows, counting a reference pixel as shown when a `mask` pixel lies within `tolerance`
    pixels (chessboard distance). NaN when the reference has no curve pixel."""
    ref_mask = np.asarray(ref_mask, bool)
    n = int(ref_mask.sum())
    if n == 0:
        return float("nan")
    shown = ref_mask & _dilate(np.asarray(mask, bool), tolerance)
    return float(shown.sum() / n)


def _holes(component: np.ndarray) -> int:
    """Holes of a binary image (8-connected foreground): components minus Euler number."""
    from skimage.measure import euler_number, label

    n = int(label(component, connectivity=2).max())
    return n - int(euler_number(component, connectivity=2))


def isoline_closedness(mask, ref_mask, *, tolerance: int = 1, min_size: int = 10) -> dict:
    """Are the reference's curves drawn unbroken? `mask`, `ref_mask`: `(H, W)` bool.

    Each 8-connected component `C` of `ref_mask` with at least `min_size` pixels is one
    reference curve; the method shows the part `S = C & dilate(mask, tolerance)`. `C` is
    *unbroken* when `S` is one connected piece with as many holes as `C` (a closed loop stays
    closed, an open curve has no gap). Returns `curves` (reference curves), `loops` (those with
    a hole), `pieces` (connected pieces of `S` summed over curves; `curves` when nothing is
    broken), `unbroken`, `loops_closed` (loops whose `S` keeps all their holes), and the
    fractions `unbroken_fraction`, `loops_closed_fraction` (NaN without curves / loops).
    """
    from skimage.measure import label

    ref_mask = np.asarray(ref_mask, bool)
    near = _dilate(np.asarray(mask, bool), tolerance)
    lab = label(ref_mask, connectivity=2)
    curves = loops = pieces = unbroken = loops_closed = 0
    for k in range(1, int(lab.max()) + 1):
        comp = lab == k
        if comp.sum() < min_size:
            continue
        curves += 1
        shown = comp & near
        n_pieces = int(label(shown, connectivity=2).max())
        pieces += n_pieces
        h_ref = _holes(comp)
        h_shown = _holes(shown) if n_pieces else 0
        if h_ref > 0:
            loops += 1
            loops_closed += int(h_shown >= h_ref)
        unbroken += int(n_pieces == 1 and h_shown == h_ref)
    return {"curves": curves, "loops": loops, "pieces": pieces, "unbroken": unbroken,
            "loops_closed": loops_closed,
            "unbroken_fraction": unbroken / curves if curves else float("nan"),
            "loops_closed_fraction": loops_closed / loops if loops else float("nan")}


def luminance(img) -> np.ndarray:
    """Linear luminance `(H, W)` of a premultiplied linear RGBA image `(H, W, 4)` over black
    (Rec. 709 weights)."""
    a = np.nan_to_num(np.asarray(img, np.float64))
    return 0.2126 * a[..., 0] + 0.7152 * a[..., 1] + 0.0722 * a[..., 2]


def high_frequency_energy(image, cutoff: float) -> float:
    """Mean square of the part of a `(H, W)` image above `cutoff` cycles per pixel (radial
    frequency `sqrt(fx^2 + fy^2)` of the 2-D DFT, strictly above): by Parseval
    `sum_{|f| > cutoff} |F|^2 / (H W)^2`. The DFT is periodic, so the image should fade to a
    constant at its border (a rendered object on an empty background does)."""
    x = np.asarray(image, np.float64)
    if x.ndim != 2:
        raise ValueError(f"image must be (H, W), got shape {x.shape}")
    h, w = x.shape
    spec = np.fft.fft2(x - x.mean())
    f = np.hypot(np.fft.fftfreq(h)[:, None], np.fft.fftfreq(w)[None, :])
    return float(np.sum(np.abs(spec[f > cutoff]) ** 2) / (h * w) ** 2)


def texture_frequency(camera: jaxvr.Camera, volume: jaxvr.Volume, direction,
                      periods: int) -> float:
    """The stripes' fundamental frequency in cycles per pixel where the isosurface faces the
    camera and the stripe direction lies in the image plane: pixel size over the stripe period
    (the extent of the volume's box along `direction` `(3,)` over `periods`)."""
    d = np.asarray(direction, np.float64)
    d = d / np.linalg.norm(d)
    lo, hi = (np.asarray(b, np.float64) for b in volume.bounds)
    corners = np.array([[(lo, hi)[i][0], (lo, hi)[j][1], (lo, hi)[k][2]]
                        for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    extent = float(np.ptp(corners @ d))
    return float(camera.pixel_size) / (extent / periods)


__all__ = ["crop", "high_frequency_energy", "isoline_closedness", "isoline_coverage", "isoline_tf",
           "line_strength", "luminance", "side_camera", "smoothed_ct", "stripe_tf",
           "texture_frequency", "value_window", "with_clipped_gradient"]
