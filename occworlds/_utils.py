"""Small helpers shared across the package. Defined once here, imported everywhere."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any


def edit_distance(a: str, b: str) -> int:
    """Levenshtein distance between two strings."""
    previous = list(range(len(b) + 1))
    for i, ca in enumerate(a, 1):
        current = [i]
        for j, cb in enumerate(b, 1):
            current.append(min(previous[j] + 1, current[j - 1] + 1, previous[j - 1] + (ca != cb)))
        previous = current
    return previous[-1]


def did_you_mean(name: str, choices: Iterable[str]) -> str:
    """' Did you mean 'x'?' for the closest of `choices`, or '' when nothing is close.

    Closest is the fewest edits; among equals, the one whose length is nearest (so 'vqvae3'
    suggests 'vqvae2' rather than 'vqvae').
    """
    scored = [(edit_distance(name.lower(), c.lower()), abs(len(c) - len(name)), c) for c in choices]
    if not scored:
        return ""
    distance, _, best = min(scored)
    return f" Did you mean {best!r}?" if distance <= max(2, len(name) // 3) else ""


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
