"""The package's imports run one way, down the layers of docs/architecture.md, and close no circle.

Every import counts: at the top of a module, inside a function, under ``TYPE_CHECKING``. The layers form
two columns over the core, the models and the data, which meet in the applications; a layer may import
its own modules and those of the layers it stands on, nothing else. Every installed module is walked:
the package's folder and the folders installed inside it from elsewhere in the repository (the zoo).
"""

from __future__ import annotations

import ast
import importlib.util
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "occworlds"

# name -> (its modules, the layers it stands on). A module belongs to the longest entry that prefixes it
# (``hub.zoo`` before ``hub``). The package's __init__ is the facade above them all; nothing imports it.
LAYERS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "core": (
        (
            "_utils",
            "_io",
            "_version",
            "errors",
            "registry",
            "config",
            "contract",
            "ego",
            "precision",
            "layers",
            "rollout_cache",
            "cards",
            "hub.format",
            "hub.download",
        ),
        (),
    ),
    "catalogue": (("hub.zoo", "model_zoo", "recipes"), ("core",)),
    "hub": (("hub.names", "hub.card", "hub.mixin", "hub", "component"), ("core", "catalogue")),
    "parts": (("quantizers", "tokenizers", "mixers", "forecasters"), ("core", "catalogue", "hub")),
    "models": (("models", "convert"), ("core", "catalogue", "hub", "parts")),
    "data": (("data", "metrics", "viz"), ("core",)),
    "applications": (
        ("evaluation", "forecast", "demo", "train", "testing", "cli", "__main__"),
        ("core", "catalogue", "hub", "parts", "models", "data"),
    ),
}
FACADE = "occworlds"


def module_names() -> dict[str, Path]:
    """Dotted name -> file of every installed module of the package, mapped folders included."""
    roots = {"occworlds": PACKAGE}
    for mapped in ("occworlds.model_zoo", "occworlds.recipes"):
        spec = importlib.util.find_spec(mapped)
        if spec is not None and spec.submodule_search_locations:
            roots[mapped] = Path(next(iter(spec.submodule_search_locations)))
    names = {}
    for package, root in roots.items():
        for path in root.rglob("*.py"):
            parts = [*package.split("."), *path.relative_to(root).with_suffix("").parts]
            if parts[-1] == "__init__":
                parts.pop()
            names[".".join(parts)] = path
    return names


def import_edges() -> set[tuple[str, str]]:
    """(importer, imported) for every import of one package module by another."""
    modules = module_names()

    def known(name: str) -> str | None:  # the module an import binds: a.b.C -> a.b
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    edges = set()
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*anchor, *([node.module] if node.module else [])])
                # `from pkg import sub` imports the submodule; `from pkg import name` the package
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
            else:
                continue
            for target in filter(None, map(known, targets)):
                if target != name:
                    edges.add((name, target))
    return edges


def layer_of(module: str) -> str:
    if module == FACADE:
        return FACADE
    inner = module.removeprefix("occworlds.")
    best = None
    for layer, (members, _) in LAYERS.items():
        for member in members:
            if (inner == member or inner.startswith(member + ".")) and (best is None or len(member) > len(best[1])):
                best = (layer, member)
    if best is None:
        raise AssertionError(
            f"{module} is in no layer: add it to tests/test_layers.py's LAYERS and docs/architecture.md."
        )
    return best[0]


def may_import(a: str, b: str) -> bool:
    """Whether layer `a` may import layer `b`: itself, or a layer it stands on, directly or below that."""
    if a in (b, FACADE):
        return True
    if b == FACADE:
        return False
    below, todo = set(), list(LAYERS[a][1])
    while todo:
        layer = todo.pop()
        if layer not in below:
            below.add(layer)
            todo += LAYERS[layer][1]
    return b in below


def test_every_module_has_a_layer():
    names = module_names()
    assert "occworlds.model_zoo" in names and "occworlds.hub.zoo" in names  # the walk sees the mapped folders
    for module in names:
        layer_of(module)


def test_no_import_runs_up_or_across():
    wrong = [
        f"{a} ({layer_of(a)}) imports {b} ({layer_of(b)})"
        for a, b in sorted(import_edges())
        if not may_import(layer_of(a), layer_of(b))
    ]
    assert not wrong, "Imports that run upward or across the columns:\n" + "\n".join(wrong)


def test_the_columns_stand_apart():
    """The data stack reads no model and the model stack no dataset: they meet only in the applications."""
    assert not may_import("data", "models") and not may_import("models", "data")


def circles(edges: set[tuple[str, str]]) -> list[list[str]]:
    """The strongly connected components of more than one node (Tarjan's algorithm)."""
    graph: dict[str, set[str]] = {}
    for a, b in edges:
        graph.setdefault(a, set()).add(b)
    found, index, low, stack, on_stack = [], {}, {}, [], set()

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = [v]
            while (w := stack.pop()) != v:
                component.append(w)
            on_stack.difference_update(component)
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_no_import_circle_between_modules():
    found = circles(import_edges())
    assert not found, "Modules that import each other in a circle:\n" + "\n".join(" <-> ".join(c) for c in found)


def test_no_import_circle_between_packages():
    """occworlds.viz and occworlds.forecast, say, must not import each other, whichever modules do it."""
    unit = {m: ".".join(m.split(".")[:2]) for m in module_names()}
    edges = {(unit[a], unit[b]) for a, b in import_edges() if unit[a] != unit[b]}
    found = circles(edges)
    assert not found, "Packages that import each other in a circle:\n" + "\n".join(" <-> ".join(c) for c in found)


@pytest.mark.parametrize("source", ["from ..models import build_model", "import occworlds.models"])
def test_the_walk_sees_imports_inside_functions(tmp_path, monkeypatch, source):
    """The check cannot pass by hiding an import in a function: a planted one is found."""
    core = tmp_path / "occworlds"
    (core / "models").mkdir(parents=True)
    (core / "__init__.py").write_text("")
    (core / "models" / "__init__.py").write_text("")
    (core / "config.py").write_text(f"def build():\n    {source.replace('..', '.')}\n")
    monkeypatch.setattr(sys.modules[__name__], "PACKAGE", core)
    assert ("occworlds.config", "occworlds.models") in import_edges()
