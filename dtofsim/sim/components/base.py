"""The realism-component contract and registry (DEPTHOR++ §III-B; habitat-sim's plug-in shape).

A component is built from its profile section, prints exactly what it will do (`repr`, stored in
shard provenance), and may act at two points of `simulate`:
`perturb_rays` before the physics (what the sensor actually samples) and `apply` on the zone
state after the physics. Every change it makes is labelled (`dtofsim.LABELS`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np

from ..state import SimContext, ZoneState

__all__ = ["COMPONENTS", "Component", "build_component", "register"]

COMPONENTS: dict[str, type[Component]] = {}
"""Component name (`od`, `sr`, `ce`, `ra`) → class."""


def register(name: str) -> Callable[[type[Component]], type[Component]]:
    """Class decorator: make a component available under `name`."""

    def deco(cls: type[Component]) -> type[Component]:
        cls.name = name
        COMPONENTS[name] = cls
        return cls

    return deco


class Component:
    """Base class; subclasses set `section` (the profile's `realism.<name>` dataclass)."""

    name: ClassVar[str] = ""
    order: ClassVar[int] = 0  # position among the post-physics stages (lower runs first)

    def __init__(self, params: Any) -> None:
        self.params = params

    def __repr__(self) -> str:
        fields = ", ".join(f"{f.name}={getattr(self.params, f.name)!r}" for f in dataclasses.fields(self.params))
        return f"{self.name}({fields})"

    def perturb_rays(self, ctx: SimContext, rng: np.random.Generator) -> dict[str, Any]:
        """Keyword arguments for `geometry.zone_rays` that perturb the sampled iFoV."""
        return {}

    def perturb_extrinsics(self, ctx: SimContext, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray] | None:
        """(rotation, translation_m) used for projection instead of the calibrated ones, or None."""
        return None

    def apply(self, state: ZoneState, ctx: SimContext, rng: np.random.Generator) -> None:
        """Edit the zone state in place (after physics and projection)."""


def build_component(name: str, profile: Any) -> Component:
    """The component `name` configured from `profile.realism.<name>`."""
    if name not in COMPONENTS:
        raise ValueError(f"unknown realism component {name!r}; known: {', '.join(sorted(COMPONENTS))}")
    return COMPONENTS[name](getattr(profile.realism, name))
