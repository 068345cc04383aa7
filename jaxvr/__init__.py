"""jaxvr: differentiable pre-integrated direct volume rendering (Kraus 2008) in JAX.

The public API is this flat namespace; see the README for a tour.
"""

from . import compile_cache, datasets, io, metrics, views
from ._render import METHODS, Integration, Phong, Schedule, render, render_memory
from ._slicing import slice_depths
from .camera import Camera, camera_at, look_at, orbit, stack_cameras

# `jaxvr.fit` is the function; the subpackage `jaxvr.fitting` holds the rest (`SOLVERS`,
# `FIT_SCHEDULE`, the regularisers), the common names re-exported here
from .fitting import FitResult, Laplacian, Sparsity, TotalVariation, fit, to_bounded
from .integrals import (
    IntegralTable,
    box_integral,
    box_mean,
    integral_table,
    point_value,
    prefix_sum,
    summed_area_table,
)
from .preintegrate import (
    FORMULAS,
    color_from_means,
    exact_segment,
    preintegrate,
    preintegrate_box,
)
from .reference import render_reference
from .sharding import device_mesh, render_sharded
from .tf import (
    AbstractTF,
    GaussianMixture,
    Grid,
    PiecewiseLinear,
    Surfaceness,
    TFTable,
    load_tf,
    save_tf,
)
from .volume import Volume

__version__ = "0.1.0"

__all__ = [
    "FORMULAS",
    "METHODS",
    "AbstractTF",
    "Camera",
    "FitResult",
    "Laplacian",
    "Sparsity",
    "TotalVariation",
    "Phong",
    "Integration",
    "Schedule",
    "Volume",
    "camera_at",
    "compile_cache",
    "datasets",
    "metrics",
    "io",
    "load_tf",
    "save_tf",
    "views",
    "look_at",
    "orbit",
    "point_value",
    "render",
    "render_memory",
    "render_reference",
    "render_sharded",
    "device_mesh",
    "slice_depths",
    "stack_cameras",
    "GaussianMixture",
    "Grid",
    "IntegralTable",
    "PiecewiseLinear",
    "Surfaceness",
    "TFTable",
    "box_integral",
    "box_mean",
    "color_from_means",
    "exact_segment",
    "fit",
    "integral_table",
    "prefix_sum",
    "preintegrate",
    "preintegrate_box",
    "summed_area_table",
    "to_bounded",
]
