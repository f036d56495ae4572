"""`sr`, specific regions (DEPTHOR++ §III-B): irregular masks, each an absence (no return) or an
error (wrong value); where the frame has material masks they drive the regions physically:
mirror → multipath (the reflected path is longer), transparent → loss or the surface behind,
dark → loss."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from ... import labels as L
from ...fields import check_ordered_pairs, spec
from ...materials import MATERIALS
from ..firmware import redraw_histograms
from .base import Component, register

if TYPE_CHECKING:
    from ..state import SimContext, ZoneState


@lru_cache(maxsize=16)
def _zone_centres(rows: int, cols: int) -> tuple[np.ndarray, np.ndarray]:
    y, x = np.mgrid[0:rows, 0:cols]
    return (x + 0.5).reshape(-1), (y + 0.5).reshape(-1)


def irregular_mask(rows: int, cols: int, centre: np.ndarray, radius: float,
                   harmonics: np.ndarray, phases: np.ndarray) -> np.ndarray:
    """(rows·cols,) bool star-shaped blob: r(θ) = r0·(1 + Σ_k a_k cos(kθ + φ_k)), k = 2, 3, …"""
    x, y = _zone_centres(rows, cols)
    dx = x - centre[0]
    dy = y - centre[1]
    theta = np.arctan2(dy, dx)
    k = np.arange(2, 2 + len(harmonics))
    wobble = 1.0 + (harmonics[None, :] * np.cos(k[None, :] * theta[:, None] + phases[None, :])).sum(axis=1)
    return np.hypot(dx, dy) <= radius * np.maximum(wobble, 0.2)


@dataclass(frozen=True, kw_only=True)
class SpecificRegionsParams:
    """The `[realism.sr]` table: irregular masks that are absences or errors; materials drive them where known (§III-B)."""

    max_regions: int = spec("regions", "random irregular regions per frame (0 … max)", default=3, lo=0, hi=64)
    region_size: tuple[float, float] = spec("1", "region radius range as a fraction of the zone grid's shorter side", default=(0.08, 0.25), length=2, lo=0.0, hi=1.0)
    p_absence: float = spec("1", "probability that a random region is an absence (else an error region)", default=0.5, lo=0.0, hi=1.0)
    error_scale: tuple[float, float] = spec("1", "error region: d·U(a, b) + U(0, offset_m)", default=(0.5, 1.5), length=2, lo=0.0, hi=10.0)
    error_offset_m: float = spec("m", "error region additive offset bound", default=1.0, lo=0.0, hi=100)
    mirror_extra_m: tuple[float, float] = spec("m", "mirror zones read the reflected path: d + U(a, b)", default=(0.3, 2.0), length=2, lo=0.0, hi=100)
    p_transparent_loss: float = spec("1", "transparent zones: probability of loss (else the surface behind, d + U(mirror_extra_m))", default=0.5, lo=0.0, hi=1.0)
    p_dark_loss: float = spec("1", "dark-material zones: probability of loss", default=0.8, lo=0.0, hi=1.0)
    min_material_fraction: float = spec("1", "zone counts as mirror/glass/dark when at least this share of its iFoV is", default=0.3, lo=0.0, hi=1.0)


@register("sr")
class SpecificRegions(Component):
    params_class = SpecificRegionsParams
    order = 10

    @classmethod
    def check(cls, params: SpecificRegionsParams, where: str) -> None:
        check_ordered_pairs(where, "realism.sr.", params, ("region_size", "error_scale", "mirror_extra_m"))

    def apply(self, state: ZoneState, ctx: SimContext, rng: np.random.Generator) -> None:
        p: SpecificRegionsParams = self.params
        rows, cols = ctx.profile.rows, ctx.profile.cols
        rl = ctx.profile.range
        z = state.n_zones
        # Material-driven regions (skipped on the transient path, where they arise physically).
        u_mat = rng.random(z)
        lost = np.zeros(z, bool)  # zones whose light never came back: no peak in the histogram
        changed = np.zeros(z, bool)  # zones given a wrong value: its peak in the histogram
        # The reflected scene is coherent: one extra path length per frame, varying a little
        # from zone to zone (a virtual image behind the mirror), not independent noise.
        extra = rng.uniform(*p.mirror_extra_m) * (1.0 + 0.05 * rng.standard_normal(z))
        if state.sample_material is not None and not ctx.physics_multipath:
            free = state.valid & (state.label == L.ACCURATE)
            frac = p.min_material_fraction
            mirror = free & (state.material_fraction(MATERIALS["mirror"]) >= frac)
            lost |= _set_or_drop(state, mirror, state.range_m + extra, L.MULTIPATH, rl.min_m, rl.max_m)
            glass = free & ~mirror & (state.material_fraction(MATERIALS["transparent"]) >= frac)
            state.invalidate(glass & (u_mat < p.p_transparent_loss), L.REGION_ABSENCE)
            behind = glass & (u_mat >= p.p_transparent_loss)
            lost |= _set_or_drop(state, behind, state.range_m + extra, L.TRANSPARENT, rl.min_m, rl.max_m)
            dark = free & ~mirror & ~glass & (state.material_fraction(MATERIALS["dark"]) >= frac)
            state.invalidate(dark & (u_mat < p.p_dark_loss), L.REGION_ABSENCE)
            lost |= (glass & (u_mat < p.p_transparent_loss)) | (dark & (u_mat < p.p_dark_loss))
            changed |= mirror | behind
        # Random irregular regions.
        n = int(rng.integers(0, p.max_regions + 1))
        short = min(rows, cols)
        for _ in range(n):  # a handful of regions per frame, each vectorised over zones
            centre = rng.random(2) * (cols, rows)  # = rng.uniform([0, 0], [cols, rows]), the same draws, at a third of the cost
            radius = rng.uniform(*p.region_size) * short
            harm = rng.uniform(-0.3, 0.3, size=3)
            phase = rng.uniform(0, 2 * np.pi, size=3)
            absent = rng.random() < p.p_absence
            scale = rng.uniform(*p.error_scale, size=z)
            offset = rng.uniform(0.0, p.error_offset_m, size=z)
            mask = irregular_mask(rows, cols, centre, max(radius, 0.5), harm, phase) & state.valid
            if absent:
                state.invalidate(mask, L.REGION_ABSENCE)
                lost |= mask
            else:
                lost |= _set_or_drop(state, mask, state.range_m * scale + offset, L.REGION_ERROR, rl.min_m, rl.max_m)
                changed |= mask
        redraw_histograms(state, lost | (changed & state.valid), ctx.profile, rng)


def _set_or_drop(state: ZoneState, mask: np.ndarray, wrong_m: np.ndarray, label: int, lo_m: float,
                 hi_m: float) -> np.ndarray:
    """Give `mask` zones the wrong value `wrong_m`; one outside [lo_m, hi_m] is not reported
    (beyond the reception window), never clipped onto the limit. Returns the zones dropped."""
    inside = (wrong_m >= lo_m) & (wrong_m <= hi_m)
    state.set_range(mask & inside, wrong_m, label)
    out = mask & ~inside
    state.invalidate(out, L.OUT_OF_RANGE)
    return out
