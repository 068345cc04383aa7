"""Fitting transfer functions to target images: losses, regularisers, the solver table and
the `fit` loop (DESIGN §3, last stage: image vs target -> loss -> optimistix / jaxopt -> TF)."""

from ._cgls import CGLS
from ._checkpoint import load_checkpoint, save_checkpoint
from ._fit import FIT_SCHEDULE, STATUSES, FitResult, fit, to_bounded
from ._metrics import image_metrics, tf_error
from ._objective import (
    LOSSES,
    REGULARIZERS,
    AbstractRegularizer,
    Laplacian,
    Objective,
    Sparsity,
    TotalVariation,
)
from ._solvers import SOLVERS

__all__ = [
    "FIT_SCHEDULE",
    "LOSSES",
    "REGULARIZERS",
    "SOLVERS",
    "STATUSES",
    "AbstractRegularizer",
    "CGLS",
    "FitResult",
    "Laplacian",
    "Objective",
    "Sparsity",
    "TotalVariation",
    "fit",
    "image_metrics",
    "load_checkpoint",
    "save_checkpoint",
    "tf_error",
    "to_bounded",
]
