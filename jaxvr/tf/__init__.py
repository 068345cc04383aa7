"""Transfer-function parameterisations; each produces a piecewise-constant `TFTable`.

Files: `save_tf`/`load_tf` (jaxvr's bit-exact JSON), `export_paraview`/`import_paraview`
(ParaView colour-map and opacity presets, 1-D), `export_vtk_tf2d`/`vtk_tf2d_image` (VTK's 2-D TF
image) and `to_vtk_volume_property`; the tau <-> opacity rule is `colour_opacity` /
`opacity_to_tau`. Format and mapping: docs/tf-format.md.
"""

from ._base import AbstractTF, TFTable
from ._files import (
    colour_opacity,
    export_paraview,
    export_vtk_tf2d,
    import_paraview,
    load_tf,
    opacity_to_tau,
    save_tf,
    step_points,
    to_vtk_volume_property,
    vtk_tf2d_image,
)
from .gaussian import GaussianMixture
from .grid import Grid
from .piecewise import PiecewiseLinear
from .surfaceness import Surfaceness

__all__ = [
    "AbstractTF", "TFTable", "GaussianMixture", "Grid", "PiecewiseLinear", "Surfaceness",
    "save_tf", "load_tf", "export_paraview", "import_paraview", "export_vtk_tf2d",
    "vtk_tf2d_image", "to_vtk_volume_property", "colour_opacity", "opacity_to_tau",
    "step_points",
]
