"""The recipes shipped with the package: the repository's ``recipes/`` folder, installed as
``occworlds.recipes``, so that ``--config synthetic-v1/tokenizer`` works outside a checkout."""

from __future__ import annotations

import importlib.resources
import shutil
from dataclasses import dataclass
from pathlib import Path

from .._utils import did_you_mean
from ..errors import MissingFileError, PathTakenError

__all__ = ["Recipe", "copy_recipes", "recipe_path", "shipped_recipes"]

SUFFIX = ".yaml"


@dataclass(frozen=True)
class Recipe:
    """A shipped recipe: its name (``<group>/<stage>``), its stage, the first line of its comment and its file."""

    name: str
    stage: str
    summary: str
    path: Path


def _root() -> Path:
    return Path(str(importlib.resources.files("occworlds.recipes")))


def shipped_recipes() -> list[Recipe]:
    """Every shipped recipe, by name."""
    recipes = []
    for path in sorted(_root().glob(f"*/*{SUFFIX}")):
        lines = path.read_text(encoding="utf-8").splitlines()
        comment = next((line.lstrip("# ").rstrip() for line in lines if line.startswith("#")), "")
        stage = next((line.split(":", 1)[1].strip() for line in lines if line.startswith("stage:")), "?")
        recipes.append(Recipe(f"{path.parent.name}/{path.stem}", stage, comment, path))
    return recipes


def recipe_path(name_or_path: str | Path) -> Path:
    """A recipe file: `name_or_path` itself when that file exists, else the shipped recipe of that name."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    shipped = {r.name: r.path for r in shipped_recipes()}
    if str(name_or_path) in shipped:
        return shipped[str(name_or_path)]
    raise MissingFileError(
        f"No recipe file {str(path)!r}, nor a shipped recipe of that name.{did_you_mean(str(name_or_path), shipped)} "
        f"Shipped: {', '.join(shipped)} (occworlds recipes list).",
        path=path,
    )


def copy_recipes(name: str, dest: Path) -> list[Path]:
    """Copy the shipped recipe `name` (``synthetic-v1/tokenizer``), or every recipe of a group
    (``synthetic-v1``), into ``dest/<group>/``; files already there are refused, never replaced."""
    chosen = [r for r in shipped_recipes() if name in (r.name, r.name.split("/")[0])]
    if not chosen:
        names = sorted({r.name for r in shipped_recipes()} | {r.name.split("/")[0] for r in shipped_recipes()})
        raise MissingFileError(
            f"No shipped recipe or group {name!r}.{did_you_mean(name, names)} Shipped: {', '.join(names)}."
        )
    written = []
    for recipe in chosen:
        target = dest / recipe.name.split("/")[0] / recipe.path.name
        if target.exists():
            raise PathTakenError(f"{target} exists; copy into another folder or remove it first.", path=target)
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(recipe.path, target)
        written.append(target)
    return written
