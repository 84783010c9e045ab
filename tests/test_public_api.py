"""The package as a library: typed, documented, and its public names where the docs say."""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import typing
from pathlib import Path

import occworlds
from occworlds.models import WorldModel
from occworlds.tokenizers import Tokenizer


def public_names():
    for info in pkgutil.walk_packages(occworlds.__path__, "occworlds."):
        module = importlib.import_module(info.name)
        for name in getattr(module, "__all__", []):
            obj = getattr(module, name)
            if (inspect.isclass(obj) or inspect.isfunction(obj)) and obj.__module__ == module.__name__:
                yield f"{module.__name__}.{name}", obj


def test_every_public_class_and_function_has_its_own_docstring():
    undocumented = []
    for where, obj in public_names():
        doc = obj.__doc__ or ""
        inherited = inspect.isclass(obj) and any(doc == getattr(base, "__doc__", None) for base in obj.__mro__[1:])
        generated = doc.startswith(f"{obj.__name__}(")  # what dataclasses and NamedTuples write
        if not doc.strip() or inherited or generated:
            undocumented.append(where)
    assert not undocumented, f"Public names without a docstring: {undocumented}"


def test_ships_py_typed():
    assert (Path(occworlds.__file__).parent / "py.typed").is_file()


def test_from_pretrained_returns_the_class_it_is_called_on():
    hints = typing.get_type_hints(WorldModel.from_pretrained)
    assert isinstance(hints["return"], typing.TypeVar)  # bound to cls: WorldModel gives a WorldModel
    assert typing.get_type_hints(Tokenizer.from_pretrained)["return"] is hints["return"]
