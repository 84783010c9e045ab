"""Every error the library raises is an ``OccworldsError``, so that the CLI can tell the user's
problems (one line) from bugs (a traceback)."""

from __future__ import annotations

import ast
import builtins
import inspect
import sys
from pathlib import Path

import pytest

import occworlds
from occworlds import errors

PACKAGE = Path(occworlds.__file__).resolve().parent


def raised_builtins() -> list[str]:
    """`file:line: raise Name` for every raise of a built-in exception class in the package."""
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        protocol = {  # a module's __getattr__ must raise AttributeError: hasattr() relies on it
            id(n)
            for f in ast.walk(tree)
            if isinstance(f, ast.FunctionDef) and f.name == "__getattr__"
            for n in ast.walk(f)
        }
        for node in ast.walk(tree):
            if not isinstance(node, ast.Raise) or node.exc is None or id(node) in protocol:
                continue
            target = node.exc.func if isinstance(node.exc, ast.Call) else node.exc
            name = target.id if isinstance(target, ast.Name) else None
            if name is not None and isinstance(getattr(builtins, name, None), type):
                found.append(f"{path.relative_to(PACKAGE.parent)}:{node.lineno}: raise {name}")
    return found


def test_the_library_raises_only_its_own_errors():
    found = raised_builtins()
    assert not found, "Raise an occworlds.errors class instead (it derives from the same built-in):\n" + "\n".join(
        found
    )


def test_every_error_class_of_the_library_is_in_the_family():
    import occworlds.data
    import occworlds.testing
    import occworlds.train

    modules = (occworlds, occworlds.data, occworlds.train, occworlds.testing, errors)
    classes = {
        obj
        for module in modules
        for _, obj in inspect.getmembers(module, inspect.isclass)
        if issubclass(obj, BaseException) and obj.__module__.startswith("occworlds")
    }
    assert len(classes) >= 15
    assert all(issubclass(c, errors.OccworldsError) for c in classes), sorted(
        c.__qualname__ for c in classes if not issubclass(c, errors.OccworldsError)
    )


def test_the_walk_finds_a_planted_builtin_raise(tmp_path, monkeypatch):
    (tmp_path / "occworlds").mkdir()
    (tmp_path / "occworlds" / "bad.py").write_text("def f():\n    raise ValueError('x')\n")
    monkeypatch.setattr(sys.modules[__name__], "PACKAGE", tmp_path / "occworlds")
    assert raised_builtins() == ["occworlds/bad.py:2: raise ValueError"]


@pytest.mark.parametrize(
    ("error", "builtin"),
    [
        (errors.InputError("x"), ValueError),
        (errors.MissingFileError("x", path="/a"), FileNotFoundError),
        (errors.StorageError(28, "No space left on device", "/a/b"), OSError),
    ],
)
def test_errors_are_also_their_builtin_and_carry_the_path(error, builtin):
    assert isinstance(error, builtin) and isinstance(error, errors.OccworldsError)
    if isinstance(error, errors.StorageError):
        assert (error.errno, error.filename, error.path) == (28, "/a/b", Path("/a/b"))
