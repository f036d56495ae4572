"""`ra`, random anomalies (DEPTHOR++ §III-B): about 5 % of the reported points get a random depth
uniform in the theoretical detection range, and about 5 % are blanked."""

from __future__ import annotations

import numpy as np

from ... import labels as L
from ..state import SimContext, ZoneState
from .base import Component, register


@register("ra")
class RandomAnomalies(Component):
    order = 30

    def apply(self, state: ZoneState, ctx: SimContext, rng: np.random.Generator) -> None:
        p = self.params
        rl = ctx.profile.range
        u = rng.random(state.n_zones)
        noisy_value = rng.uniform(rl.min_m, rl.max_m, size=state.n_zones)
        noise = state.valid & (u < p.noise_fraction)
        blank = state.valid & (u >= p.noise_fraction) & (u < p.noise_fraction + p.blank_fraction)
        state.set_range(noise, noisy_value, L.RANDOM_NOISE)
        state.invalidate(blank, L.RANDOM_BLANK)
