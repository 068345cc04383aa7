"""API hygiene over the whole public namespace: docstrings with shapes, keyword-only options."""

import importlib
import inspect
import re
from pathlib import Path

import jaxvr

SHAPE = re.compile(r"\([^()]*(,|\.\.\.)[^()]*\)")  # "(H, W, 4)", "(3,)", "(..., F)"
# constants and abstract bases, which take no arrays
NO_ARRAYS = {"jaxvr.FORMULAS", "jaxvr.METHODS"}


MODULES = (jaxvr, jaxvr.datasets, jaxvr.io)


def public_objects():
    for mod in MODULES:
        names = getattr(mod, "__all__", None) or [n for n in vars(mod) if not n.startswith("_")]
        for name in names:
            obj = getattr(mod, name)
            if inspect.ismodule(obj) or (mod is not jaxvr and getattr(obj, "__module__", None)
                                         != mod.__name__):
                continue
            yield f"{mod.__name__}.{name}", obj


def public_callables():
    for name, obj in public_objects():
        if inspect.isclass(obj):
            yield name, obj
            for attr, member in vars(obj).items():
                if attr.startswith("_"):
                    continue
                fn = member.__func__ if isinstance(member, (classmethod, staticmethod)) else member
                if inspect.isfunction(fn):
                    yield f"{name}.{attr}", fn
        elif callable(obj):
            yield name, obj


def test_every_public_name_has_a_docstring():
    missing = [n for n, o in public_callables() if not (inspect.getdoc(o) or "").strip()]
    assert not missing, f"no docstring: {missing}"


def test_public_docstrings_state_shapes():
    missing = []
    for name, obj in public_objects():
        if name in NO_ARRAYS or not callable(obj):
            continue
        if not SHAPE.search(inspect.getdoc(obj) or ""):
            missing.append(name)
    assert not missing, f"docstring names no shape: {missing}"


def test_optional_arguments_are_keyword_only():
    offenders = []
    for name, obj in public_callables():
        fn = obj.__init__ if inspect.isclass(obj) else obj
        try:
            sig = inspect.signature(fn)
        except (TypeError, ValueError):
            continue
        for p in sig.parameters.values():
            if p.default is not inspect.Parameter.empty and p.kind in (
                inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.POSITIONAL_ONLY
            ):
                offenders.append(f"{name}({p.name})")
    assert not offenders, f"optional arguments that are not keyword-only: {offenders}"


# --------------------------------------------------------------------------------------------
# the README's table of where each of the paper's equations lives

README = Path(__file__).resolve().parents[1] / "README.md"
EQ_RUN = re.compile(r"Eq\.\s*(\d+(?:-\d+)?(?:\s*(?:/|,|and)\s*(?:Eq\.\s*)?\d+(?:-\d+)?)*)")


def _equations(text: str) -> set[int]:
    """Every equation number `text` names: 'Eq. 3-4/11' -> {3, 4, 11}, 'Eq. 4 and 6' -> {4, 6}."""
    found = set()
    for run in EQ_RUN.findall(text):
        for part in re.findall(r"\d+(?:-\d+)?", run):
            lo, _, hi = part.partition("-")
            found.update(range(int(lo), int(hi or lo) + 1))
    return found


def _equation_rows():
    """`(paper column, [dotted places])` per row of the README's equation table."""
    text = README.read_text(encoding="utf-8")
    table = text.split("## Where each equation lives", 1)[1].split("\n## ", 1)[0]
    rows = []
    for line in table.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 3 or cells[0] in ("paper", "") or set(cells[0]) <= {"-"}:
            continue
        places, module = [], None
        for name in re.findall(r"`([A-Za-z_][\w.]*)`", cells[2]):
            if "." in name:
                module = name.split(".")[0] if name.count(".") == 1 else name.rsplit(".", 2)[0]
                places.append(name)
            elif module is not None:  # a bare name after `module.x` lives in that module
                places.append(f"{module}.{name}")
        rows.append((cells[0], places))
    return rows


def _resolve(dotted: str):
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module("jaxvr." + ".".join(parts[:cut]))
        except ImportError:
            continue
        for attr in parts[cut:]:
            obj = getattr(obj, attr)
        return obj
    raise ImportError(dotted)


def test_readme_equation_table_names_places_that_name_their_equations():
    rows = _equation_rows()
    assert len(rows) >= 9, rows
    listed = set()
    for paper, places in rows:
        assert places, f"row {paper!r} names no place"
        source = "\n".join(inspect.getsource(_resolve(p)) for p in places)
        wanted = _equations(paper)
        listed |= wanted
        if wanted:
            missing = wanted - _equations(source)
            assert not missing, f"{places} never name Eq. {sorted(missing)} (README row {paper!r})"
        else:  # "Fig. 1", "§4.1", "§4.2-4.3", "(Lacroute & Levoy 1994)"
            token = re.match(r"\(?(Fig\. \d+|§\d+\.\d+|\w+)", paper).group(1)
            assert token in source, f"{places} never name {token!r} (README row {paper!r})"
    # the paper numbers its equations 1-14: each has a row
    assert listed == set(range(1, 15)), sorted(set(range(1, 15)) - listed)
