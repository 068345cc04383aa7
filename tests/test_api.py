"""API hygiene over the whole public namespace: docstrings with shapes, keyword-only options."""

import inspect
import re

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
