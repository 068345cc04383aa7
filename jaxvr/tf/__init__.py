"""Transfer-function parameterisations; each produces a piecewise-constant `TFTable`.

Files: `save_tf`/`load_tf` (jaxvr's bit-exact JSON), `export_paraview`/`import_paraview`
(ParaView colour-map and opacity presets, 1-D), `export_vtk_tf2d`/`vtk_tf2d_image` (VTK's 2-D TF
image) and `to_vtk_volume_property`; the tau <-> opacity rule is `color_opacity` /
`opacity_to_tau`. Format and mapping: docs/tf-format.md.
"""

from ._base import AbstractTF, TFTable
from ._files import (
    color_opacity,
    export_paraview,
    export_vtk_tf2d,
    import_paraview,
    opacity_to_tau,
    step_points,
    to_vtk_volume_property,
    vtk_tf2d_image,
)
from ._tf_file import load_tf, save_tf
from .gaussian import GaussianMixture
from .grid import Grid
from .piecewise import PiecewiseLinear
from .surfaceness import Surfaceness

__all__ = [
    "AbstractTF", "TFTable", "GaussianMixture", "Grid", "PiecewiseLinear", "Surfaceness",
    "save_tf", "load_tf", "export_paraview", "import_paraview", "export_vtk_tf2d",
    "vtk_tf2d_image", "to_vtk_volume_property", "color_opacity", "opacity_to_tau",
    "step_points",
]
