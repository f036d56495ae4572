"""`ra`, random anomalies (DEPTHOR++ §III-B): about 5 % of the reported points get a random depth
uniform in the theoretical detection range, and about 5 % are blanked."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ... import labels as L
from ...fields import spec
from ..firmware import redraw_histograms
from .base import Component, register

if TYPE_CHECKING:
    from ..state import SimContext, ZoneState


@dataclass(frozen=True, kw_only=True)
class RandomAnomaliesParams:
    """The `[realism.ra]` table: ≈5 % noise points uniform in the detection range and ≈5 % blanks (§III-B)."""

    noise_fraction: float = spec("1", "share of valid zones replaced by U(min_m, max_m)", default=0.05, lo=0.0, hi=1.0)
    blank_fraction: float = spec("1", "share of valid zones blanked", default=0.05, lo=0.0, hi=1.0)


@register("ra")
class RandomAnomalies(Component):
    params_class = RandomAnomaliesParams
    order = 30

    def apply(self, state: ZoneState, ctx: SimContext, rng: np.random.Generator) -> None:
        p = self.params
        rl = ctx.profile.range
        u = rng.random(state.n_zones)
        noisy_value = rng.uniform(rl.min_m, rl.max_m, size=state.n_zones)
        noise = state.valid & (u < p.noise_fraction)
        blank = state.valid & (u >= p.noise_fraction) & (u < p.noise_fraction + p.blank_fraction)
        state.set_range(noise, noisy_value, L.RANDOM_NOISE)
        state.invalidate(blank, L.RANDOM_BLANK)  # a dropped point: the histogram keeps its peak
        redraw_histograms(state, noise, ctx.profile, rng)
