"""Registries of interchangeable components, one per kind, and plugin discovery.

Kinds: ``tokenizer``, ``mixer``, ``forecaster`` (classes) and ``model`` (named presets: functions
that return a model config). Register with the decorator::

    import occworlds

    @occworlds.register("tokenizer", "mypkg:fancy_vq")
    class FancyVQ(occworlds.Tokenizer):
        ...

Third-party packages announce themselves through one entry-point group, ``occworlds.plugins``,
pointing at a module or at a callable that registers their components::

    [project.entry-points."occworlds.plugins"]
    mypkg = "mypkg.occworlds_plugin:register"

A plugin's names carry its namespace before a colon (``fsq:fsq``); the dot is the zoo's, between an
architecture and a weight tag (``cascadeocc-tiny.synthetic``). Names spelt the old way, with a dot for
the namespace, still register and resolve, with a ``DeprecationWarning``.

Plugins load lazily, on the first lookup or listing, never at ``import occworlds``. A plugin that fails
to import is reported (a warning, and in every unknown-name error) and never breaks the core. Set
``OCCWORLDS_DISABLE_PLUGIN_AUTOLOAD=1`` to skip discovery altogether.
"""

from __future__ import annotations

import fnmatch
import logging
import os
import re
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

from ._utils import did_you_mean

__all__ = [
    "KINDS",
    "ComponentEntry",
    "DuplicateComponentError",
    "PluginFailure",
    "UnknownComponentError",
    "component_entry",
    "entry_of",
    "list_components",
    "load_plugins",
    "lookup",
    "plugin_failures",
    "provide",
    "register",
    "service",
]

logger = logging.getLogger(__name__)

KINDS = ("quantizer", "tokenizer", "mixer", "forecaster", "model")
PLUGIN_GROUP = "occworlds.plugins"
DISABLE_AUTOLOAD_ENV = "OCCWORLDS_DISABLE_PLUGIN_AUTOLOAD"
_PART = r"[a-z0-9][a-z0-9_\-]*"
_NAME_RE = re.compile(rf"^({_PART}:)?{_PART}$")
_OLD_NAME_RE = re.compile(rf"^{_PART}\.{_PART}$")  # "fsq:fsq": the namespace spelt with a dot

T = TypeVar("T")


class UnknownComponentError(KeyError):
    """A name that no registry of that kind holds."""

    def __str__(self) -> str:  # KeyError would quote the whole message
        return str(self.args[0])


class DuplicateComponentError(ValueError):
    """A second registration under a name that is taken, without ``override=True``."""


@dataclass(frozen=True)
class ComponentEntry:
    """One registered component: what it is and who registered it."""

    kind: str
    name: str
    obj: Any
    module: str
    plugin: str | None  # the entry point that registered it, None for the core


@dataclass(frozen=True)
class PluginFailure:
    """A plugin whose entry point raised while loading."""

    name: str
    distribution: str
    error: str

    def __str__(self) -> str:
        return f"plugin {self.name!r} (distribution {self.distribution!r}) failed to load: {self.error}"


_entries: dict[str, dict[str, ComponentEntry]] = {kind: {} for kind in KINDS}
_failures: dict[str, PluginFailure] = {}
_plugins_loaded = False
_loading_plugin: str | None = None


def _check_kind(kind: str) -> None:
    if kind not in KINDS:
        raise ValueError(f"Unknown component kind {kind!r}.{did_you_mean(kind, KINDS)} Kinds: {', '.join(KINDS)}.")


def register(kind: str, name: str, *, override: bool = False) -> Callable[[T], T]:
    """Decorator that registers a class (or, for ``model``, a preset function) under `name`.

    Names are lower case; a plugin's are namespaced by its package (``fsq:fsq``). Registering a
    taken name raises unless ``override=True``.
    """
    _check_kind(kind)
    if _OLD_NAME_RE.match(name):
        name = _renamed(name, f"register({kind!r}, {name!r})")
    if not _NAME_RE.match(name):
        raise ValueError(
            f"Invalid {kind} name {name!r}: use lower-case letters, digits, '-' and '_', "
            "with a plugin's namespace before one colon (e.g. 'fsq:fsq')."
        )

    def decorator(obj: T) -> T:
        old = _entries[kind].get(name)
        if old is not None and not override:
            raise DuplicateComponentError(
                f"{kind} {name!r} is already registered by {old.module}.{getattr(old.obj, '__qualname__', old.obj)}; "
                f"{getattr(obj, '__module__', '?')} tried to register it again. "
                "Pick another name, or pass override=True to replace it on purpose."
            )
        _entries[kind][name] = ComponentEntry(
            kind=kind, name=name, obj=obj, module=getattr(obj, "__module__", "?"), plugin=_loading_plugin
        )
        if isinstance(obj, type):
            obj.registered_name = name  # type: ignore[attr-defined]
        return obj

    return decorator


def _renamed(name: str, where: str) -> str:
    new = name.replace(".", ":", 1)
    warnings.warn(
        f"{where}: a plugin namespace is now written with a colon, {new!r}; the dot is the zoo's "
        "(architecture.tag). The dotted spelling will stop working in a later release.",
        DeprecationWarning,
        stacklevel=3,
    )
    return new


def load_plugins() -> dict[str, PluginFailure]:
    """Load every ``occworlds.plugins`` entry point once; return the failures by plugin name."""
    global _plugins_loaded, _loading_plugin
    if _plugins_loaded:
        return dict(_failures)
    _plugins_loaded = True
    if os.environ.get(DISABLE_AUTOLOAD_ENV, "") not in ("", "0"):
        logger.info("plugin autoload disabled by %s", DISABLE_AUTOLOAD_ENV)
        return {}
    # Imported here so that tests can monkeypatch importlib.metadata.entry_points.
    from importlib.metadata import entry_points

    for ep in entry_points(group=PLUGIN_GROUP):
        dist = ep.dist.name if ep.dist is not None else "?"
        _loading_plugin = ep.name
        try:
            loaded = ep.load()
            if callable(loaded):
                loaded()
        except Exception as error:  # a broken plugin must never break the core
            failure = PluginFailure(ep.name, dist, f"{type(error).__name__}: {error}")
            _failures[ep.name] = failure
            warnings.warn(
                f"{failure}. Its components are unavailable; the rest of occworlds works. "
                f"Set {DISABLE_AUTOLOAD_ENV}=1 to skip plugins.",
                RuntimeWarning,
                stacklevel=2,
            )
        finally:
            _loading_plugin = None
    return dict(_failures)


def plugin_failures() -> dict[str, PluginFailure]:
    """Plugins that failed to load, by entry-point name (loading them first if needed)."""
    return load_plugins()


def component_entry(kind: str, name: str) -> ComponentEntry:
    """The registry entry for `name`, or an :class:`UnknownComponentError` with suggestions."""
    _check_kind(kind)
    load_plugins()
    if name not in _entries[kind] and _OLD_NAME_RE.match(name) and name.replace(".", ":", 1) in _entries[kind]:
        name = _renamed(name, f"{kind} {name!r}")
    try:
        return _entries[kind][name]
    except KeyError:
        available = sorted(_entries[kind])
        message = (
            f"Unknown {kind} {name!r}.{did_you_mean(name, available)} Available: {', '.join(available) or 'none'}."
        )
        if _failures:
            message += " Plugins that failed to load: " + "; ".join(str(f) for f in _failures.values()) + "."
        raise UnknownComponentError(message) from None


def entry_of(cls: type) -> ComponentEntry:
    """The registry entry of a registered class (not of its unregistered subclasses)."""
    for entries in _entries.values():
        for entry in entries.values():
            if entry.obj is cls:
                return entry
    raise UnknownComponentError(
        f"{cls.__qualname__} is not registered, so it cannot be saved or named in a config. "
        "Register it with @occworlds.register(kind, name)."
    )


def lookup(kind: str, name: str) -> Any:
    """The class (or preset function) registered as `name`."""
    return component_entry(kind, name).obj


def list_components(kind: str, pattern: str = "*") -> list[str]:
    """Sorted names of the registered components of `kind` that match the shell-style `pattern`."""
    _check_kind(kind)
    load_plugins()
    return sorted(name for name in _entries[kind] if fnmatch.fnmatchcase(name, pattern))


# ---- services -----------------------------------------------------------------------------------
# A function that a lower layer needs from a higher one: the core builds a ``model`` spec with the
# models' ``build_model``, and the hub resolves zoo names with the zoo's catalogue. The higher layer
# provides it when it is imported (``import occworlds`` imports them all), so that no module imports
# upward (docs/architecture.md, "Layers"). Each service names the module that provides it.
SERVICES = {"build-model": "occworlds.models.factory", "zoo": "occworlds.zoo"}
_services: dict[str, Callable[..., Any]] = {}


def provide(name: str) -> Callable[[T], T]:
    """Decorator that makes a function the provider of the service `name` (one of :data:`SERVICES`)."""
    if name not in SERVICES:
        raise ValueError(f"Unknown service {name!r}.{did_you_mean(name, SERVICES)} Services: {', '.join(SERVICES)}.")

    def decorator(fn: T) -> T:
        _services[name] = fn  # type: ignore[assignment]
        return fn

    return decorator


def service(name: str) -> Callable[..., Any]:
    """The function that provides `name`; an error names the module to import when none does."""
    try:
        return _services[name]
    except KeyError:
        raise LookupError(
            f"No module has provided the {name!r} service yet: import {SERVICES[name]} (import occworlds does)."
        ) from None
