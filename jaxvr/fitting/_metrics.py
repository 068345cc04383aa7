"""What a fit reports besides its loss: image PSNR and SSIM of renders against targets, and the
TF's error against a known TF."""

import math

import jax.numpy as jnp
import numpy as np

from ..integrals import box_mean, integral_table
from ..tf._base import AbstractTF
from ..volume import Volume


def _win_size(h: int, w: int) -> int:
    s = min(7, h, w)
    return s if s % 2 == 1 else s - 1


def image_metrics(renders: np.ndarray, targets: np.ndarray) -> dict:
    """PSNR (dB, peak 1) and SSIM (scikit-image) of renders vs targets `(N, H, W, C)`:
    pooled over views (`psnr` from the mean squared error of all views) and per view `(N,)`."""
    from skimage.metrics import peak_signal_noise_ratio, structural_similarity

    r = np.asarray(renders, np.float64)
    t = np.asarray(targets, np.float64)
    mse = float(np.mean((r - t) ** 2))
    psnr = math.inf if mse == 0 else -10 * math.log10(mse)
    h, w = t.shape[1:3]
    ws = _win_size(h, w)
    per_psnr, per_ssim = [], []
    for a, b in zip(r, t, strict=True):
        if np.array_equal(a, b):
            per_psnr.append(math.inf)
        else:
            per_psnr.append(float(peak_signal_noise_ratio(b, a, data_range=1.0)))
        if ws >= 3:
            per_ssim.append(float(structural_similarity(b, a, data_range=1.0, channel_axis=-1,
                                                        win_size=ws)))
        else:
            per_ssim.append(math.nan)
    return {"psnr": psnr, "ssim": float(np.mean(per_ssim)),
            "psnr_per_view": np.asarray(per_psnr), "ssim_per_view": np.asarray(per_ssim)}


def tf_error(fitted: AbstractTF, truth, *, volume: Volume | None = None) -> dict:
    """Relative RMS error of the fitted table against `truth` (a TF or `TFTable`): the
    ground truth's exact mean over each fitted bin (`box_mean` of its integral table) vs the
    fitted `(tau, tau*c)` `(R..., 4)`, normalised by the ground truth's largest `tau`. With
    `volume`, also weighted by the fraction of voxels whose values fall in each bin
    (`*_occupied`)."""
    ft = fitted.table()
    gt = integral_table(truth)
    edges = [np.linspace(lo, hi, r + 1) for (lo, hi), r in zip(ft.domain, ft.shape, strict=True)]
    lo = np.stack(np.meshgrid(*[e[:-1] for e in edges], indexing="ij"), axis=-1)
    hi = np.stack(np.meshgrid(*[e[1:] for e in edges], indexing="ij"), axis=-1)
    dt = gt.table.dtype
    g = np.asarray(box_mean(gt, jnp.asarray(lo, dt), jnp.asarray(hi, dt)), np.float64)
    f = np.concatenate([np.asarray(ft.tau, np.float64)[..., None],
                        np.asarray(ft.tau_c, np.float64)], axis=-1)
    scale = float(np.max(g[..., 0]))
    scale = scale if scale > 0 else 1.0
    err = (f - g) / scale
    out = {"tau_rmse": float(np.sqrt(np.mean(err[..., 0] ** 2))),
           "tau_c_rmse": float(np.sqrt(np.mean(err[..., 1:] ** 2)))}
    if volume is not None:
        samples = np.asarray(volume.fields, np.float64).reshape(volume.n_fields, -1).T
        clipped = [np.clip(samples[:, i], e[0], e[-1]) for i, e in enumerate(edges)]
        counts, _ = np.histogramdd(np.stack(clipped, axis=-1), bins=edges)
        w = counts / counts.sum()
        out["tau_rmse_occupied"] = float(np.sqrt(np.sum(w * err[..., 0] ** 2)))
        out["tau_c_rmse_occupied"] = float(np.sqrt(np.sum(w[..., None] * err[..., 1:] ** 2) / 3))
    return out


__all__ = ["image_metrics", "tf_error"]
