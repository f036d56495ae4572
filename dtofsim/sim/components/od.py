"""`od`, overall distribution (DEPTHOR++ §III-B): the sensor samples a grid that is translated
and rotated within the iFoV and whose FoV is only roughly known, while every zone still reports
along its nominal centre. This is why real zone values are imprecise at depth edges."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ...fields import spec
from .base import Component, register

if TYPE_CHECKING:
    from ..state import SimContext


@dataclass(frozen=True, kw_only=True)
class OverallDistributionParams:
    """The `[realism.od]` table: grid translation/rotation within the iFoV, roughly defined FoV (§III-B, Tab. ablation)."""

    max_shift_zones: float = spec("zone pitch", "maximum random translation of the sampled grid, per axis", default=0.5, lo=0.0, hi=4.0)
    max_rotation_deg: float = spec("deg", "maximum random roll of the sampled grid about the optical axis", default=1.5, lo=0.0, hi=45)
    fov_jitter: float = spec("1", "relative random change of the true FoV per axis (roughly defined FoV)", default=0.03, lo=0.0, hi=0.5)


@register("od")
class OverallDistribution(Component):
    params_class = OverallDistributionParams

    def perturb_rays(self, ctx: SimContext, rng: np.random.Generator) -> dict[str, Any]:
        p = self.params
        shift = rng.uniform(-p.max_shift_zones, p.max_shift_zones, size=2)
        roll = rng.uniform(-p.max_rotation_deg, p.max_rotation_deg)
        scale = 1.0 + rng.uniform(-p.fov_jitter, p.fov_jitter, size=2)
        return {"shift_zones": (float(shift[0]), float(shift[1])), "roll_deg": float(roll),
                "fov_scale": (float(scale[0]), float(scale[1]))}
