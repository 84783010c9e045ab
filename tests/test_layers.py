"""The package's imports run one way, down the layers of docs/architecture.md, and close no circle.

Every import counts: at the top of a module, inside a function, under ``TYPE_CHECKING``. A lower layer
that needs a higher one's function (the core building a model from its config, the hub resolving zoo
names) asks the registry for a service (``occworlds.registry.service``) instead of importing it.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "occworlds"

# Bottom to top; a module may import its own layer or those below it. The package's __init__ is the
# facade above them all, and nothing inside imports it.
LAYERS: dict[str, tuple[str, ...]] = {
    "core": (
        "_utils",
        "_io",
        "_version",
        "registry",
        "config",
        "contract",
        "ego",
        "precision",
        "layers",
        "cards",
        "hub",
        "component",
    ),
    "parts": ("quantizers", "tokenizers", "mixers", "forecasters"),
    "models": ("models",),
    "storage": ("zoo", "convert"),
    "applications": ("data", "metrics", "evaluation", "forecast", "demo", "viz", "train", "testing", "cli", "__main__"),
}
FACADE = "occworlds"


def module_names() -> dict[str, Path]:
    """Dotted name -> file of every module in the package."""
    names = {}
    for path in PACKAGE.rglob("*.py"):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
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


def layer_of(module: str) -> int:
    if module == FACADE:
        return len(LAYERS)
    top = module.split(".")[1]
    for rank, members in enumerate(LAYERS.values()):
        if top in members:
            return rank
    raise AssertionError(
        f"{module} is in no layer: add {top!r} to tests/test_layers.py's LAYERS and docs/architecture.md."
    )


def test_every_module_has_a_layer():
    for module in module_names():
        layer_of(module)


def test_no_import_runs_upward():
    names = list(LAYERS)
    upward = [
        f"{a} ({names[layer_of(a)]}) imports {b} ({'the facade' if b == FACADE else names[layer_of(b)]})"
        for a, b in sorted(import_edges())
        if layer_of(b) > layer_of(a) or (b == FACADE and a != FACADE)
    ]
    assert not upward, "Imports that run upward:\n" + "\n".join(upward)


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
