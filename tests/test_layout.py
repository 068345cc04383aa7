"""The house rules of the code base, checked on its source (docs/architecture.md): no underscore
name crosses a module, no import cycle inside `jaxvr`, each module states its concern at its top,
and the renderer core stays split by concern."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "jaxvr"
SOURCES = [p for d in ("jaxvr", "experiments", "examples")
           for p in sorted((ROOT / d).rglob("*.py"))]


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def is_module(name: str) -> bool:
    """Whether dotted `name` is a module or package of this checkout."""
    p = ROOT.joinpath(*name.split("."))
    return p.with_suffix(".py").exists() or (p / "__init__.py").exists()


def resolve(path: Path, node: ast.ImportFrom) -> str:
    """The absolute module a `from ... import` in `path` reads from."""
    if node.level == 0:
        return node.module or ""
    base = module_name(path).split(".")
    if path.name != "__init__.py":
        base = base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def is_main_block(node) -> bool:
    return isinstance(node, ast.If) and isinstance(node.test, ast.Compare) \
        and isinstance(node.test.left, ast.Name) and node.test.left.id == "__name__"


def imports(path: Path):
    """`(line, importing module, imported module or None, name or None)` of every import in
    `path`, at any depth (imports inside functions count; a `__main__` block's do not)."""
    tree = ast.parse(path.read_text())
    script = {id(n) for top in tree.body if is_main_block(top) for n in ast.walk(top)}
    for node in ast.walk(tree):
        if id(node) in script:  # a module's `if __name__ == "__main__":` demo is a script
            continue
        if isinstance(node, ast.Import):
            for a in node.names:
                yield node.lineno, a.name, None
        elif isinstance(node, ast.ImportFrom):
            mod = resolve(path, node)
            for a in node.names:
                yield node.lineno, mod, a.name


def crossings(path: Path) -> list[str]:
    """Underscore names that `path` takes from another module: `from m import _x` (a private
    function, class or constant; a private *module* may be imported by its own package), a
    private module of `jaxvr` imported from outside `jaxvr`, and `m._x` on an imported module."""
    out, modules = [], {}
    inside = path.is_relative_to(PACKAGE)
    for line, mod, name in imports(path):
        target = mod if name is None else f"{mod}.{name}"
        if name is not None and is_module(target):
            modules[name] = target
            leaf = name
        elif name is None:
            modules[mod.split(".")[0]] = mod.split(".")[0]
            leaf = mod.split(".")[-1]
        else:
            if name.startswith("_"):
                out.append(f"{path.relative_to(ROOT)}:{line}: from {mod} import {name}")
            continue
        private = [p for p in target.split(".") if p.startswith("_") and p != "__init__"]
        if private and not inside and target.startswith("jaxvr"):
            out.append(f"{path.relative_to(ROOT)}:{line}: imports jaxvr's private {target}")
        del leaf
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) \
                and node.value.id in modules and node.attr.startswith("_") \
                and not node.attr.startswith("__"):
            out.append(f"{path.relative_to(ROOT)}:{node.lineno}: {node.value.id}.{node.attr}")
    return out


def test_no_underscore_name_crosses_a_module():
    found = [c for p in SOURCES for c in crossings(p)]
    assert not found, "\n".join(found)


def test_the_crossing_check_sees_each_kind(tmp_path):
    # the check itself: each kind of crossing in a throwaway module inside the tree is caught
    probe = PACKAGE / "runner" / "_layout_probe.py"
    probe.write_text("from ..integrals import _per_field\nfrom .. import integrals\n"
                     "x = integrals._has_constant_color\nfrom ..integrals import box_mean\n")
    try:
        found = crossings(probe)
    finally:
        probe.unlink()
    assert len(found) == 2 and "_per_field" in found[0] and "_has_constant_color" in found[1]
    outside = ROOT / "experiments" / "_layout_probe.py"
    outside.write_text("from jaxvr import _tiling\nimport jaxvr._render\n")
    try:
        found = crossings(outside)
    finally:
        outside.unlink()
    assert len(found) == 2, found


def import_graph() -> dict[str, set[str]]:
    graph = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        me = module_name(path)
        deps = graph.setdefault(me, set())
        for _, mod, name in imports(path):
            if not mod.startswith("jaxvr"):
                continue
            target = f"{mod}.{name}" if name is not None and is_module(f"{mod}.{name}") else mod
            if target != me:
                deps.add(target)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in list(graph):
        if v not in index:
            visit(v)
    return out


def test_jaxvr_has_no_import_cycle():
    # the package's __init__ files re-export their modules' names: their own imports of those
    # modules are the arrows down, and a module importing its package's __init__ for a name
    # would be the arrow back up
    assert cycles(import_graph()) == []


def test_the_cycle_check_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


@pytest.mark.parametrize("path", sorted(PACKAGE.rglob("*.py")),
                         ids=lambda p: str(p.relative_to(ROOT)))
def test_each_module_states_its_concern_and_stays_small(path):
    tree = ast.parse(path.read_text())
    doc = ast.get_docstring(tree)
    assert doc, f"{path.relative_to(ROOT)} has no module docstring"
    n = len(path.read_text().splitlines())
    limit = 500 if path.name == "_render.py" else 600
    if path.relative_to(ROOT).as_posix() in OVER_LIMIT:
        assert n <= OVER_LIMIT[path.relative_to(ROOT).as_posix()], "grew further"
        return
    assert n <= limit, f"{path.relative_to(ROOT)}: {n} lines (at most {limit})"


# modules allowed over 600 lines, with the length they may not grow past: none today
OVER_LIMIT: dict[str, int] = {}


# docs/architecture.md's layers: a module imports from its own layer or below, never above
LAYERS = {
    1: ("jaxvr._checks", "jaxvr._numerics", "jaxvr._files", "jaxvr.compile_cache"),
    2: ("jaxvr.tf", "jaxvr.volume", "jaxvr.camera"),
    3: ("jaxvr.integrals", "jaxvr.preintegrate", "jaxvr._ray_splitting"),
    4: ("jaxvr._slicing", "jaxvr._skipping", "jaxvr._classify", "jaxvr._march", "jaxvr._tiling",
        "jaxvr._memory", "jaxvr.shearwarp"),
    5: ("jaxvr._render", "jaxvr.reference", "jaxvr.sharding", "jaxvr.internals"),
    6: ("jaxvr.fitting", "jaxvr.io", "jaxvr._volume_files", "jaxvr.views", "jaxvr._view_images",
        "jaxvr._camera_files", "jaxvr.datasets", "jaxvr.metrics", "jaxvr.peers"),
    7: ("jaxvr.runner", "jaxvr.cli", "jaxvr"),
}


def layer(module: str) -> int:
    best = None
    for n, prefixes in LAYERS.items():
        for p in prefixes:
            if (module == p or module.startswith(p + ".")) and (best is None
                                                                or len(p) > len(best[1])):
                best = (n, p)
    assert best is not None, f"{module} is in no layer of docs/architecture.md"
    return best[0]


def test_no_arrow_from_a_lower_layer_to_a_higher_one():
    up = [f"{m} (layer {layer(m)}) imports {d} (layer {layer(d)})"
          for m, deps in import_graph().items() for d in deps if layer(d) > layer(m)]
    assert not up, "\n".join(up)
