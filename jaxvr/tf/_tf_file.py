"""jaxvr's own TF file: a TF (Grid, GaussianMixture, PiecewiseLinear, Surfaceness or TFTable) as
JSON, read back bit-exactly (docs/tf-format.md)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import _checks
from .._files import write_json
from ._base import (
    AbstractTF,
    TFTable,
    check_domain,
    check_parameterization,
)
from .gaussian import GaussianMixture
from .grid import Grid
from .piecewise import PiecewiseLinear
from .surfaceness import Surfaceness

FORMAT = "jaxvr-tf"


VERSION = 1


PRESET_FORMAT = "jaxvr-paraview-preset"


DTYPES = ("float16", "bfloat16", "float32", "float64")


KINDS = ("Grid", "GaussianMixture", "PiecewiseLinear", "TFTable", "Surfaceness")


# the arrays each kind stores, in the order of its fields
_ARRAYS = {
    "Grid": ("raw_tau", "raw_color"),
    "GaussianMixture": ("means", "raw_scale_tril", "raw_amplitude", "raw_color"),
    "PiecewiseLinear": ("raw_positions", "raw_tau", "raw_color"),
    "TFTable": ("tau", "tau_c"),
    "Surfaceness": ("raw_chi",),
}


def _reject_constant(name):
    raise ValueError(f"non-finite number {name} (JSON has no NaN or Infinity)")


def read_json(path):
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f, parse_constant=_reject_constant)
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: not a JSON file ({err})") from None
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from None


def check_field_names(field_names, ndim: int) -> list[str]:
    if field_names is None:
        return [f"field{f}" for f in range(ndim)]
    names = [field_names] if isinstance(field_names, str) else list(field_names)
    if len(names) != ndim or not all(isinstance(n, str) and n for n in names):
        raise ValueError(f"field_names must be {ndim} non-empty strings (one per TF dimension), "
                         f"got {field_names!r}")
    if len(set(names)) != ndim:
        raise ValueError(f"field_names must be distinct, got {names}")
    return names


def _kind(tf) -> str:
    for kind, cls in (("Grid", Grid), ("GaussianMixture", GaussianMixture),
                      ("PiecewiseLinear", PiecewiseLinear), ("TFTable", TFTable),
                      ("Surfaceness", Surfaceness)):
        if type(tf) is cls:
            return kind
    raise ValueError(f"save_tf supports {', '.join(KINDS)}; got {type(tf).__name__} (save its "
                     f"table instead: save_tf(tf.table(), path))")


def _encode(x, name: str) -> dict:
    if _checks.is_tracer(x):
        raise ValueError(f"{name} is traced (inside jit/grad/vmap): save concrete TFs only")
    arr = np.asarray(x)
    dt = str(arr.dtype)
    if dt not in DTYPES:
        raise ValueError(f"{name} has dtype {dt}; saved TFs hold {', '.join(DTYPES)} arrays")
    # float32/16 values are exact in float64, whose repr (json's) reads back to the same float
    return {"dtype": dt, "shape": list(arr.shape),
            "data": arr.astype(np.float64).ravel().tolist()}


def tf_document(tf, *, field_names=None) -> dict:
    """The JSON-ready document `save_tf` writes for `tf` (a `Grid`, `GaussianMixture`,
    `PiecewiseLinear`, `Surfaceness` or `TFTable`; arrays of shape `(R_1, ..., R_F)` and the
    like, each stored as dtype, shape and the flat C-order data). See docs/tf-format.md."""
    kind = _kind(tf)
    ndim = tf.ndim
    arrays = {name: _encode(getattr(tf, name), name) for name in _ARRAYS[kind]}
    dtypes = {a["dtype"] for a in arrays.values()}
    doc = {
        "format": FORMAT,
        "version": VERSION,
        "kind": kind,
        "ndim": ndim,
        "domain": [list(p) for p in tf.domain],
        "field_names": check_field_names(field_names, ndim),
        "parameterization": getattr(tf, "parameterization", None),
        "dtype": dtypes.pop() if len(dtypes) == 1 else "mixed",
        "arrays": arrays,
    }
    if kind in ("GaussianMixture", "PiecewiseLinear"):
        res = tf.resolution
        doc["resolution"] = [int(r) for r in (res if isinstance(res, tuple) else (res,))]
    if kind == "Surfaceness":
        doc["g0"] = list(tf.g0)
    return doc


def save_tf(tf, path, *, field_names=None) -> Path:
    """Save a TF (`Grid`, `GaussianMixture`, `PiecewiseLinear`, `Surfaceness`, or a `TFTable`
    `tau` `(R_1, ..., R_F)` / `tau_c` `(R_1, ..., R_F, 3)`) to a JSON file that `load_tf` reads
    back bit-exactly (float16/32/64). The write is atomic (a temporary file in the same
    directory, then `os.replace`).

    `field_names`: one name per TF dimension (default `"field0"`, `"field1"`, ...), kept in the
    file for people and other tools. Returns `path`. Format: docs/tf-format.md.
    """
    return write_json(path, tf_document(tf, field_names=field_names))


def _decode(entry, name: str) -> jax.Array:
    if not isinstance(entry, dict) or not {"dtype", "shape", "data"} <= entry.keys():
        raise ValueError(f"array {name!r} must be an object with dtype, shape and data")
    dt, shape, data = entry["dtype"], entry["shape"], entry["data"]
    if dt not in DTYPES:
        raise ValueError(f"array {name!r} has dtype {dt!r}; expected one of {DTYPES}")
    if (not isinstance(shape, list) or not all(isinstance(s, int) and not isinstance(s, bool)
                                               and s >= 0 for s in shape)):
        raise ValueError(f"array {name!r}: shape must be a list of integers >= 0, got {shape!r}")
    if (not isinstance(data, list)
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in data)):
        raise ValueError(f"array {name!r}: data must be a flat list of numbers")
    n = math.prod(shape)
    if len(data) != n:
        raise ValueError(f"array {name!r}: shape {tuple(shape)} needs {n} numbers, got "
                         f"{len(data)}")
    if dt == "float64" and not jax.config.read("jax_enable_x64"):
        raise ValueError(f"array {name!r} is float64: enable jax_enable_x64 to load it "
                         f"without rounding")
    wide = np.asarray(data, np.float64).reshape(shape)
    if not np.all(np.isfinite(wide)):
        raise ValueError(f"array {name!r} holds a number too large for float64")
    narrow = wide.astype(jnp.dtype(dt))
    if not np.array_equal(narrow.astype(np.float64), wide):
        raise ValueError(f"array {name!r}: a number is not exactly a {dt} value")
    return jnp.asarray(narrow)


def _replace(template, names, arrays):
    for name in names:
        want = getattr(template, name).shape
        if arrays[name].shape != want:
            raise ValueError(f"array {name!r} has shape {arrays[name].shape}, expected {want}")
    return eqx.tree_at(lambda m: tuple(getattr(m, n) for n in names), template,
                       tuple(arrays[n] for n in names))


def is_preset_list(doc) -> bool:
    return isinstance(doc, list) or (isinstance(doc, dict) and "RGBPoints" in doc)


def preset_entries(doc, path) -> list[dict]:
    presets = doc if isinstance(doc, list) else [doc]
    if not presets or not all(isinstance(p, dict) for p in presets):
        raise ValueError(f"{path}: a ParaView preset file is a JSON list of objects")
    return presets


def tf_from_document(doc) -> AbstractTF | TFTable | Surfaceness:
    """The TF a `tf_document` dict describes (inverse of `tf_document`; arrays `(R_1, ..., R_F)`
    and the like come back bit-exactly). Raises `ValueError` saying what is wrong."""
    if not isinstance(doc, dict):
        raise ValueError(f"expected a JSON object, got {type(doc).__name__}")
    if doc.get("format") != FORMAT:
        raise ValueError(f"not a jaxvr TF file (format {doc.get('format')!r}, expected "
                         f"{FORMAT!r})")
    version = doc.get("version")
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise ValueError(f"version must be an integer >= 1, got {version!r}")
    if version > VERSION:
        raise ValueError(f"version {version} is newer than this jaxvr reads ({VERSION})")
    kind = doc.get("kind")
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    domain = check_domain(doc.get("domain"))
    if doc.get("ndim", len(domain)) != len(domain):
        raise ValueError(f"ndim {doc.get('ndim')!r} does not match the domain's {len(domain)} "
                         f"pairs")
    check_field_names(doc.get("field_names"), len(domain))
    arrays = doc.get("arrays")
    if not isinstance(arrays, dict):
        raise ValueError("arrays must be an object")
    missing = [n for n in _ARRAYS[kind] if n not in arrays]
    if missing:
        raise ValueError(f"a {kind} needs arrays {list(_ARRAYS[kind])}; missing {missing}")
    arr = {n: _decode(arrays[n], n) for n in _ARRAYS[kind]}
    names = _ARRAYS[kind]
    p = doc.get("parameterization")
    if kind != "TFTable":
        check_parameterization(p)
    if kind == "TFTable":
        return TFTable(arr["tau"], arr["tau_c"], domain)
    if kind == "Grid":
        return Grid(arr["raw_tau"], arr["raw_color"], domain, parameterization=p)
    if kind == "Surfaceness":
        chi = arr["raw_chi"]
        if chi.ndim != 2:
            raise ValueError(f"array 'raw_chi' must have shape (F, R), got {chi.shape}")
        template = Surfaceness(jnp.zeros(chi.shape, chi.dtype), domain=domain,
                               g0=doc.get("g0", 1.0), parameterization=p)
        return _replace(template, names, arr)
    res = doc.get("resolution")
    if (not isinstance(res, list) or len(res) != len(domain)
            or not all(isinstance(r, int) and r >= 1 for r in res)):
        raise ValueError(f"resolution must be {len(domain)} integers >= 1, got {res!r}")
    dt = arr[names[0]].dtype
    if kind == "GaussianMixture":
        means = arr["means"]
        if means.ndim != 2 or means.shape[1] != len(domain):
            raise ValueError(f"array 'means' must have shape (K, {len(domain)}), got "
                             f"{means.shape}")
        k, f = means.shape
        template = GaussianMixture(np.zeros((k, f)), np.ones((k, f)), np.ones(k),
                                   np.full((k, 3), 0.5), domain=domain, resolution=tuple(res),
                                   parameterization=p, dtype=dt)
        return _replace(template, names, arr)
    # PiecewiseLinear
    k = arr["raw_tau"].shape[0] if arr["raw_tau"].ndim == 1 else -1
    if k < 2:
        raise ValueError(f"array 'raw_tau' must have shape (K,) with K >= 2, got "
                         f"{arr['raw_tau'].shape}")
    (lo, hi), = domain
    template = PiecewiseLinear(np.linspace(lo, hi, k + 2)[1:-1], np.zeros(k),
                               np.full((k, 3), 0.5), domain=domain, resolution=res[0],
                               parameterization=p, dtype=dt)
    return _replace(template, names, arr)


def load_tf(path) -> AbstractTF | TFTable | Surfaceness:
    """Read a TF that `save_tf` wrote (its arrays, e.g. `(R_1, ..., R_F)`, bit-exactly), or the
    TF embedded in a ParaView preset that `export_paraview` wrote. A float64 TF needs
    `jax_enable_x64`. A bad file raises `ValueError` naming `path` and what is wrong."""
    doc = read_json(path)
    if is_preset_list(doc):
        presets = [p for p in preset_entries(doc, path) if isinstance(p.get("jaxvr"), dict)]
        if not presets:
            raise ValueError(f"{path}: a ParaView preset without jaxvr's data (read it with "
                             f"import_paraview)")
        doc = presets[0]["jaxvr"].get("tf")
    try:
        return tf_from_document(doc)
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from None


__all__ = ["DTYPES", "FORMAT", "KINDS", "PRESET_FORMAT", "VERSION", "check_field_names",
           "is_preset_list", "load_tf", "preset_entries", "read_json", "save_tf", "tf_document",
           "tf_from_document"]
