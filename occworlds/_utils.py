"""Small helpers shared across the package. Defined once here, imported everywhere."""

from __future__ import annotations

import difflib
from collections.abc import Iterable, Mapping
from typing import Any


def did_you_mean(name: str, choices: Iterable[str]) -> str:
    """' Did you mean 'x'?' for the closest of `choices` (``difflib``'s close matches), or '' when none is
    close. Among close matches the one of the nearest length wins, so 'vqvae3' suggests 'vqvae2'."""
    by_lower = {c.lower(): c for c in choices}
    matches = difflib.get_close_matches(name.lower(), by_lower, n=3, cutoff=0.6)
    if not matches:
        return ""
    best = min(matches, key=lambda c: abs(len(c) - len(name)))  # stable: difflib's order among equals
    return f" Did you mean {by_lower[best]!r}?"


def deep_merge(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    """Recursively merge `override` into a copy of `base`.

    A nested dict whose `type` differs from the base's replaces it instead of merging, because the
    fields of one component mean nothing to another.
    """
    merged = dict(base)
    for key, value in override.items():
        old = merged.get(key)
        if isinstance(value, Mapping) and isinstance(old, Mapping):
            if "type" in value and value["type"] != old.get("type"):
                merged[key] = dict(value)
            else:
                merged[key] = deep_merge(old, value)
        else:
            merged[key] = value
    return merged


def pair(value: int | tuple[int, int]) -> tuple[int, int]:
    """An int or a pair as a pair."""
    return (value, value) if isinstance(value, int) else (int(value[0]), int(value[1]))
