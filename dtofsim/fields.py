"""Declaring sensor-profile fields: each carries its unit, meaning and admissible range once.

`dtofsim.profile` (the sensor sections) and each realism component (its own parameter section,
beside its behaviour in `dtofsim.sim.components`) declare fields with `spec`; the loader, error
messages and `dtofsim sensors show` all read those declarations (docs/PROFILES.md).
"""

from __future__ import annotations

import dataclasses
from dataclasses import field
from typing import Any

__all__ = ["ProfileError", "spec"]


class ProfileError(ValueError):
    """A sensor profile is malformed: the message names the file, the field and what was expected."""


def spec(unit: str, doc: str, *, default: Any = dataclasses.MISSING, lo: float | None = None,
         hi: float | None = None, length: int | None = None, choices: tuple[str, ...] | None = None) -> Any:
    """Declare a profile field with its unit, meaning and admissible range (`length`: the number of
    items of a list field, −1 for a list of any length; `lo`/`hi` bound every item)."""
    meta = {"unit": unit, "doc": doc, "lo": lo, "hi": hi, "length": length, "choices": choices}
    if default is dataclasses.MISSING:
        return field(metadata=meta)
    return field(default=default, metadata=meta)


def check_ordered_pairs(where: str, prefix: str, params: Any, names: tuple[str, ...]) -> None:
    """`[low, high]` fields of `params` must have low ≤ high (named `prefix.name` in the error)."""
    for name in names:
        a, b = getattr(params, name)
        if a > b:
            raise ProfileError(f"{where}: field '{prefix}{name}': expected [low, high] with low ≤ high, got [{a}, {b}]")
