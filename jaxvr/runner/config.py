"""The typed, frozen experiment configuration (its schema in `_schema`) and its YAML reader.

A config is a YAML mapping (read with `yaml.safe_load`) checked against the frozen dataclasses
of the schema: every key must be known, every value must have the declared type and range, and each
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
from pathlib import Path
from typing import Any

import yaml

from jaxvr._render import method_formula_conflict

from ._schema import (
    DATA_FIELDS,
    DTYPES,
    KIND_SECTIONS,
    KINDS,
    OPTIONAL_SECTIONS,
    PEERS,
    REPLACES,
    SCENES,
    SECTION_TYPES,
    Config,
    ConfigError,
    DataConfig,
    FitConfig,
    GradcheckConfig,
    PaperCTSceneConfig,
    PaperFig5Config,
    PaperFig6Config,
    PaperTable1Config,
    RenderConfig,
    SceneConfig,
    StabilityConfig,
    TimeVsErrorConfig,
)

__all__ = [
    "DATA_FIELDS",
    "DTYPES",
    "KINDS",
    "PEERS",
    "SCENES",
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


# --------------------------------------------------------------------------------------------
# the schema's cross-checks (the schema itself: `_schema`)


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
    for section in SECTION_TYPES:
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
    fill = {s: getattr(cfg, s) or SECTION_TYPES[s]() for s in wanted if s not in skip}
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
    for name, cls in [("(top level)", Config), *SECTION_TYPES.items()]:
        out.append(f"### `{name}`\n\n{(cls.__doc__ or '').strip()}\n")
        out.append("| key | type | default | meaning |\n|---|---|---|---|")
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            if name == "(top level)" and f.name in SECTION_TYPES:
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
