"""Transfer functions for other tools: ParaView presets (1-D), VTK's 2-D TF image and
vtkVolumeProperty, and the tau <-> opacity mapping they share (jaxvr's own file: `_tf_file`).

The file format and the tau <-> opacity mapping are specified in docs/tf-format.md. In short:

- `save_tf` / `load_tf`: a JSON document holding a TF's raw arrays, bit-exact (every number is
  written as the shortest decimal that reads back to the same float64, and float32 values are
  exactly representable as float64).
- VTK and ParaView take an *opacity per unit distance*: a scalar opacity `a` is the opacity of a
  slab of thickness `unit_distance` (`vtkVolumeProperty::ScalarOpacityUnitDistance`), while
  jaxvr's `tau` is extinction per unit world length. The one rule, used by every function here:

      a = 1 - exp(-tau * unit_distance)      tau = -ln(1 - a) / unit_distance
      colour c = tau_c / tau (unpremultiplied; 0 where tau = 0), clipped to [0, 1].

  VTK's GPU ray caster corrects a 1-D scalar opacity to its sample distance `h` as
  `1 - (1 - a)^(h / unit_distance)` = `1 - exp(-tau h)` (vtkOpenGLVolumeOpacityTable.cxx; it
  skips table entries <= 1e-4). It does *not* correct a 2-D TF image (vtkVolumeInputHelper.cxx
  passes sample and unit distance 0 to vtkOpenGLVolumeTransferFunction2D, which ignores them):
  a 2-D image's alpha is the opacity of one sample, so its `unit_distance` must be the mapper's
  `SampleDistance`.

VTK is imported only by the functions that build VTK objects or write `.vti` files.
"""

from __future__ import annotations

import math
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from .._files import atomic_write, import_extra, write_json
from ._base import (
    AbstractTF,
    TFTable,
    bin_centres,
    check_domain,
    check_parameterization,
    normalize_shape,
)
from ._tf_file import (
    PRESET_FORMAT,
    VERSION,
    check_field_names,
    is_preset_list,
    preset_entries,
    read_json,
    tf_document,
    tf_from_document,
)
from .grid import Grid

TEXELS_2D = 2048  # default: at least this many texels per axis of a 2-D TF image
STEP = 1.0 / 64  # a 1-D step rises over [edge - STEP * bin, edge + STEP * bin]


# --------------------------------------------------------------------------------------------
# small shared pieces


def check_unit_distance(unit_distance) -> float:
    """`unit_distance` as a finite float > 0, else `ValueError`."""
    try:
        u = float(unit_distance)
    except (TypeError, ValueError):
        raise ValueError(f"unit_distance must be a real number > 0, got {unit_distance!r}") \
            from None
    if not (math.isfinite(u) and u > 0):
        raise ValueError(f"unit_distance must be finite and > 0, got {unit_distance!r}")
    return u


def _table(tf) -> TFTable:
    if isinstance(tf, TFTable):
        return tf
    if isinstance(tf, AbstractTF):
        return tf.table()
    raise ValueError(f"expected a jaxvr TF (AbstractTF) or a TFTable, got {type(tf).__name__}")


def color_opacity(tf, unit_distance) -> tuple[np.ndarray, np.ndarray]:
    """The VTK/ParaView view of a TF's table: colour `c` `(R_1, ..., R_F, 3)` (`tau_c / tau`,
    unpremultiplied, 0 where `tau = 0`, clipped to [0, 1]) and opacity per `unit_distance`
    `a = 1 - exp(-tau * unit_distance)` `(R_1, ..., R_F)`, both float64 numpy.

    `tf` is any jaxvr TF or a `TFTable`; `unit_distance` (world units, > 0) is VTK's
    `ScalarOpacityUnitDistance`.
    """
    u = check_unit_distance(unit_distance)
    table = _table(tf)
    tau = np.asarray(table.tau, np.float64)
    tau_c = np.asarray(table.tau_c, np.float64)
    safe = np.where(tau > 0, tau, 1.0)[..., None]
    col = np.where(tau[..., None] > 0, tau_c / safe, 0.0)
    return np.clip(col, 0.0, 1.0), -np.expm1(-tau * u)


def opacity_to_tau(opacity, unit_distance) -> np.ndarray:
    """Extinction per unit length `tau = -ln(1 - a) / unit_distance` of VTK/ParaView opacities
    `a` `(...)` in [0, 1] (float64 numpy, same shape). `a = 1` is read as `1 - 2**-53` (optical
    depth about 36.7 per unit distance) so that `tau` stays finite."""
    u = check_unit_distance(unit_distance)
    a = np.asarray(opacity, np.float64)
    if not np.all(np.isfinite(a)) or np.any(a < 0) or np.any(a > 1):
        raise ValueError("opacities must lie in [0, 1]")
    return -np.log1p(-np.minimum(a, 1.0 - 2.0**-53)) / u


# --------------------------------------------------------------------------------------------
# jaxvr's own file: save_tf / load_tf


# --------------------------------------------------------------------------------------------
# ParaView presets (1-D)


def _one_d(tf, what: str) -> TFTable:
    table = _table(tf)
    if table.ndim == 2:
        raise ValueError(f"{what} takes 1-D TFs; this TF is 2-D: use export_vtk_tf2d (a 2-D TF "
                         f"image for vtkGPUVolumeRayCastMapper)")
    if table.ndim != 1:
        raise ValueError(f"{what} takes 1-D TFs; this TF is {table.ndim}-D (VTK has no "
                         f"{table.ndim}-D TFs)")
    return table


def step_points(tf, unit_distance) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A 1-D TF's bins as VTK piecewise-function nodes: positions `x` `(2R,)`, opacities per
    `unit_distance` `(2R,)` and colours `(2R, 3)`, two nodes per bin (a step of width
    `2 * STEP` bins across each inner bin edge; the outer nodes are the domain's ends)."""
    table = _one_d(tf, "step_points")
    col, op = color_opacity(table, unit_distance)
    (lo, hi), = table.domain
    r = op.shape[0]
    edges = lo + (hi - lo) * np.arange(r + 1) / r
    delta = (hi - lo) / r * STEP
    x = np.empty(2 * r)
    x[0::2] = edges[:-1] + delta
    x[1::2] = edges[1:] - delta
    x[0], x[-1] = lo, hi
    return x, np.repeat(op, 2), np.repeat(col, 2, axis=0)


def export_paraview(tf, path, *, unit_distance, name: str = "jaxvr", field_names=None) -> Path:
    """Write a 1-D TF (table `tau` `(R,)`, `tau_c` `(R, 3)`) as a ParaView colour-map and
    opacity preset (File > Import Presets, or `vtkSMTransferFunctionPresets`): a JSON list of
    one object with `Name`, `Creator`, `ColorSpace` `"RGB"`, `RGBPoints` `[x, r, g, b, ...]`,
    `Points` `[x, opacity, 0.5, 0.0, ...]` (midpoint 0.5, sharpness 0: linear) and `jaxvr`
    (unit distance, domain and the TF itself, so `load_tf`/`import_paraview` are exact).

    Each bin becomes two nodes (a steep step across every inner edge, `STEP` of a bin on each
    side). Opacity per `unit_distance` (world units, > 0; e.g. the volume's smallest voxel
    spacing): `a = 1 - exp(-tau * unit_distance)`; colour `c = tau_c / tau` (0 where tau = 0).
    In ParaView set the volume representation's "Scalar Opacity Unit Distance" to the same
    `unit_distance` and apply the preset with "Use preset range" (its points are in data units).
    A 2-D TF raises `ValueError` (use `export_vtk_tf2d`). Returns `path`.
    """
    table = _one_d(tf, "export_paraview")
    u = check_unit_distance(unit_distance)
    if not isinstance(name, str) or not name:
        raise ValueError(f"name must be a non-empty string, got {name!r}")
    x, op, col = step_points(table, u)
    try:
        doc = tf_document(tf, field_names=field_names)
    except ValueError:  # a parameterisation save_tf does not know: its table
        doc = tf_document(table, field_names=field_names)
    preset = {
        "Name": name,
        "Creator": "jaxvr",
        "ColorSpace": "RGB",
        "NanColor": [0.0, 0.0, 0.0],
        "RGBPoints": np.column_stack([x, col]).ravel().tolist(),
        "Points": np.column_stack([x, op, np.full_like(x, 0.5), np.zeros_like(x)]).ravel()
        .tolist(),
        "jaxvr": {
            "format": PRESET_FORMAT,
            "version": VERSION,
            "unit_distance": u,
            "domain": [list(table.domain[0])],
            "bins": int(table.shape[0]),
            "field_names": doc["field_names"],
            "mapping": "opacity = 1 - exp(-tau * unit_distance); color = tau_c / tau",
            "tf": doc,
        },
    }
    return write_json(path, [preset])


def _nodes(values, width: int, key: str, path) -> np.ndarray:
    if (not isinstance(values, list) or not values or len(values) % width
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)):
        raise ValueError(f"{path}: {key} must be a non-empty list of numbers, {width} per node")
    nodes = np.asarray(values, np.float64).reshape(-1, width)
    if not np.all(np.isfinite(nodes)):
        raise ValueError(f"{path}: {key} holds non-finite numbers")
    return nodes[np.argsort(nodes[:, 0], kind="stable")]


def _linear(xp, fp, x, step: bool = False) -> np.ndarray:
    """Piecewise-linear (or, with `step`, left-constant) interpolation through nodes `xp` `(N,)`
    (sorted; repeated positions allowed, the last one wins), values `fp` `(N, C)`, at `x` `(M,)`,
    clamped beyond the end nodes."""
    i = np.clip(np.searchsorted(xp, x, side="right") - 1, 0, len(xp) - 1)
    j = np.minimum(i + 1, len(xp) - 1)
    if step:
        return fp[i]
    span = xp[j] - xp[i]
    t = np.where(span > 0, (x - xp[i]) / np.where(span > 0, span, 1.0), 0.0)
    t = np.clip(t, 0.0, 1.0)[:, None]
    return fp[i] + t * (fp[j] - fp[i])


def _vtk_value(nodes, x, kind: str, colour_space: str | None = None) -> np.ndarray:
    purpose = f"{kind} is evaluated as ParaView does"
    data_model = import_extra("vtkmodules.vtkCommonDataModel", purpose=purpose)
    rendering = import_extra("vtkmodules.vtkRenderingCore", purpose=purpose)
    if colour_space is None:
        f = data_model.vtkPiecewiseFunction()
        for x0, y, mid, sharp in nodes:
            f.AddPoint(x0, y, mid, sharp)
        f.ClampingOn()
        return np.asarray([f.GetValue(float(v)) for v in x])[:, None]
    f = rendering.vtkColorTransferFunction()
    getattr(f, {"lab": "SetColorSpaceToLab", "hsv": "SetColorSpaceToHSV",
                "diverging": "SetColorSpaceToDiverging", "lab/ciede2000":
                "SetColorSpaceToLabCIEDE2000"}[colour_space.lower()])()
    for x0, r, g, b in nodes:
        f.AddRGBPoint(x0, r, g, b)
    f.ClampingOn()
    return np.asarray([f.GetColor(float(v)) for v in x])


def import_paraview(path, *, unit_distance, resolution=256, domain=None,
                    parameterization: str = "softplus", opacity=None, name=None,
                    dtype=jnp.float32) -> Grid:
    """A 1-D `Grid` (`raw_tau` `(resolution,)`, `raw_color` `(resolution, 3)`) from a ParaView
    colour-map preset file: `RGBPoints` `[x, r, g, b, ...]` and `Points`
    `[x, opacity, midpoint, sharpness, ...]`, or `RGBPoints` only with a constant `opacity`.

    Each bin takes the preset's value at its centre (clamped beyond the end nodes):
    `tau = -ln(1 - a) / unit_distance` (`a = 1` reads as `1 - 2**-53`), colour interpolated in
    the preset's `ColorSpace` (`RGB` and `Step` here, others through vtk when installed).
    `domain` defaults to the range of the preset's nodes; `opacity` (in [0, 1]), when given,
    replaces `Points`; `name` picks a preset from a file of several (default: the first).
    A preset `export_paraview` wrote, read back at its own resolution, domain and unit
    distance, returns its exact table (from the `jaxvr` data it carries). A bad file raises
    `ValueError` naming `path`.
    """
    u = check_unit_distance(unit_distance)
    res, = normalize_shape(resolution, 1)
    check_parameterization(parameterization)
    doc = read_json(path)
    if not is_preset_list(doc):
        raise ValueError(f"{path}: not a ParaView preset file (a JSON list of objects with "
                         f"RGBPoints)")
    presets = preset_entries(doc, path)
    if name is None:
        preset = presets[0]
    else:
        found = [p for p in presets if p.get("Name") == name]
        if not found:
            raise ValueError(f"{path}: no preset named {name!r}; found "
                             f"{[p.get('Name') for p in presets]}")
        preset = found[0]
    if "RGBPoints" not in preset:
        raise ValueError(f"{path}: the preset has no RGBPoints (an indexed-colour preset cannot "
                         f"be a 1-D TF)")
    rgb = _nodes(preset["RGBPoints"], 4, "RGBPoints", path)
    if opacity is not None:
        try:
            a_const = float(opacity)
        except (TypeError, ValueError):
            raise ValueError(f"opacity must be a number in [0, 1], got {opacity!r}") from None
        if not 0.0 <= a_const <= 1.0:
            raise ValueError(f"opacity must be a number in [0, 1], got {opacity!r}")
        pts = None
    elif "Points" in preset:
        pts = _nodes(preset["Points"], 4, "Points", path)
    else:
        raise ValueError(f"{path}: the preset has no opacity Points; pass opacity= (a constant "
                         f"opacity per unit distance)")
    if np.any(rgb[:, 1:] < 0) or np.any(rgb[:, 1:] > 1):
        raise ValueError(f"{path}: RGBPoints colours must lie in [0, 1]")
    if pts is not None and (np.any(pts[:, 1] < 0) or np.any(pts[:, 1] > 1)):
        raise ValueError(f"{path}: Points opacities must lie in [0, 1]")
    xs = rgb[:, 0] if pts is None else np.concatenate([rgb[:, 0], pts[:, 0]])
    if domain is None:
        domain = [(float(xs.min()), float(xs.max()))]
        if not domain[0][1] > domain[0][0]:
            raise ValueError(f"{path}: the preset's nodes span no range ({domain[0][0]}); pass "
                             f"domain=")
    dom = check_domain(domain, 1)
    exact = _embedded_table(preset, dom, res, u) if opacity is None else None
    if exact is not None:
        col, tau = exact
    else:
        x = bin_centres(dom, (res,))[0]
        if pts is None:
            a = np.full(res, a_const)
        elif np.all(pts[:, 2] == 0.5) and np.all(pts[:, 3] == 0.0):
            a = _linear(pts[:, 0], pts[:, 1:2], x)[:, 0]
        else:
            a = _vtk_value(pts, x, "Points with midpoint != 0.5 or sharpness != 0")[:, 0]
        space = str(preset.get("ColorSpace", "RGB"))
        if space.upper() in ("RGB", "STEP"):
            col = _linear(rgb[:, 0], rgb[:, 1:], x, step=space.upper() == "STEP")
        else:
            col = _vtk_value(rgb, x, f"ColorSpace {space!r}", colour_space=space)
        a = np.clip(a, 0.0, 1.0)
        tau = opacity_to_tau(a, u)
        col = np.clip(col, 0.0, 1.0)
    return Grid.from_table(tau, col, domain=dom, parameterization=parameterization, dtype=dtype)


def _embedded_table(preset, dom, res, u):
    """`(colour (R, 3), tau (R,))` from the jaxvr data of a preset `export_paraview` wrote, when
    it describes the same grid and unit distance and agrees with the preset's Points."""
    block = preset.get("jaxvr")
    if not isinstance(block, dict) or block.get("format") != PRESET_FORMAT:
        return None
    if block.get("unit_distance") != u or block.get("bins") != res:
        return None
    try:
        table = _table(tf_from_document(block.get("tf")))
    except ValueError:
        return None
    if table.ndim != 1 or table.domain != dom or table.shape != (res,):
        return None
    col, op = color_opacity(table, u)
    pts = np.asarray(preset.get("Points", []), np.float64)
    if pts.size != 8 * res or not np.array_equal(pts.reshape(-1, 4)[:, 1], np.repeat(op, 2)):
        return None  # edited since: the Points win
    return col, np.asarray(table.tau, np.float64)


# --------------------------------------------------------------------------------------------
# VTK: the 2-D TF image and vtkVolumeProperty


def _ranges(table, ranges) -> tuple[tuple[float, float], ...]:
    if ranges is None:
        return table.domain
    try:
        rng = tuple((float(a), float(b)) for a, b in ranges)
    except (TypeError, ValueError):
        raise ValueError(f"ranges must be {table.ndim} (min, max) pairs, got {ranges!r}") \
            from None
    if len(rng) != table.ndim or not all(math.isfinite(a) and math.isfinite(b) and b > a
                                         for a, b in rng):
        raise ValueError(f"ranges must be {table.ndim} finite (min, max) pairs with max > min, "
                         f"got {ranges!r}")
    return rng


def vtk_tf2d_image(tf, *, unit_distance, ranges=None, texels: int = TEXELS_2D):
    """The RGBA float32 image `(N_y, N_x, 4)` that `vtkVolumeProperty::SetTransferFunction2D`
    takes for a 2-D TF (table `tau` `(R_0, R_1)`), and the axis ranges it covers.

    VTK's GPU mapper looks the image up at texture coordinates (x, y) in [0, 1]^2 with x the
    sample's scalar (the volume's first array) and y the `Transfer2DYAxisArray`'s value, each
    normalised over *that array's finite data range* (vtkVolumeTexture::LoadVolume: scale and
    bias from `GetFiniteRange`; the image's own origin and spacing are ignored), with linear
    filtering and clamping to the edge texels. So `ranges` `((xmin, xmax), (ymin, ymax))` must
    be the data ranges of those two arrays (default: the TF's domain, right only when the data
    span it). Texel `(j, i)` (row j = y) samples the bin holding its centre
    `xmin + (i + 0.5) / N_x * (xmax - xmin)` (likewise y), clamped to the domain;
    `N = R * ceil(texels / R)` per axis, so every bin gets whole texels when `ranges` is the
    domain. RGB is the unpremultiplied colour `tau_c / tau`, alpha
    `1 - exp(-tau * unit_distance)`: VTK does not correct a 2-D TF's opacity for the sample
    distance, so `unit_distance` must be the mapper's `SampleDistance`.

    Returns `(rgba (N_y, N_x, 4) float32 numpy, ranges)`; rows are VTK's point order (x fastest).
    """
    table = _table(tf)
    if table.ndim != 2:
        raise ValueError(f"vtk_tf2d_image takes 2-D TFs; this TF is {table.ndim}-D"
                         + (" (use export_paraview or to_vtk_volume_property)"
                            if table.ndim == 1 else ""))
    rng = _ranges(table, ranges)
    n_min = int(texels)
    if n_min < 1:
        raise ValueError(f"texels must be >= 1, got {texels!r}")
    col, op = color_opacity(table, unit_distance)
    r = op.shape
    idx = []
    for ax in range(2):
        (lo, hi), (dmin, dmax) = table.domain[ax], rng[ax]
        n = r[ax] * max(1, -(-n_min // r[ax]))
        x = dmin + (np.arange(n) + 0.5) / n * (dmax - dmin)  # texel centres, data units
        idx.append(np.clip(np.floor((x - lo) / (hi - lo) * r[ax]), 0, r[ax] - 1).astype(int))
    i1, i0 = np.meshgrid(idx[1], idx[0], indexing="ij")  # (N_y, N_x)
    rgba = np.concatenate([col[i0, i1], op[i0, i1][..., None]], axis=-1)
    return np.ascontiguousarray(rgba, np.float32), rng


def _vtk_image(rgba, rng):
    from vtkmodules.util import numpy_support
    from vtkmodules.vtkCommonDataModel import vtkImageData

    ny, nx = rgba.shape[:2]
    img = vtkImageData()
    img.SetDimensions(nx, ny, 1)
    # points at the texel centres in data units (for viewing; VTK's lookup ignores them)
    dx = (rng[0][1] - rng[0][0]) / nx
    dy = (rng[1][1] - rng[1][0]) / ny
    img.SetOrigin(rng[0][0] + 0.5 * dx, rng[1][0] + 0.5 * dy, 0.0)
    img.SetSpacing(dx, dy, 1.0)
    arr = numpy_support.numpy_to_vtk(rgba.reshape(-1, 4), deep=True,
                                     array_type=numpy_support.get_vtk_array_type(np.float32))
    arr.SetName("rgba")
    img.GetPointData().SetScalars(arr)
    return img


def export_vtk_tf2d(tf, path, *, unit_distance, ranges=None, texels: int = TEXELS_2D,
                    field_names=None) -> Path:
    """Write a 2-D TF (table `tau` `(R_0, R_1)`) as the VTK XML image (`.vti`) of
    `vtk_tf2d_image`: float32 RGBA point scalars `(N_y, N_x, 4)`, for
    `vtkVolumeProperty::SetTransferFunction2D` with `SetTransferFunctionMode(TF_2D)` and the
    second field as `vtkGPUVolumeRayCastMapper::SetTransfer2DYAxisArray`.

    The axes (x: the volume's scalars, y: the y-axis array) cover `ranges` (default the TF's
    domain; VTK stretches the image over each array's finite data range, so pass those). The
    file's field data holds `jaxvr_ranges` `(2, 2)`, `jaxvr_domain` `(2, 2)`,
    `jaxvr_unit_distance` (which must be the mapper's sample distance: VTK applies no opacity
    correction to 2-D TFs), `jaxvr_bins` `(2,)` and `jaxvr_field_names`. Needs vtk. Returns
    `path`.
    """
    rgba, rng = vtk_tf2d_image(tf, unit_distance=unit_distance, ranges=ranges, texels=texels)
    table = _table(tf)
    names = check_field_names(field_names, 2)
    needs = {"purpose": "export_vtk_tf2d writes .vti files",
             "note": "vtk_tf2d_image gives the image without it"}
    numpy_support = import_extra("vtkmodules.util.numpy_support", **needs)
    core = import_extra("vtkmodules.vtkCommonCore", **needs)
    io_xml = import_extra("vtkmodules.vtkIOXML", **needs)
    img = _vtk_image(rgba, rng)
    fd = img.GetFieldData()
    for key, value in (("jaxvr_ranges", np.asarray(rng, np.float64)),
                       ("jaxvr_domain", np.asarray(table.domain, np.float64)),
                       ("jaxvr_unit_distance", np.asarray([check_unit_distance(unit_distance)])),
                       ("jaxvr_bins", np.asarray(table.shape, np.float64))):
        arr = numpy_support.numpy_to_vtk(value.reshape(value.shape[0], -1), deep=True)
        arr.SetName(key)
        fd.AddArray(arr)
    s = core.vtkStringArray()
    s.SetName("jaxvr_field_names")
    for n in names:
        s.InsertNextValue(n)
    fd.AddArray(s)

    def write(tmp):
        w = io_xml.vtkXMLImageDataWriter()
        w.SetFileName(tmp)
        w.SetInputData(img)
        w.SetDataModeToBinary()
        if not w.Write():
            raise OSError(f"{path}: vtkXMLImageDataWriter failed")

    return atomic_write(path, write)


def to_vtk_volume_property(tf, prop, *, unit_distance, ranges=None, texels: int = TEXELS_2D):
    """Configure a `vtkVolumeProperty` `prop` to show a jaxvr TF (table `tau` `(R,)` or
    `(R_0, R_1)`) and return it.

    1-D: a `vtkPiecewiseFunction` scalar opacity and a `vtkColorTransferFunction` with the
    nodes of `step_points` (those `export_paraview` writes), clamping on, and
    `ScalarOpacityUnitDistance = unit_distance` (VTK turns the opacity per unit distance into
    `1 - exp(-tau h)` per sample of length `h`). 2-D: the `vtk_tf2d_image` over `ranges` (the
    data ranges of the scalars and of the mapper's `Transfer2DYAxisArray`; default the TF's
    domain) and `TransferFunctionMode` TF_2D; there `unit_distance` must equal the mapper's
    `SampleDistance` (no opacity correction for 2-D TFs; set `AutoAdjustSampleDistancesOff`).
    Shading, interpolation and gradient opacity are left as they are. Needs vtk.
    """
    table = _table(tf)
    u = check_unit_distance(unit_distance)
    if table.ndim == 1:
        from vtkmodules.vtkCommonDataModel import vtkPiecewiseFunction
        from vtkmodules.vtkRenderingCore import vtkColorTransferFunction

        x, op, col = step_points(table, u)
        otf, ctf = vtkPiecewiseFunction(), vtkColorTransferFunction()
        for k in range(x.shape[0]):
            otf.AddPoint(float(x[k]), float(op[k]))
            ctf.AddRGBPoint(float(x[k]), *(float(c) for c in col[k]))
        otf.ClampingOn()
        ctf.ClampingOn()
        prop.SetScalarOpacity(otf)
        prop.SetColor(ctf)
        prop.SetTransferFunctionMode(0)  # vtkVolumeProperty::TF_1D
    elif table.ndim == 2:
        rgba, rng = vtk_tf2d_image(table, unit_distance=u, ranges=ranges, texels=texels)
        prop.IndependentComponentsOn()
        prop.SetTransferFunctionMode(1)  # vtkVolumeProperty::TF_2D
        prop.SetTransferFunction2D(_vtk_image(rgba, rng))
    else:
        raise ValueError(f"VTK has 1-D and 2-D TFs only; this TF is {table.ndim}-D")
    prop.SetScalarOpacityUnitDistance(u)
    return prop
