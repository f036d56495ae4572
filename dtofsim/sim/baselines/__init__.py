"""Public dToF simulations re-implemented as baselines for ablations (docs/BASELINES.md).

Each module registers one function `(frame, profile, rng, *, keep_histogram) -> Measurement`
under its preset name; the modules are imported on the first lookup.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from ...registry import Registry

if TYPE_CHECKING:
    from ...measurement import Measurement

BASELINES: Registry[Callable[..., Measurement]] = Registry("baseline", package=__name__)
"""Preset name → simulation function."""

register = BASELINES.register

__all__ = ["BASELINES", "register"]
