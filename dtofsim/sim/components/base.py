"""The realism-component contract and registry (DEPTHOR++ §III-B; habitat-sim's plug-in shape).

A component lives in one file with its parameters (`params_class`, the profile's
`[realism.<name>]` table) and its behaviour. It is built from that section, prints exactly what it
will do (`repr`, stored in shard provenance), and may act at three points of `simulate`:
`perturb_rays` before the physics (what the sensor actually samples), `perturb_extrinsics` for
the projection, and `apply` on the zone state at its declared `stage`. Every change it makes is
labelled (`dtofsim.LABELS`). `COMPONENTS` is the only place component names are listed.
"""

from __future__ import annotations

import dataclasses
import enum
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from ...profile import REALISM_TABLES, RealismTable
from ...registry import Registry

if TYPE_CHECKING:
    from ..state import SimContext, ZoneState

__all__ = ["COMPONENTS", "Component", "Stage", "build_component", "register"]

COMPONENTS: Registry[type[Component]] = Registry("realism component")
"""Component name → class, in the paper's order (the order `components/__init__` imports them)."""


class Stage(enum.IntEnum):
    """Where in `simulate` a component's `apply` runs."""

    RETURNS = 1
    """On the sensor's own returns, after the physics and before projection into the RGB camera."""
    PROJECTED = 2
    """On the projected points (planar depth and pixel in the RGB camera)."""


def register(name: str) -> Callable[[type[Component]], type[Component]]:
    """Class decorator: make a component available under `name`, and its parameter class the
    profile's `[realism.<name>]` table (`dtofsim.profile.REALISM_TABLES`)."""

    def deco(cls: type[Component]) -> type[Component]:
        cls.name = name
        COMPONENTS.add(name, cls)
        REALISM_TABLES.add(name, RealismTable(cls.params_class, cls.check))
        return cls

    return deco


class Component:
    """Base class; subclasses set `params_class` (their `[realism.<name>]` profile table),
    `stage` and `order` (position within the stage, lower runs first)."""

    name: ClassVar[str] = ""
    params_class: ClassVar[type]
    stage: ClassVar[Stage] = Stage.RETURNS
    order: ClassVar[int] = 0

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


    @classmethod
    def check(cls, params: Any, where: str) -> None:
        """Cross-field checks of the parameters (raise `ProfileError` naming `where`)."""


def build_component(name: str, profile: Any) -> Component:
    """The component `name` configured from `profile.realism.<name>`."""
    return COMPONENTS[name](getattr(profile.realism, name))
