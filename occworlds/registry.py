"""Registries of interchangeable components, one per kind, and plugin discovery.

Kinds: ``quantizer``, ``tokenizer``, ``mixer``, ``forecaster`` (classes) and ``model`` (the
``WorldModel`` class, ``world-model``, and its named presets: functions that return a model config).
A kind's built-in members register when its package is imported (``import occworlds.models`` imports
them all). Register with the decorator::

    import occworlds

    @occworlds.register("tokenizer", "mypkg:fancy_vq")
    class FancyVQ(occworlds.tokenizers.Tokenizer):
        ...

Third-party packages announce themselves through one entry-point group, ``occworlds.plugins``,
pointing at a module or at a callable that registers their components::

    [project.entry-points."occworlds.plugins"]
    mypkg = "mypkg.occworlds_plugin:register"

Registration rules, enforced when a component registers:

- a class registers under the kind whose base class it subclasses (a mixer is a ``TemporalMixer``, a
  quantizer a ``Quantizer``, ...); a ``model`` preset is a function;
- names without a namespace are occworlds' own: an installed plugin's names carry its namespace before
  a colon (``fsq:fsq``);
- a namespace belongs to an installed distribution by its metadata alone, never by the order in which
  plugins load (which follows ``sys.path``): to the distribution named after it (``occworlds-fsq`` owns
  ``fsq:``; ``occworlds-`` is dropped, other names as PEP 503 writes them), else to the one
  distribution whose entry point is named after it (``fsq = "..."`` declares ``fsq:``). A namespace
  that several declare and none is named after belongs to none of them. A plugin registers only into
  its own namespaces; code that is not an installed distribution (a script, a notebook, a test) may
  use any namespace that no installed distribution owns (or one that it does with ``override=True``,
  on purpose).

The dot is the zoo's, between an architecture and a weight tag (``cascadeocc-tiny.synthetic``). Names
spelt the old way, with a dot for the namespace, still register and resolve, with a ``DeprecationWarning``.

Every entry records its provider: the distribution and version that registered it (``occworlds`` for the
core, ``None`` for local code). Saved models list the providers of their parts, so that loading one
without its plugin names the package to install.

Plugins load lazily, on the first lookup or listing, never at ``import occworlds``. A plugin that fails
to import is reported (a warning, and in every unknown-name error) and never breaks the core. Set
``OCCWORLDS_DISABLE_PLUGIN_AUTOLOAD=1`` to skip discovery altogether.
"""

from __future__ import annotations

import fnmatch
import importlib.metadata
import logging
import os
import re
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from typing import Any, TypeVar

from ._utils import did_you_mean
from .errors import InputError, OccworldsError

__all__ = [
    "KINDS",
    "ComponentEntry",
    "DuplicateComponentError",
    "PluginFailure",
    "RegistrationError",
    "UnknownComponentError",
    "base_of",
    "component_entry",
    "entry_of",
    "kind_of",
    "list_components",
    "load_plugins",
    "lookup",
    "plugin_failures",
    "register",
    "register_base",
]

logger = logging.getLogger(__name__)

KINDS = ("quantizer", "tokenizer", "mixer", "forecaster", "model")
PLUGIN_GROUP = "occworlds.plugins"
DISABLE_AUTOLOAD_ENV = "OCCWORLDS_DISABLE_PLUGIN_AUTOLOAD"
_PART = r"[a-z0-9][a-z0-9_\-]*"
_NAME_RE = re.compile(rf"^({_PART}:)?{_PART}$")
_OLD_NAME_RE = re.compile(rf"^{_PART}\.{_PART}$")  # "fsq:fsq": the namespace spelt with a dot

T = TypeVar("T")


class UnknownComponentError(OccworldsError, KeyError):
    """A name that no registry of that kind holds."""

    def __str__(self) -> str:  # KeyError would quote the whole message
        return str(self.args[0])


class DuplicateComponentError(OccworldsError, ValueError):
    """A second registration under a name that is taken, without ``override=True``."""


class RegistrationError(OccworldsError, ValueError):
    """A registration that breaks the rules: the wrong base class, or a plugin outside its own namespace."""


@dataclass(frozen=True)
class ComponentEntry:
    """One registered component: what it is and who registered it."""

    kind: str
    name: str
    obj: Any
    module: str
    plugin: str | None  # the entry point that registered it, None for the core
    distribution: str | None = None  # the installed distribution that provides it; None: local code
    version: str | None = None  # that distribution's version

    @property
    def provider(self) -> str:
        """Who provides it, in a few words: ``occworlds-fsq 0.1.0``, or the module of local code."""
        return f"{self.distribution} {self.version}" if self.distribution else f"local code ({self.module})"


@dataclass(frozen=True)
class PluginFailure:
    """A plugin whose entry point raised while loading."""

    name: str
    distribution: str
    error: str

    def __str__(self) -> str:
        return f"plugin {self.name!r} (distribution {self.distribution!r}) failed to load: {self.error}"


_entries: dict[str, dict[str, ComponentEntry]] = {kind: {} for kind in KINDS}
_bases: dict[str, type] = {}  # kind -> the base class its components subclass (register_base)
_namespaces: dict[str, str] | None = None  # namespace -> its owner, from the installed metadata (_owners)
_contested: dict[str, list[str]] = {}  # namespace -> the distributions that declare it, none named after it
_failures: dict[str, PluginFailure] = {}
_plugins_loaded = False
_loading_plugin: tuple[str, str | None, str | None] | None = None  # (entry point, distribution, version)


def _check_kind(kind: str) -> None:
    if kind not in KINDS:
        raise InputError(f"Unknown component kind {kind!r}.{did_you_mean(kind, KINDS)} Kinds: {', '.join(KINDS)}.")


def register_base(kind: str) -> Callable[[T], T]:
    """Decorator that declares a class the base of `kind`: every component registered as `kind` must
    subclass it. The parts declare theirs (``Quantizer``, ``Tokenizer``, ``TemporalMixer``, ``Forecaster``)."""
    _check_kind(kind)

    def decorator(cls: T) -> T:
        _bases[kind] = cls  # type: ignore[assignment]
        return cls

    return decorator


def kind_of(cls: type) -> str | None:
    """The kind whose base class `cls` is or subclasses (``VQVAE`` -> ``tokenizer``); None for another class."""
    return next((kind for kind, base in _bases.items() if issubclass(cls, base)), None)


def base_of(kind: str) -> type:
    """The base class that every component of `kind` subclasses."""
    _check_kind(kind)
    if kind not in _bases:
        raise UnknownComponentError(f"The {kind} kind has no base class yet: import occworlds.")
    return _bases[kind]


def register(kind: str, name: str, *, override: bool = False) -> Callable[[T], T]:
    """Decorator that registers a class (or, for ``model``, a preset function) under `name`.

    Names are lower case; a plugin's are namespaced by its package (``fsq:fsq``). Registering a
    taken name raises unless ``override=True``. See the module docstring for the rules.
    """
    _check_kind(kind)
    if _OLD_NAME_RE.match(name):
        name = _renamed(name, f"register({kind!r}, {name!r})")
    if not _NAME_RE.match(name):
        raise InputError(
            f"Invalid {kind} name {name!r}: use lower-case letters, digits, '-' and '_', "
            "with a plugin's namespace before one colon (e.g. 'fsq:fsq')."
        )

    def decorator(obj: T) -> T:
        _check_base(kind, name, obj)
        plugin, distribution, version = _provider(obj)
        _check_namespace(kind, name, distribution, override)
        old = _entries[kind].get(name)
        if old is not None and not override:
            raise DuplicateComponentError(
                f"{kind} {name!r} is already registered by {old.module}.{getattr(old.obj, '__qualname__', old.obj)}; "
                f"{getattr(obj, '__module__', '?')} tried to register it again. "
                "Pick another name, or pass override=True to replace it on purpose."
            )
        _entries[kind][name] = ComponentEntry(
            kind=kind,
            name=name,
            obj=obj,
            module=getattr(obj, "__module__", "?"),
            plugin=plugin,
            distribution=distribution,
            version=version,
        )
        if isinstance(obj, type):
            obj.registered_name = name  # type: ignore[attr-defined]
        return obj

    return decorator


def _check_base(kind: str, name: str, obj: Any) -> None:
    if kind == "model" and not isinstance(obj, type):  # a preset: a function returning a model config
        if not callable(obj):
            raise RegistrationError(f"model {name!r}: a model preset is a function returning a config, got {obj!r}.")
        return
    base = _bases.get(kind)
    if base is not None and not (isinstance(obj, type) and issubclass(obj, base)):
        what = obj.__qualname__ if isinstance(obj, type) else repr(obj)
        raise RegistrationError(
            f"{kind} {name!r}: {what} is not a {base.__module__}.{base.__qualname__}. Subclass it, so that it "
            f"meets the {kind} protocol (docs/plugins.md)"
            + (", or register a preset: a model preset is a function returning a config." if kind == "model" else ".")
        )


def _provider(obj: Any) -> tuple[str | None, str | None, str | None]:
    """(entry point, distribution, version) of the code registering `obj`: the plugin being loaded, or the
    installed distribution its module belongs to, or (None, None, None) for local code."""
    top = getattr(obj, "__module__", "").partition(".")[0]
    if _loading_plugin is not None and top != "occworlds":  # a built-in a plugin's import registers is the core's
        return _loading_plugin
    distributions = _distributions().get(top)
    if not distributions:
        return None, None, None
    distribution = distributions[0]
    try:
        version = importlib.metadata.version(distribution)
    except importlib.metadata.PackageNotFoundError:  # pragma: no cover - a broken installation
        version = None
    return None, distribution, version


@cache
def _distributions() -> dict[str, list[str]]:
    return importlib.metadata.packages_distributions()


def namespace_of(distribution: str) -> str:
    """The namespace a distribution's name gives it: ``occworlds-fsq`` -> ``fsq``, ``My_Pkg`` -> ``my-pkg``."""
    normal = re.sub(r"[-_.]+", "-", distribution).lower()
    return re.sub(r"[^a-z0-9-]+", "", normal.removeprefix("occworlds-")).strip("-") or "mypkg"


def _owners() -> dict[str, str]:
    """namespace -> the installed distribution that owns it (the module docstring's rule), read from the
    entry points' metadata without loading any of them; computed once."""
    global _namespaces
    if _namespaces is None:
        claims: dict[str, set[str]] = {}
        for ep, dist in _plugin_entry_points():
            for namespace in {namespace_of(dist.name), ep.name.lower()}:
                claims.setdefault(namespace, set()).add(dist.name)
        owners: dict[str, str] = {}
        _contested.clear()
        for namespace, distributions in claims.items():
            named = [d for d in distributions if namespace_of(d) == namespace]
            if len(named) == 1 or len(distributions) == 1:
                owners[namespace] = (named or sorted(distributions))[0]
            else:
                _contested[namespace] = sorted(distributions)
        _namespaces = owners
    return _namespaces


def _plugin_entry_points() -> list[tuple[importlib.metadata.EntryPoint, importlib.metadata.Distribution]]:
    """Every distribution's ``occworlds.plugins`` entry points, with the distribution. Read per
    distribution: ``importlib.metadata.entry_points`` keeps one entry point of a name, so a plugin whose
    entry point shared another's name, earlier on ``sys.path``, would hide that one altogether."""
    seen, out = set(), []
    for dist in importlib.metadata.distributions():
        name = re.sub(r"[-_.]+", "-", dist.metadata["Name"] or "").lower()  # PEP 503
        if name in seen:  # the same distribution twice on sys.path: the first, as Python imports it
            continue
        seen.add(name)
        out += [(ep, dist) for ep in dist.entry_points if ep.group == PLUGIN_GROUP]
    return out


def _check_namespace(kind: str, name: str, distribution: str | None, override: bool) -> None:
    namespace = name.partition(":")[0] if ":" in name else None
    owner = _owners().get(namespace) if namespace else None
    if distribution in (None, "occworlds"):  # the core, or local code
        if owner is not None and distribution is None and not override:
            raise RegistrationError(
                f"{kind} {name!r}: the namespace {namespace!r} belongs to {owner}, which is installed. Use a "
                f"namespace of your own, e.g. 'mine:{name.partition(':')[2]}', or override=True to replace its "
                "component on purpose."
            )
        return
    if namespace is None:
        raise RegistrationError(
            f"{kind} {name!r} from {distribution}: a plugin's names carry its namespace (names without one are "
            f"occworlds' own). Register it as '{_free_namespace(distribution)}:{name}'."
        )
    if owner == distribution:
        return
    if owner is not None:
        why = f"belongs to {owner}"
    elif namespace in _contested:
        why = f"is declared by {' and '.join(_contested[namespace])} and named after none of them: it is no one's"
    else:
        why = f"is not {distribution}'s (named neither after it nor after its entry point)"
    raise RegistrationError(
        f"{kind} {name!r} from {distribution}: the namespace {namespace!r} {why}. Register it in your own: "
        f"'{_free_namespace(distribution)}:{name.partition(':')[2]}'."
    )


def _free_namespace(distribution: str) -> str:
    """A namespace `distribution` owns (the one named after it first), or one free for it to declare."""
    owners = _owners()
    named = namespace_of(distribution)
    if owners.get(named) in (None, distribution):
        return named
    own = sorted(ns for ns, owner in owners.items() if owner == distribution)
    return own[0] if own else f"{named}-plugin"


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
    for ep, distribution in _plugin_entry_points():
        dist = distribution.name
        _loading_plugin = (ep.name, dist, distribution.version)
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
        if not any(e.distribution == "occworlds" or e.module.startswith("occworlds.") for e in _entries[kind].values()):
            message += (  # the built-in families register when their package is imported
                f" No built-in {kind} is registered yet: import occworlds.models (occworlds.build_model and "
                "occworlds.build do)."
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
