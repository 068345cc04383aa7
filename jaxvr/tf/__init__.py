"""Transfer-function parameterisations; each produces a piecewise-constant `TFTable`."""

from ._base import AbstractTF, TFTable
from .gaussian import GaussianMixture
from .grid import Grid
from .piecewise import PiecewiseLinear
from .surfaceness import Surfaceness

__all__ = ["AbstractTF", "TFTable", "GaussianMixture", "Grid", "PiecewiseLinear", "Surfaceness"]
