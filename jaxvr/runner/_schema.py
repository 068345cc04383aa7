"""The experiment configuration's schema: one frozen dataclass per section, each field with its
default, bounds and allowed values (derived from the modules that own them), and which sections
each kind reads."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from jaxvr import peers
from jaxvr._render import METHODS, SLICINGS
from jaxvr.fitting import SOLVERS
from jaxvr.integrals import LOOKUPS
from jaxvr.preintegrate import FORMULAS
from jaxvr.views import ENCODINGS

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


SECTION_TYPES = {"scene": SceneConfig, "render": RenderConfig,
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


__all__ = ["Config", "ConfigError", "DATA_FIELDS", "DTYPES", "DataConfig", "FitConfig",
           "GradcheckConfig", "KINDS", "KIND_SECTIONS", "OPTIONAL_SECTIONS", "PAPER_VOLUMES",
           "PEERS", "PaperCTSceneConfig", "PaperFig5Config", "PaperFig6Config", "PaperTable1Config",
           "REPLACES", "RenderConfig", "SCENES", "SECTION_TYPES", "SceneConfig", "StabilityConfig",
           "TimeVsErrorConfig"]
