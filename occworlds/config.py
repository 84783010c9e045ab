"""Configs are data: JSON-able nested dicts whose ``type`` keys resolve only through the registries.

Every component declares a dataclass ``Config`` (a subclass of :class:`Config`) that validates its
fields: an unknown field raises with a did-you-mean, a value of the wrong type names the field, the
value and what was expected. A spec is either a registered name (``"vqvae2"``) or a dict with a
``type`` (``{"type": "vqvae2", "codebook_size": 1024}``); nothing in a config is ever imported or run.

Fields without a default are *structural*: the enclosing component sets them when it builds the
child (a forecaster gives its mixer the channel width), so they never appear in a user's config.

A config is frozen once built, its nested specs included: what a module reports as its config is what
it was built with. ``config.replace(field=value)`` gives a validated copy.
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar, Literal, TypeVar, Union

from ._utils import deep_merge, did_you_mean
from .errors import FrozenConfigError, InputError, MissingFileError, WrongTypeError
from .registry import base_of, lookup

__all__ = ["Config", "ConfigError", "build", "freeze", "load_config_file", "resolve_spec", "split_spec"]

C = TypeVar("C", bound="Config")


class ConfigError(InputError):
    """A config that does not fit its component: unknown field, wrong type or value out of range."""


@dataclasses.dataclass(kw_only=True)
class Config:
    """Base class of component configs: keyword-only, validated, JSON-able.

    ``nested_specs`` names the fields that hold a child component's spec, and its kind; they are
    resolved (defaults filled in, validated) like any spec.
    """

    nested_specs: ClassVar[dict[str, str]] = {}

    # Frozen without asking every subclass (plugins included) for ``frozen=True``: the dataclass
    # ``__init__`` sets each field once, and setting one again is refused.
    def __setattr__(self, name: str, value: Any) -> None:
        if name in self.__dict__:
            raise FrozenConfigError(
                f"{type(self).__qualname__} is frozen: {name!r} cannot change once built, so that a module's "
                f"config stays what it was built with. Use .replace({name}=...) and build a new one from the copy."
            )
        object.__setattr__(self, name, value)

    def __delattr__(self, name: str) -> None:
        raise FrozenConfigError(f"{type(self).__qualname__} is frozen: {name!r} cannot be deleted.")

    @classmethod
    def from_dict(cls: type[C], data: Mapping[str, Any], *, owner: str = "") -> C:
        """Validate `data` (field -> value) and build the config. `owner` names it in errors."""
        owner = owner or cls.__qualname__
        values = _validated(cls, data, owner)
        fields = {f.name: f for f in dataclasses.fields(cls)}
        nested = {k: values.get(k, fields[k].default) for k in cls.nested_specs}
        nested = {k: spec for k, spec in nested.items() if spec is not dataclasses.MISSING}
        values.update({k: freeze(spec) for k, spec in _resolved_nested(cls, nested).items()})
        missing = [
            name
            for name, f in fields.items()
            if name not in values and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        ]
        if missing:
            raise ConfigError(f"{owner} needs {', '.join(repr(m) for m in missing)}, which was not given.")
        return cls(**values)

    @classmethod
    def from_spec(cls: type[C], name: str, fields: Mapping[str, Any], *, owner: str = "") -> C:
        """The config that the registered `name` builds with `fields`: by default the fields themselves;
        a kind whose names include presets (``model``) expands them here."""
        return cls.from_dict(fields, owner=owner)

    @classmethod
    def upgrade(cls, data: dict[str, Any]) -> dict[str, Any]:
        """Older spellings of this config's fields, rewritten to today's before validation (saved
        checkpoints keep loading). Nothing to rewrite by default."""
        return data

    def to_dict(self) -> dict[str, Any]:
        """The config as JSON-able data (tuples become lists)."""
        return {f.name: _to_data(getattr(self, f.name)) for f in dataclasses.fields(self)}

    def replace(self: C, **changes: Any) -> C:
        """A validated copy with some fields changed."""
        return type(self).from_dict({**self.to_dict(), **changes}, owner=type(self).__qualname__)

    @classmethod
    def structural_fields(cls) -> list[str]:
        """Fields without a default: the enclosing component sets them (a mixer's ``dim``)."""
        return [
            f.name
            for f in dataclasses.fields(cls)
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        ]

    @classmethod
    def defaults(cls) -> dict[str, Any]:
        """Fields that have defaults, as data. Structural fields (no default) are left out."""
        out = {}
        for f in dataclasses.fields(cls):
            if f.default is not dataclasses.MISSING:
                out[f.name] = _to_data(f.default)
            elif f.default_factory is not dataclasses.MISSING:
                out[f.name] = _to_data(f.default_factory())
        return out


class FrozenDict(dict):
    """A dict that refuses changes: a nested spec inside a frozen config. Still a dict for JSON and
    ``isinstance``; copies and pickles rebuild it from its items."""

    def _refuse(self, *args: Any, **kwargs: Any) -> None:
        raise WrongTypeError(
            "This spec belongs to a frozen config and cannot change. Build from a changed copy instead, "
            "e.g. {**spec, 'field': value}."
        )

    __setitem__ = __delitem__ = clear = pop = popitem = setdefault = update = __ior__ = _refuse

    def __reduce__(self) -> tuple[type, tuple[dict]]:
        return FrozenDict, (dict(self),)


def freeze(value: Any) -> Any:
    """JSON-like data made read-only: dicts become :class:`FrozenDict`, lists tuples, all the way down."""
    if isinstance(value, Mapping):
        return FrozenDict({k: freeze(v) for k, v in value.items()})
    if isinstance(value, (list, tuple)):
        return tuple(freeze(v) for v in value)
    return value


def _to_data(value: Any) -> Any:
    if isinstance(value, Config):
        return value.to_dict()
    if isinstance(value, (tuple, list)):
        return [_to_data(v) for v in value]
    if isinstance(value, Mapping):
        return {k: _to_data(v) for k, v in value.items()}
    return value


def _describe(annotation: Any) -> str:
    origin = typing.get_origin(annotation)
    if origin in (Union, types.UnionType):
        return " or ".join(_describe(a) for a in typing.get_args(annotation))
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(annotation))
    if origin is tuple:
        return "a list"
    if annotation is type(None):
        return "null"
    return getattr(annotation, "__name__", str(annotation))


def _coerce(value: Any, annotation: Any, where: str) -> Any:
    """Check `value` against the field's type annotation; turn JSON lists back into tuples."""
    origin = typing.get_origin(annotation)
    if annotation is Any:
        return value
    if origin in (Union, types.UnionType):
        for option in typing.get_args(annotation):
            try:
                return _coerce(value, option, where)
            except ConfigError:
                continue
    elif origin is Literal:
        if value in typing.get_args(annotation):
            return value
    elif origin is tuple:
        args = typing.get_args(annotation)
        if isinstance(value, (list, tuple)):
            if len(args) == 2 and args[1] is Ellipsis:
                return tuple(_coerce(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
            if len(args) == len(value):
                return tuple(_coerce(v, a, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    elif origin in (dict, Mapping) or annotation in (dict, Mapping):
        if isinstance(value, Mapping):
            return freeze(value)
    elif isinstance(annotation, type) and issubclass(annotation, Config):
        if isinstance(value, annotation):
            return value
        if isinstance(value, Mapping):
            return annotation.from_dict(value, owner=where)
    elif annotation is type(None):
        if value is None:
            return None
    elif annotation is bool:
        if isinstance(value, bool):
            return value
    elif annotation is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif annotation is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        if isinstance(value, str):  # YAML 1.1 reads `5e-4` (no dot) as a string
            try:
                return float(value)
            except ValueError:
                pass
    elif annotation is str:
        if isinstance(value, str):
            return value
    else:  # pragma: no cover - a field type this module does not know is a bug in the component
        raise WrongTypeError(f"{where}: unsupported config field type {annotation!r}")
    raise ConfigError(f"{where} = {value!r} is not {_describe(annotation)}.")


def split_spec(kind: str, spec: str | Mapping[str, Any]) -> tuple[str, dict[str, Any]]:
    """(registered name, fields) of a spec given as a name or as a dict with a ``type`` key."""
    if isinstance(spec, str):
        return spec, {}
    if isinstance(spec, Mapping):
        fields = dict(spec)
        name = fields.pop("type", None)
        if not isinstance(name, str):
            raise ConfigError(
                f"A {kind} spec needs a 'type' naming a registered {kind}, got {dict(spec)!r}. "
                f"See occworlds.list_components({kind!r})."
            )
        return name, fields
    raise ConfigError(f"A {kind} spec is a registered name or a dict with a 'type', got {type(spec).__name__}.")


def resolve_spec(kind: str, spec: str | Mapping[str, Any], **overrides: Any) -> dict[str, Any]:
    """The spec with every defaulted field filled in and validated, as data.

    Structural fields (no default) stay absent unless given. The result builds the same component.
    """
    name, fields = split_spec(kind, spec)
    config = lookup(kind, name).Config
    checked = _validated(config, deep_merge(fields, overrides), f"{kind} {name!r}")
    structural = sorted(set(checked) & set(config.structural_fields()))
    if structural:  # the enclosing component sets them when it builds this one, whatever the spec says
        raise ConfigError(
            f"{kind} {name!r}: {', '.join(structural)} {'is' if len(structural) == 1 else 'are'} set by the component "
            "that builds it (structural fields); leave them out of the spec."
        )
    resolved = {**config.defaults(), **{key: _to_data(value) for key, value in checked.items()}}
    resolved.update(_to_data(_resolved_nested(config, resolved)))
    return {"type": name, **resolved}


def _validated(cls: type[Config], data: Mapping[str, Any], owner: str) -> dict[str, Any]:
    """The one check of a config's fields, for building and for resolving alike: older spellings
    upgraded, unknown fields refused with a did-you-mean, every value checked against its annotation."""
    data = cls.upgrade(dict(data))
    known = {f.name for f in dataclasses.fields(cls)}
    for key in data:
        if key not in known:
            raise ConfigError(
                f"{owner} has no field {key!r}.{did_you_mean(key, known)} Fields: {', '.join(sorted(known))}."
            )
    hints = typing.get_type_hints(cls)
    return {key: _coerce(value, hints[key], f"{owner}.{key}") for key, value in data.items()}


def _resolved_nested(cls: type[Config], values: Mapping[str, Any]) -> dict[str, Any]:
    """The nested specs among `values` resolved: one spec, or a tuple of them (one per scale, say)."""
    out = {}
    for key, kind in cls.nested_specs.items():
        if key in values:
            spec = values[key]
            many = isinstance(spec, (list, tuple))
            out[key] = tuple(resolve_spec(kind, s) for s in spec) if many else resolve_spec(kind, spec)
    return out


def build(kind: str, spec: str | Mapping[str, Any], **overrides: Any) -> Any:
    """Build a registered component from a spec; `overrides` are merged over the spec's fields.

    A name that a preset holds (a ``model`` such as ``cascadeocc``) builds its kind's base class from
    the preset's config (:meth:`Config.from_spec` expands it).

    >>> mixer = build("mixer", {"type": "timemixer", "gate_init": 1.0}, dim=64, context_dim=64, num_heads=4)
    """
    name, fields = split_spec(kind, spec)
    obj = lookup(kind, name)
    cls = obj if isinstance(obj, type) else base_of(kind)
    return cls(cls.Config.from_spec(name, deep_merge(fields, overrides), owner=f"{kind} {name!r}"))


def load_config_file(path: str | Path) -> dict[str, Any]:
    """Read a config from a ``.json``, ``.yaml`` or ``.yml`` file (data only: YAML's safe loader)."""
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(f"Config file {str(path)!r} does not exist.")
    text = path.read_text(encoding="utf-8")
    suffix = path.suffix.lower()
    if suffix == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as error:
            raise ConfigError(f"Config file {str(path)!r} is not valid JSON: {error}") from error
    elif suffix in (".yaml", ".yml"):
        import yaml  # a dependency of timm and huggingface_hub; only needed here

        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as error:
            raise ConfigError(f"Config file {str(path)!r} is not valid YAML: {error}") from error
    else:
        raise ConfigError(f"Config file {str(path)!r}: unknown format {suffix!r}; use .json, .yaml or .yml.")
    if not isinstance(data, dict):
        raise ConfigError(f"Config file {str(path)!r} must hold a mapping at the top, got {type(data).__name__}.")
    return data
