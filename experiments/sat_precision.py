"""Precision of float32 summed-area tables against float64 (core issue, item 3).

Measures, on a 1024 x 1024 table with tau uniform in [0, 1e3] (and tau*c channels):
  - the paper's naive float32 running sum ("iteratively summing left and lower neighbours"),
  - jaxvr's pairwise prefix sums (`jaxvr.summed_area_table`),
as the largest box-integral error over 20000 random integer boxes, relative to the table total;
and the error of the *mean* over thin boxes (width 0.01 bin, anywhere in the table) from
`box_integral / V` (differences of corner values) against jaxvr's `box_mean`.

Run: python experiments/sat_precision.py   (prints a Markdown table)
"""

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

from jaxvr import TFTable, box_integral, box_mean, integral_table, summed_area_table  # noqa: E402


def measure(r: int = 1024, n_boxes: int = 20000, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    tau = rng.uniform(0, 1e3, (r, r))
    col = rng.uniform(0, 1, (r, r, 3))
    v64 = np.concatenate([tau[..., None], tau[..., None] * col], axis=-1)
    sat64 = np.pad(v64.cumsum(0).cumsum(1), ((1, 0), (1, 0), (0, 0)))
    v32 = v64.astype(np.float32)
    naive = np.pad(v32.cumsum(0, dtype=np.float32).cumsum(1, dtype=np.float32),
                   ((1, 0), (1, 0), (0, 0)))
    ours = np.asarray(summed_area_table(jnp.asarray(v32)))
    total = sat64[-1, -1, 0]
    p, q = rng.integers(0, r + 1, (n_boxes, 2)), rng.integers(0, r + 1, (n_boxes, 2))
    a, b = np.minimum(p, q), np.maximum(p, q)

    def box(s):
        s = s.astype(np.float64)
        return s[b[:, 0], b[:, 1]] - s[a[:, 0], b[:, 1]] - s[b[:, 0], a[:, 1]] + s[a[:, 0], a[:, 1]]

    ref = box(sat64)
    out = {
        "naive_box_rel_total": float(np.abs(box(naive) - ref).max() / total),
        "pairwise_box_rel_total": float(np.abs(box(ours) - ref).max() / total),
    }
    # Thin boxes: mean over a 0.01-bin square, compared with the bin's value (the exact mean).
    dom = [(0.0, 1.0), (0.0, 1.0)]
    table32 = integral_table(TFTable(jnp.asarray(tau, jnp.float32),
                                     jnp.asarray(tau[..., None] * col, jnp.float32), tuple(dom)))
    centre = rng.uniform(0.05, 0.94, (2000, 2)) * r
    lo = (np.floor(centre) + 0.3) / r
    hi = lo + 0.01 / r
    lo32, hi32 = jnp.asarray(lo, jnp.float32), jnp.asarray(hi, jnp.float32)
    exact = tau[np.floor(centre[:, 0]).astype(int), np.floor(centre[:, 1]).astype(int)]
    via_corners = np.asarray(box_integral(table32, lo32, hi32))[:, 0] / (0.01**2)
    via_mean = np.asarray(box_mean(table32, lo32, hi32))[:, 0]
    out["thin_mean_via_corners_rel"] = float(np.max(np.abs(via_corners - exact) / exact))
    out["thin_mean_box_mean_rel"] = float(np.max(np.abs(via_mean - exact) / exact))
    return out


if __name__ == "__main__":
    m = measure()
    print("| quantity (float32 vs float64, 1024^2 table, tau <= 1e3) | max error |")
    print("|---|---|")
    print(f"| naive running sum: box integral / table total | {m['naive_box_rel_total']:.2e} |")
    print(f"| pairwise prefix sums: box integral / table total | "
          f"{m['pairwise_box_rel_total']:.2e} |")
    print(f"| mean over a 0.01-bin box from corner differences (relative) | "
          f"{m['thin_mean_via_corners_rel']:.2e} |")
    print(f"| mean over a 0.01-bin box from `box_mean` (relative) | "
          f"{m['thin_mean_box_mean_rel']:.2e} |")
