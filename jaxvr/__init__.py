"""jaxvr: differentiable pre-integrated direct volume rendering (Kraus 2008) in JAX.

The public API is this flat namespace; see the README for a tour.
"""

from .integrals import (
    IntegralTable,
    box_integral,
    box_mean,
    integral_table,
    prefix_sum,
    summed_area_table,
)
from .preintegrate import (
    FORMULAS,
    colour_from_means,
    exact_segment,
    preintegrate,
    preintegrate_box,
)
from .tf import AbstractTF, GaussianMixture, Grid, PiecewiseLinear, Surfaceness, TFTable

__version__ = "0.1.0"

__all__ = [
    "FORMULAS",
    "AbstractTF",
    "GaussianMixture",
    "Grid",
    "IntegralTable",
    "PiecewiseLinear",
    "Surfaceness",
    "TFTable",
    "box_integral",
    "box_mean",
    "colour_from_means",
    "exact_segment",
    "integral_table",
    "prefix_sum",
    "preintegrate",
    "preintegrate_box",
    "summed_area_table",
]
