"""Image error measures against a reference: what every accuracy table of the project reports."""

import numpy as np


def image_errors(img, ref) -> dict:
    """RMSE, max abs and PSNR (peak 1) over all channels of `img` against `ref` (any equal
    shapes, e.g. RGBA `(H, W, 4)`), in float64, and the count of NaN/Inf values of `img` (counted
    as 0 in the errors): `{"rmse", "max_abs", "psnr_db", "non_finite"}`."""
    a = np.asarray(img, np.float64)
    r = np.asarray(ref, np.float64)
    if a.shape != r.shape:
        raise ValueError(f"img has shape {a.shape}, ref {r.shape}: they must be equal")
    bad = int(np.sum(~np.isfinite(a)))
    d = np.where(np.isfinite(a), a, 0.0) - r
    rmse = float(np.sqrt(np.mean(d * d)))
    return {"rmse": rmse, "max_abs": float(np.max(np.abs(d))),
            "psnr_db": float(20 * np.log10(1.0 / rmse)) if rmse > 0 else float("inf"),
            "non_finite": bad}


__all__ = ["image_errors"]
