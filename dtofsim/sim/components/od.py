"""`od`, overall distribution (DEPTHOR++ §III-B): the sensor samples a grid that is translated
and rotated within the iFoV and whose FoV is only roughly known, while every zone still reports
along its nominal centre. This is why real zone values are imprecise at depth edges."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..state import SimContext
from .base import Component, register


@register("od")
class OverallDistribution(Component):
    def perturb_rays(self, ctx: SimContext, rng: np.random.Generator) -> dict[str, Any]:
        p = self.params
        shift = rng.uniform(-p.max_shift_zones, p.max_shift_zones, size=2)
        roll = rng.uniform(-p.max_rotation_deg, p.max_rotation_deg)
        scale = 1.0 + rng.uniform(-p.fov_jitter, p.fov_jitter, size=2)
        return {"shift_zones": (float(shift[0]), float(shift[1])), "roll_deg": float(roll),
                "fov_scale": (float(scale[0]), float(scale[1]))}
