"""Small helpers shared across the package. Defined once here, imported everywhere."""

from __future__ import annotations

import difflib
import math
import os
import re
import shlex
from collections.abc import Iterable, Mapping
from typing import Any

from .errors import InputError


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


def shell_command(*args: object) -> str:
    """A command line for a person to paste: every argument quoted for a POSIX shell (``shlex.quote``),
    so that a path or a name read from a file can never run as code."""
    return " ".join(shlex.quote(str(arg)) for arg in args)


_CONTROL = re.compile(r"[\x00-\x08\x0b-\x1f\x7f-\x9f]")  # C0 but tab and newline, DEL, C1


def printable(text: str) -> str:
    """`text` with its control characters (terminal escapes: clear screen, colours, cursor moves) written
    out as ``\\x1b`` and the like; tabs and newlines kept."""
    return _CONTROL.sub(lambda m: m.group().encode("unicode_escape").decode("ascii"), text)


MEMORY_LIMIT_ENV = "OCCWORLDS_MAX_MEMORY_GB"
DEFAULT_MEMORY_LIMIT_GB = 8.0  # a third of the reference machine's 24 GiB; docs/safety.md


def check_allocation(elements: float, bytes_per_element: float, what: str) -> None:
    """Raise a ``ValueError`` before allocating arrays of `elements` x `bytes_per_element` bytes for
    `what` when that exceeds the limit (``OCCWORLDS_MAX_MEMORY_GB``, default 8 GB), with the size it
    would need and how to raise the limit."""
    limit = float(os.environ.get(MEMORY_LIMIT_ENV, DEFAULT_MEMORY_LIMIT_GB))
    needed = float(elements) * bytes_per_element / 1e9
    if not needed <= limit:  # also catches nan and inf
        raise InputError(
            f"{what} would need {needed:.3g} GB of memory, above the limit of {limit:g} GB: make it smaller, or "
            f"raise the limit with {MEMORY_LIMIT_ENV}=<GB> if the machine has the memory."
        )


def positive_finite(value: float, what: str) -> float:
    """`value` if it is a finite number > 0, else a ``ValueError`` naming `what` and the value."""
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise InputError(f"{what} must be a finite number > 0, got {value!r}.")
    return float(value)
