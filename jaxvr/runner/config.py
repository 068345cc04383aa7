"""The typed, frozen experiment configuration and its YAML reader.

A config is a YAML mapping (read with `yaml.safe_load`) checked against the frozen dataclasses
below: every key must be known, every value must have the declared type and range, and each
error names the key path, e.g. `render.n_slices: expected int >= 2, got 0`. `--set key.path=value`
overrides (`apply_overrides`) are applied to the mapping before checking, with the value parsed
as YAML, so `--set render.n_slices=[8,16]` and `--set scene.size=24` both work.

Conventions of the reader:

- a list-valued key also takes a single value (`n_slices: 64` means `[64]`);
- a float key takes integers and numeric strings (`eps: 1e-10` is a *string* to YAML 1.1,
  which `yaml.safe_load` implements, so it is accepted and converted);
- booleans are never taken as numbers;
- the sections of other experiment kinds are errors (`gradcheck: section for kind 'gradcheck',
  but kind is 'render'`), so an override is never silently ignored.
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import json
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from jaxvr import peers
from jaxvr._render import METHODS, SLICINGS, method_formula_conflict
from jaxvr.fit import SOLVERS
from jaxvr.integrals import LOOKUPS
from jaxvr.preintegrate import FORMULAS
from jaxvr.views import ENCODINGS

__all__ = [
    "KINDS",
    "Config",
    "ConfigError",
    "DataConfig",
    "FitConfig",
    "GradcheckConfig",
    "PaperCTSceneConfig",
    "PaperFig5Config",
    "PaperFig6Config",
    "PaperTable1Config",
    "RenderConfig",
    "SceneConfig",
    "StabilityConfig",
    "TimeVsErrorConfig",
    "apply_overrides",
    "config_hash",
    "load_config",
    "parse_config",
    "to_dict",
    "to_yaml",
]

SCENES = ("default", "marschner_lobb", "two_field", "ct_head")
# the peers' names and shorthands ("vtk": both VTK mappers), from jaxvr.peers
PEERS = tuple(sorted({*peers.MODULES, *peers.GROUPS}))
DTYPES = ("float32", "float64")


class ConfigError(ValueError):
    """A config error; `path` is the dotted key path it is about ("" for the whole config)."""

    def __init__(self, path: str, message: str):
        self.path = path
        super().__init__(f"{path}: {message}" if path else message)


def _f(default=dataclasses.MISSING, *, ge=None, gt=None, le=None, choices=None, nonempty=False,
       doc=""):
    """A dataclass field with range metadata for the reader."""
    meta = {"ge": ge, "gt": gt, "le": le, "choices": choices, "nonempty": nonempty, "doc": doc}
    if isinstance(default, (list, dict)):
        raise TypeError("use tuples for defaults")
    return field(default=default, metadata=meta)


# --------------------------------------------------------------------------------------------
# the schema


@dataclass(frozen=True)
class SceneConfig:
    """What is rendered: a named volume, its TF and one camera (see `jaxvr.runner.scenes`)."""

    name: str = _f("default", choices=SCENES,
                   doc="default (Marschner-Lobb density x gradient magnitude, 2-D TF), "
                       "marschner_lobb (1-D TF), two_field (thin-curve 2-D TF), ct_head (2-D TF "
                       "over HU x gradient magnitude; needs invesalius-examples)")
    size: int = _f(32, ge=4, doc="grid points per axis (analytic scenes)")
    downsample: int = _f(4, ge=1, doc="block-mean factor (ct_head)")
    image_size: int = _f(64, ge=2, doc="square image, pixels per side")
    tf_resolution: int = _f(64, ge=2, doc="TF bins per axis (time_vs_error: of the reference "
                                          "TF; the methods use time_vs_error.tf_resolutions)")
    dtype: str = _f("float32", choices=DTYPES)


@dataclass(frozen=True)
class RenderConfig:
    """Kind `render`: every method x formula x lookup x slice count against the reference."""

    methods: tuple[str, ...] = _f(METHODS, choices=METHODS, nonempty=True)
    formulas: tuple[str, ...] = _f(("kraus",), choices=FORMULAS, nonempty=True)
    lookups: tuple[str, ...] = _f(("linear",), choices=LOOKUPS, nonempty=True)
    n_slices: tuple[int, ...] = _f((64,), ge=2, nonempty=True)
    reference_subpixels: int = _f(2, ge=1)
    repeats: int = _f(3, ge=1, doc="timed calls after the first (median reported)")


@dataclass(frozen=True)
class TimeVsErrorConfig:
    """Kind `time_vs_error`: the Pareto sweep against `render_reference`, with peers."""

    scenes: tuple[SceneConfig, ...] = _f(
        (SceneConfig(name="marschner_lobb", tf_resolution=256),
         SceneConfig(name="two_field", tf_resolution=256)), nonempty=True)
    methods: tuple[str, ...] = _f(METHODS, choices=METHODS, nonempty=True)
    formulas: tuple[str, ...] = _f(("kraus", "engel"), choices=FORMULAS, nonempty=True)
    lookups: tuple[str, ...] = _f(("linear",), choices=LOOKUPS, nonempty=True)
    n_slices: tuple[int, ...] = _f((8, 16, 32, 64, 128), ge=2, nonempty=True)
    tf_resolutions: tuple[int, ...] = _f((64,), ge=1, nonempty=True,
                                         doc="TF bins per axis the methods use: divisors of "
                                             "each scene's tf_resolution (box-averaged)")
    reference_subpixels: int = _f(2, ge=1)
    peers: tuple[str, ...] = _f(("plain_jax", "volpack", "vtk"), choices=PEERS,
                                doc="vtk = vtk_fixed_point and vtk_gpu")
    error_levels: tuple[float, ...] = _f((0.03, 0.01, 0.003), gt=0.0, nonempty=True)
    repeats: int = _f(3, ge=1)
    slicings: tuple[str, ...] = _f(("view",), choices=SLICINGS, nonempty=True,
                                   doc="view-aligned slices and/or object-aligned (shear-warp, "
                                       "orthographic cameras)")
    oversample: tuple[int, ...] = _f((1,), ge=1, le=8, nonempty=True,
                                     doc="intermediate-image pixels per voxel (object slicing)")
    empty_tolerances: tuple[float, ...] = _f(
        (0.0,), ge=0.0, le=0.5, nonempty=True,
        doc="render's empty_tolerance (bricks whose TF extinction stays below t / box diagonal "
            "are skipped; each pixel within ~2 t)")
    early_terminations: tuple[float, ...] = _f(
        (0.0,), ge=0.0, le=0.5, nonempty=True,
        doc="render's early_termination (a tile stops once every pixel's opacity is >= 1 - t)")


@dataclass(frozen=True)
class StabilityConfig:
    """Kind `stability`: the numerics of the eps-ratio and the tables under extreme inputs."""

    eps: tuple[float, ...] = _f((0.0, 1e-14, 1e-12, 1e-10, 1e-8, 1e-6, 1e-4, 1e-2), ge=0.0,
                                le=1.0, nonempty=True)
    table_sizes: tuple[int, ...] = _f((64, 128, 256, 512, 1024, 2048), ge=2, nonempty=True)
    decade_lo: int = _f(-6, ge=-30, le=30, doc="tau and d swept over 10^lo .. 10^hi")
    decade_hi: int = _f(6, ge=-30, le=30)
    points_per_decade: int = _f(2, ge=1)
    n_segments: int = _f(256, ge=1, doc="random segments per probe")
    fd_step: float = _f(1e-6, gt=0.0, doc="relative central-difference step")
    seed: int = _f(0, ge=0)


@dataclass(frozen=True)
class GradcheckConfig:
    """Kind `gradcheck`: d(loss(render))/d(TF) against central finite differences."""

    methods: tuple[str, ...] = _f(METHODS, choices=METHODS, nonempty=True)
    formulas: tuple[str, ...] = _f(FORMULAS, choices=FORMULAS, nonempty=True)
    n_slices: int = _f(16, ge=2)
    directions: int = _f(4, ge=1, doc="random directions per case")
    fd_step: float = _f(1e-5, gt=0.0, doc="central-difference step relative to |theta|")
    tolerance: float = _f(1e-5, gt=0.0, doc="pass if the relative error is below this")
    seed: int = _f(0, ge=0)


@dataclass(frozen=True)
class FitConfig:
    """Kind `fit`: targets rendered from a known TF (the scene's Gaussian mixture), then
    `jaxvr.fit` of a grid TF from a flat start, once per solver."""

    solvers: tuple[str, ...] = _f(("lm",), choices=SOLVERS, nonempty=True)
    method: str = _f("frustum", choices=METHODS)
    formula: str = _f("kraus", choices=("kraus", "engel"))
    n_slices: int = _f(32, ge=2)
    n_views: int = _f(4, ge=1, doc="training views on a sphere")
    validation_views: int = _f(2, ge=0, doc="held-out views for PSNR/SSIM")
    tf_resolution: int = _f(16, ge=2, doc="bins per axis of the fitted grid TF")
    initial_tau: float = _f(1.0, gt=0.0, doc="the flat start's extinction")
    loss: str = _f("l2", choices=("l2", "l1", "l2_over", "l1_over"))
    max_steps: int = _f(30, ge=1)
    learning_rate: float = _f(0.05, gt=0.0, doc="adam only")
    cg_steps: int = _f(20, ge=1, doc="least-squares solvers: CG iterations per step")
    laplacian: float = _f(0.0, ge=0.0, doc="weight of the Laplacian smoothness regulariser")
    checkpoint_every: int = _f(5, ge=1)


# the fields a `data` section can fit a TF over (`DataConfig.fields`)
DATA_FIELDS = ("value", "gradient")


@dataclass(frozen=True)
class DataConfig:
    """Kind `fit` on your own data: a volume file, reference images and their cameras file
    (instead of `scene`, whose targets are rendered from a known TF). Relative paths are read
    from the directory `jaxvr` runs in (`jaxvr fit --volume ...` makes them absolute)."""

    volume: str = _f(doc="the volume: a file or a DICOM folder (`jaxvr.io.read_volume`)")
    cameras: str = _f(doc="cameras file of the training images: VTK/ParaView camera JSON or "
                          "a transforms.json (`jaxvr.views.read_cameras`)")
    images: str = _f("", doc="folder the cameras file's image names are relative to (default: "
                             "the cameras file's folder)")
    validation_cameras: str = _f("", doc="cameras file of held-out views (images relative to "
                                         "its own folder); none: no validation")
    fields: tuple[str, ...] = _f(("value",), choices=DATA_FIELDS, nonempty=True,
                                 doc="TF axes: value (the file's scalar), gradient (its "
                                     "gradient magnitude, computed here)")
    encoding: str = _f("srgb", choices=ENCODINGS,
                       doc="PNG colour encoding: srgb (jaxvr's and most PNGs) or linear "
                           "(framebuffer values, as VTK and ParaView screenshots hold them)")
    background: tuple[float, ...] = _f((), ge=0.0, le=1.0,
                                       doc="RGB of the images' background in their encoding; "
                                           "empty: the median colour of the image borders "
                                           "(used for images without alpha)")
    downsample: int = _f(1, ge=1, doc="block-mean factor applied to the volume")
    value_range: tuple[float, ...] = _f((), doc="TF domain of the value axis [lo, hi] in data "
                                                "units; empty: the volume's min and max")
    initial_depth: float = _f(1.0, gt=0.0, doc="the flat start's optical depth along the "
                                                "volume's diagonal")
    initial_tf: str = _f("", doc="start from this TF instead: a jaxvr TF file (`jaxvr.save_tf`) or "
                                 "a ParaView colour-map preset (read with unit_distance)")
    unit_distance: float = _f(0.0, ge=0.0, doc="ParaView/VTK opacity unit distance of the "
                                                "exported TF (world units); 0: the volume's "
                                                "smallest spacing. VTK corrects no 2-D TF for "
                                                "its sample distance: there, give that")


# --- kinds paper_fig5, paper_fig6, paper_table1 (the paper's §5; jaxvr.runner.kinds.paper)

PAPER_VOLUMES = ("ear", "head")


@dataclass(frozen=True)
class PaperCTSceneConfig:
    """The Fig. 5 scene: isolines of constant gradient magnitude on the CT's skin isosurface
    (a 2-D TF over HU x |grad HU|); used by `paper_fig5` and `paper_table1`."""

    smoothing_mm: float = _f(2.0, ge=0.0, doc="Gaussian smoothing of the CT (std. dev., mm)")
    ear_start: tuple[int, ...] = _f((26, 64, 0), ge=0, doc="ear crop: first voxel (x, y, z)")
    ear_size: tuple[int, ...] = _f((64, 93, 64), ge=2, doc="ear crop: voxels (x, y, z); the "
                                                          "paper's ear CT is 64 x 64 x 93")
    ear_view: tuple[float, ...] = _f((1.0, -0.25, -0.1), doc="view direction (x, y, z)")
    ear_width: float = _f(1.05, gt=0.0, doc="image width / largest box extent")
    head_downsample: int = _f(2, ge=1, doc="block-mean factor of the whole head")
    head_view: tuple[float, ...] = _f((1.0, -0.5, -0.2), doc="view direction (x, y, z)")
    head_width: float = _f(0.85, gt=0.0, doc="image width / largest box extent")
    iso_hu: float = _f(-400.0, doc="skin isovalue (HU)")
    band_hu: float = _f(30.0, gt=0.0, doc="width of the opaque value bin (HU)")
    value_bins: int = _f(9, ge=3, doc="value bins (odd; the middle one is the skin)")
    gradient_bins: int = _f(16, ge=2, doc="gradient-magnitude bins")
    gradient_quantiles: tuple[float, ...] = _f((0.01, 0.6), ge=0.0, le=1.0,
                                               doc="gradient domain: quantiles on the skin")
    isoline_quantiles: tuple[float, ...] = _f((0.1, 0.25, 0.4), ge=0.0, le=1.0,
                                              nonempty=True,
                                              doc="isolines: quantiles of the gradient on "
                                                  "the skin")
    skin_tau: float = _f(2.5, ge=0.0, doc="skin extinction (per mm)")
    line_tau: float = _f(15.0, ge=0.0, doc="isoline extinction (per mm)")
    skin_color: tuple[float, ...] = _f((0.95, 0.6, 0.55), ge=0.0, le=1.0)
    line_color: tuple[float, ...] = _f((0.1, 0.25, 1.0), ge=0.0, le=1.0)


@dataclass(frozen=True)
class PaperFig5Config:
    """Kind `paper_fig5`: the three methods on the isoline scene against the reference."""

    volumes: tuple[str, ...] = _f(PAPER_VOLUMES, choices=PAPER_VOLUMES, nonempty=True)
    methods: tuple[str, ...] = _f(METHODS, choices=METHODS, nonempty=True)
    image_size: int = _f(512, ge=4)
    n_slices: int = _f(300, ge=2, doc="the same for every method")
    reference_subpixels: int = _f(1, ge=1)
    reference_step: float = _f(0.5, gt=0.0, doc="reference step, in smallest voxel spacings")
    line_threshold: float = _f(0.05, gt=0.0, doc="isoline pixel: blue - red above this")
    tolerance_px: int = _f(1, ge=0, doc="closedness: distance a method's curve may be off")
    min_curve_pixels: int = _f(20, ge=1, doc="reference curves smaller than this are ignored")
    scene: PaperCTSceneConfig = _f(PaperCTSceneConfig())


@dataclass(frozen=True)
class PaperFig6Config:
    """Kind `paper_fig6`: a stripe texture on the skin isosurface at low image sizes."""

    methods: tuple[str, ...] = _f(METHODS, choices=METHODS, nonempty=True)
    image_sizes: tuple[int, ...] = _f((128, 64), ge=4, nonempty=True)
    n_slices: int = _f(200, ge=2)
    smoothing_mm: float = _f(2.0, ge=0.0)
    downsample: int = _f(2, ge=1)
    iso_hu: float = _f(-400.0)
    band_hu: float = _f(30.0, gt=0.0)
    value_bins: int = _f(9, ge=3)
    texture_direction: tuple[float, ...] = _f((1.0, 0.3, 0.5), doc="stripes are normal to this")
    periods: int = _f(14, ge=1, doc="stripe pairs over the box along texture_direction")
    tau: float = _f(10.0, gt=0.0, doc="extinction of the isosurface (per mm)")
    color_a: tuple[float, ...] = _f((0.8, 0.2, 0.15), ge=0.0, le=1.0)
    color_b: tuple[float, ...] = _f((0.95, 0.9, 0.75), ge=0.0, le=1.0)
    view: tuple[float, ...] = _f((0.5, -1.0, -0.35), doc="view direction (x, y, z)")
    width_factor: float = _f(1.0, gt=0.0)
    reference_subpixels: int = _f(4, ge=1)
    reference_step: float = _f(1.0, gt=0.0, doc="in smallest voxel spacings")
    hf_cutoff: float = _f(1.5, gt=0.0, doc="HF energy above this x the texture frequency")


@dataclass(frozen=True)
class PaperTable1Config:
    """Kind `paper_table1`: time per frame of the three methods, interleaved in one run."""

    volume: str = _f("ear", choices=PAPER_VOLUMES)
    methods: tuple[str, ...] = _f(METHODS, choices=METHODS, nonempty=True)
    image_size: int = _f(512, ge=4)
    n_slices: int = _f(300, ge=2)
    repeats: int = _f(3, ge=1)
    skip_empty: bool = _f(True, doc="jaxvr.render's empty-space skipping")
    scene: PaperCTSceneConfig = _f(PaperCTSceneConfig())


def _check_paper(cfg) -> None:
    """Lengths of the paper kinds' vectors."""
    for section in ("paper_fig5", "paper_fig6", "paper_table1"):
        sec = getattr(cfg, section, None)
        if sec is None or getattr(cfg, "kind", None) != section:
            continue
        sc = getattr(sec, "scene", None)
        checks = [] if sc is None else [
            ("scene.ear_start", sc.ear_start, 3), ("scene.ear_size", sc.ear_size, 3),
            ("scene.ear_view", sc.ear_view, 3), ("scene.head_view", sc.head_view, 3),
            ("scene.gradient_quantiles", sc.gradient_quantiles, 2),
            ("scene.skin_color", sc.skin_color, 3), ("scene.line_color", sc.line_color, 3)]
        if section == "paper_fig6":
            checks += [("texture_direction", sec.texture_direction, 3), ("view", sec.view, 3),
                       ("color_a", sec.color_a, 3), ("color_b", sec.color_b, 3)]
        for key, val, n in checks:
            if len(val) != n:
                raise ConfigError(f"{section}.{key}", f"expected {n} numbers, got {list(val)}")
            if key.endswith(("_view", "direction", "view")) and not any(val):
                raise ConfigError(f"{section}.{key}", f"expected a non-zero direction, got "
                                                      f"{list(val)}")
        if sc is not None:
            if sc.value_bins % 2 != 1:
                raise ConfigError(f"{section}.scene.value_bins",
                                  f"expected an odd int, got {sc.value_bins}")
            if not sc.gradient_quantiles[0] < sc.gradient_quantiles[1]:
                raise ConfigError(f"{section}.scene.gradient_quantiles",
                                  f"expected lo < hi, got {list(sc.gradient_quantiles)}")
        if section == "paper_fig6" and sec.value_bins % 2 != 1:
            raise ConfigError("paper_fig6.value_bins", f"expected an odd int, got "
                                                       f"{sec.value_bins}")


KINDS = ("render", "time_vs_error", "stability", "gradcheck", "fit", "paper_fig5",
         "paper_fig6", "paper_table1")
# which sections each kind reads (besides the common keys)
KIND_SECTIONS = {
    "render": ("scene", "render"),
    "time_vs_error": ("time_vs_error",),
    "stability": ("stability",),
    "gradcheck": ("scene", "gradcheck"),
    "fit": ("scene", "fit"),
    "paper_fig5": ("paper_fig5",),
    "paper_fig6": ("paper_fig6",),
    "paper_table1": ("paper_table1",),
}
# sections a kind reads when given, not filled with defaults; `data` replaces `scene`
OPTIONAL_SECTIONS = {"fit": ("data",)}
REPLACES = {"data": "scene"}
_SECTION_TYPES = {"scene": SceneConfig, "render": RenderConfig,
                  "time_vs_error": TimeVsErrorConfig, "stability": StabilityConfig,
                  "gradcheck": GradcheckConfig, "fit": FitConfig, "data": DataConfig,
                  "paper_fig5": PaperFig5Config, "paper_fig6": PaperFig6Config,
                  "paper_table1": PaperTable1Config}


@dataclass(frozen=True)
class Config:
    """One experiment: its `kind`, a `name` for the run directory, and the kind's sections."""

    kind: str = _f(choices=KINDS)
    name: str = _f("", doc="run directory prefix (default: the kind)")
    description: str = _f("")
    scene: SceneConfig | None = None
    render: RenderConfig | None = None
    time_vs_error: TimeVsErrorConfig | None = None
    stability: StabilityConfig | None = None
    gradcheck: GradcheckConfig | None = None
    fit: FitConfig | None = None
    data: DataConfig | None = None
    paper_fig5: PaperFig5Config | None = None
    paper_fig6: PaperFig6Config | None = None
    paper_table1: PaperTable1Config | None = None

    @property
    def run_name(self) -> str:
        return self.name or self.kind


# --------------------------------------------------------------------------------------------
# the reader


def _describe(tp, meta) -> str:
    """'int >= 2', "one of 'a', 'b'", 'float > 0', ..."""
    if meta.get("choices"):
        return "one of " + ", ".join(repr(c) for c in meta["choices"])
    name = {int: "int", float: "float", str: "string", bool: "bool"}.get(tp, getattr(
        tp, "__name__", str(tp)))
    parts = []
    if meta.get("ge") is not None:
        parts.append(f">= {meta['ge']:g}" if isinstance(meta["ge"], float) else f">= {meta['ge']}")
    if meta.get("gt") is not None:
        parts.append(f"> {meta['gt']:g}" if isinstance(meta["gt"], float) else f"> {meta['gt']}")
    if meta.get("le") is not None:
        parts.append(f"<= {meta['le']:g}" if isinstance(meta["le"], float) else f"<= {meta['le']}")
    return " ".join([name, " and ".join(parts)]) if parts else name


def _scalar(tp, value, path: str, meta):
    want = _describe(tp, meta)
    bad = ConfigError(path, f"expected {want}, got {value!r}")
    if tp is bool:
        if not isinstance(value, bool):
            raise bad
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad
    elif tp is float:
        if isinstance(value, bool):
            raise bad
        if isinstance(value, str):
            try:
                value = float(value)
            except ValueError:
                raise bad from None
        if not isinstance(value, (int, float)) or not math.isfinite(value):
            raise bad
        value = float(value)
    elif tp is str:
        if not isinstance(value, str):
            raise bad
    else:  # pragma: no cover - schema error
        raise TypeError(f"unsupported field type {tp}")
    if meta.get("choices") and value not in meta["choices"]:
        raise bad
    if meta.get("ge") is not None and not value >= meta["ge"]:
        raise bad
    if meta.get("gt") is not None and not value > meta["gt"]:
        raise bad
    if meta.get("le") is not None and not value <= meta["le"]:
        raise bad
    return value


def _value(tp, value, path: str, meta):
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _value(args[0], value, path, meta)
    if origin is tuple:
        (elem,) = [a for a in typing.get_args(tp) if a is not Ellipsis]
        if not isinstance(value, (list, tuple)):  # a single value stands for a list of one
            return (_value(elem, value, path, meta),)
        if meta.get("nonempty") and not value:
            raise ConfigError(path, f"expected a non-empty list of {_describe(elem, meta)}, "
                                    "got []")
        out = tuple(_value(elem, v, f"{path}[{i}]", meta) for i, v in enumerate(value))
        if meta.get("nonempty") and not dataclasses.is_dataclass(elem):  # a sweep's values
            for i, v in enumerate(out):
                if v in out[:i]:
                    raise ConfigError(f"{path}[{i}]", f"expected distinct values, got {v!r} "
                                                      f"twice")
        return out
    if dataclasses.is_dataclass(tp):
        return _dataclass(tp, value, path)
    return _scalar(tp, value, path, meta)


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _dataclass(cls, data, path: str):
    if dataclasses.is_dataclass(data) and isinstance(data, cls):
        return data
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(path, f"expected a mapping ({cls.__name__}), got {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key in data:
        if not isinstance(key, str) or key not in fields:
            close = difflib.get_close_matches(str(key), list(fields), n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ConfigError(_join(path, str(key)),
                              f"unknown key (known: {', '.join(sorted(fields))}){hint}")
    kwargs = {}
    for name, f in fields.items():
        sub = _join(path, name)
        if name in data:
            kwargs[name] = _value(hints[name], data[name], sub, f.metadata)
        elif f.default is dataclasses.MISSING:
            raise ConfigError(sub, "missing required key")
    return cls(**kwargs)


def parse_config(data: Any) -> Config:
    """Check a config mapping (as `yaml.safe_load` gives it) and return the frozen `Config`,
    with the sections of its kind filled with defaults; raises `ConfigError`."""
    if not isinstance(data, dict):
        raise ConfigError("", f"a config must be a mapping, got {data!r}")
    if "kind" not in data:
        raise ConfigError("kind", f"missing required key (one of {', '.join(KINDS)})")
    kind = _scalar(str, data["kind"], "kind", {"choices": KINDS})
    wanted = KIND_SECTIONS[kind]
    optional = OPTIONAL_SECTIONS.get(kind, ())
    for section in _SECTION_TYPES:
        if section in data and section not in wanted + optional:
            owner = [k for k, s in KIND_SECTIONS.items() if section in s] + [
                k for k, s in OPTIONAL_SECTIONS.items() if section in s]
            raise ConfigError(section, f"section for kind {' or '.join(map(repr, owner))}, "
                                       f"but kind is {kind!r}")
    for section, replaced in REPLACES.items():
        if data.get(section) is not None and replaced in data:
            raise ConfigError(replaced, f"a config with a {section!r} section takes no "
                                        f"{replaced!r} section (it replaces it)")
    cfg = _dataclass(Config, data, "")
    skip = {REPLACES[s] for s in optional if getattr(cfg, s) is not None}
    fill = {s: getattr(cfg, s) or _SECTION_TYPES[s]() for s in wanted if s not in skip}
    cfg = dataclasses.replace(cfg, **fill)
    _check_cross(cfg)
    return cfg


def valid_combos(methods, formulas, lookups=("linear",)):
    """(method, formula, lookup) triples the renderer accepts: `post` has no formula (shown as
    "-"), `exact` is segment only."""
    out = []
    for m in methods:
        for lk in lookups:
            if m == "post":  # formulas do not apply: one entry, shown as "-"
                out.append((m, "-", lk))
                continue
            for f in formulas:
                if method_formula_conflict(m, f):
                    continue
                if f == "exact" and lk == "nearest":  # exact reads no table: one lookup
                    continue
                out.append((m, f, lk))
    return list(dict.fromkeys(out))


def _check_cross(cfg: Config) -> None:
    """Checks that involve more than one key."""
    _check_paper(cfg)
    d = cfg.data
    if d is not None:
        if len(d.background) not in (0, 3):
            raise ConfigError("data.background", f"expected 3 numbers in [0, 1] (RGB) or [] "
                                                 f"(the image borders), got {list(d.background)}")
        if len(d.value_range) not in (0, 2) or (
                len(d.value_range) == 2 and not d.value_range[1] > d.value_range[0]):
            raise ConfigError("data.value_range", f"expected [lo, hi] with hi > lo, or [] (the "
                                                  f"volume's range), got {list(d.value_range)}")
        if len(set(d.fields)) != len(d.fields) or d.fields[0] != "value":
            raise ConfigError("data.fields", f"expected value first, each field once (e.g. "
                                             f"[value, gradient]), got {list(d.fields)}")
    for kind in ("render", "gradcheck", "time_vs_error"):
        sec = getattr(cfg, kind) if cfg.kind == kind else None
        if sec is not None and not valid_combos(sec.methods, sec.formulas,
                                                getattr(sec, "lookups", ("linear",))):
            raise ConfigError(f"{kind}.formulas", f"expected a formula that goes with one of "
                                                  f"the methods {list(sec.methods)} ('exact' is "
                                                  f"segment only, with linear lookups), got "
                                                  f"{list(sec.formulas)}")
    if cfg.kind == "stability":
        s = cfg.stability
        if s.decade_hi <= s.decade_lo:
            raise ConfigError("stability.decade_hi", f"expected int > decade_lo "
                                                     f"({s.decade_lo}), got {s.decade_hi}")
    if cfg.kind == "time_vs_error":
        t = cfg.time_vs_error
        for j, sc in enumerate(t.scenes):
            for i, r in enumerate(t.tf_resolutions):
                if sc.tf_resolution % r:
                    raise ConfigError(f"time_vs_error.tf_resolutions[{i}]",
                                      f"expected a divisor of time_vs_error.scenes[{j}]."
                                      f"tf_resolution ({sc.tf_resolution}), got {r}")


def apply_overrides(data: dict, overrides) -> dict:
    """A copy of the config mapping `data` with `key.path=value` overrides applied (the value is
    parsed as YAML). Missing intermediate mappings are created; the result is checked later."""
    import copy

    data = copy.deepcopy(data) if data is not None else {}
    for item in overrides or ():
        if "=" not in item:
            raise ConfigError("", f"--set {item!r}: expected key.path=value")
        key, raw = item.split("=", 1)
        key = key.strip()
        if not key or any(not part for part in key.split(".")):
            raise ConfigError("", f"--set {item!r}: expected key.path=value")
        try:
            value = yaml.safe_load(raw) if raw.strip() else ""
        except yaml.YAMLError as err:
            raise ConfigError(key, f"--set value {raw!r} is not valid YAML ({err})") from None
        parts = key.split(".")
        node = data
        for i, part in enumerate(parts):
            here = ".".join(parts[: i + 1])
            last = i == len(parts) - 1
            if isinstance(node, list):  # scenes.0.size: an index into a list
                if not part.isdigit() or int(part) >= len(node):
                    raise ConfigError(here, f"expected an index below {len(node)} into the "
                                            f"list, got {part!r}")
                part = int(part)
            elif not isinstance(node, dict):
                raise ConfigError(".".join(parts[:i]), f"expected a mapping to set {part!r} "
                                                       f"in, got {node!r}")
            if last:
                node[part] = value
            else:
                if isinstance(node, dict) and node.get(part) is None:
                    node[part] = {}
                node = node[part]
    return data


class _UniqueKeyLoader(yaml.SafeLoader):
    """`yaml.safe_load` that rejects a key given twice in one mapping (YAML itself lets the
    last one win, silently)."""

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key {key!r}", key_node.start_mark)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


def load_config(path, overrides=()) -> Config:
    """Read a YAML config file, apply `--set`-style `overrides`, check it: a `Config`."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError("", f"cannot read config {path}: {err.strerror}") from None
    except UnicodeDecodeError as err:
        raise ConfigError("", f"{path} is not a UTF-8 text file (byte {err.start}: "
                          f"{err.reason})") from None
    try:
        data = yaml.load(text, Loader=_UniqueKeyLoader)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        what = getattr(err, "problem", None) or str(err).splitlines()[0]
        raise ConfigError("", f"{path} is not valid YAML{where}: {what}") from None
    if data is None:
        data = {}
    return parse_config(apply_overrides(data, overrides))


def to_dict(cfg) -> dict:
    """The resolved config as plain data (lists, not tuples; unused sections dropped)."""
    def conv(x):
        if dataclasses.is_dataclass(x):
            return {f.name: conv(getattr(x, f.name)) for f in dataclasses.fields(x)
                    if getattr(x, f.name) is not None}
        if isinstance(x, tuple):
            return [conv(v) for v in x]
        return x
    return conv(cfg)


def to_yaml(cfg: Config) -> str:
    """The resolved config as YAML (reads back with `load_config` to an equal `Config`)."""
    return yaml.dump(to_dict(cfg), Dumper=_Dumper, sort_keys=False, width=100)


class _Dumper(yaml.SafeDumper):
    """Block mappings, lists of scalars on one line."""


def _represent_list(dumper, data):
    flow = all(not isinstance(v, (list, dict)) for v in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)


_Dumper.add_representer(list, _represent_list)


def config_hash(cfg: Config) -> str:
    """A short stable hash of the resolved config (8 hex digits)."""
    blob = json.dumps(to_dict(cfg), sort_keys=True).encode()
    return hashlib.sha256(blob).hexdigest()[:8]


def schema_markdown() -> str:
    """A Markdown reference of every section and key (type, range, default, meaning)."""
    out = []
    for name, cls in [("(top level)", Config), *_SECTION_TYPES.items()]:
        out.append(f"### `{name}`\n\n{(cls.__doc__ or '').strip()}\n")
        out.append("| key | type | default | meaning |\n|---|---|---|---|")
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            if name == "(top level)" and f.name in _SECTION_TYPES:
                continue
            tp = hints[f.name]
            meta = f.metadata
            if typing.get_origin(tp) is tuple:
                (elem,) = [a for a in typing.get_args(tp) if a is not Ellipsis]
                kind = "list of " + (elem.__name__ if dataclasses.is_dataclass(elem)
                                     else _describe(elem, meta))
            else:
                kind = _describe(tp, meta)
            if f.default is dataclasses.MISSING:
                default = "required"
            elif dataclasses.is_dataclass(f.default) or (
                    isinstance(f.default, tuple) and f.default
                    and dataclasses.is_dataclass(f.default[0])):
                default = "see configs/"
            else:
                default = json.dumps(to_dict(f.default) if isinstance(f.default, tuple)
                                     else f.default)
            out.append(f"| `{f.name}` | {kind.replace('|', '/')} | `{default}` | "
                       f"{meta.get('doc', '')} |")
        out.append("")
    return "\n".join(out)
