"""`ce`, calibration error (DEPTHOR++ §III-B): after projection, points beyond a random GT-depth
percentile (the background) shift together by 0–2 zone pitches, while the foreground projects
precisely. Optional physical mode: the extrinsics used for projection are perturbed, so the
parallax of each point follows from its depth."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ... import labels as L
from ...fields import check_ordered_pairs, spec
from ...frame import nearest_pixel
from ..geometry import rotation_matrix
from .base import Component, Stage, register

if TYPE_CHECKING:
    from ..state import SimContext, ZoneState

REL_TOLERANCE = 0.05
"""A moved point is labelled wrong when its depth differs from the GT at its new pixel by more
than this fraction (or the GT there is unknown)."""


def gt_at(depth: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """GT planar depth at the nearest pixel of each (x, y); 0 outside the image."""
    x, y, inside = nearest_pixel(uv, depth.shape)
    return np.where(inside, depth[y, x], 0.0)


def label_moved(state: ZoneState, ctx: SimContext, moved: np.ndarray) -> None:
    """Label moved, otherwise-accurate points whose value disagrees with the GT where they land."""
    assert state.uv is not None and state.depth_m is not None  # set by the projection (PROJECTED stage)
    gt_new = gt_at(ctx.frame.depth, state.uv)
    with np.errstate(invalid="ignore", divide="ignore"):
        bad = ~(np.abs(state.depth_m - gt_new) <= REL_TOLERANCE * gt_new)
    hit = moved & state.valid & (state.label == L.ACCURATE) & bad
    state.label = np.where(hit, np.uint8(L.CALIBRATION_SHIFT), state.label).astype(np.uint8)


@dataclass(frozen=True, kw_only=True)
class MiscalibrationParams:
    """The `[realism.ce]` table: background points shifted after projection (§III-B); optional physical extrinsic error."""

    percentile_range: tuple[float, float] = spec("%", "GT depth percentile that separates background, drawn uniformly", default=(20.0, 40.0), length=2, lo=0.0, hi=100.0)
    max_shift_zones: float = spec("zone pitch", "background shift magnitude, uniform in [0, max]", default=2.0, lo=0.0, hi=10.0)
    physical: bool = spec("-", "also perturb the extrinsics used for projection (parallax follows from geometry)", default=False)
    max_rotation_error_deg: float = spec("deg", "physical mode: rotation error bound per axis", default=1.0, lo=0.0, hi=10.0)
    max_translation_error_m: float = spec("m", "physical mode: translation error bound per axis", default=0.01, lo=0.0, hi=0.5)


@register("ce")
class Miscalibration(Component):
    params_class = MiscalibrationParams
    stage = Stage.PROJECTED

    @classmethod
    def check(cls, params: MiscalibrationParams, where: str) -> None:
        check_ordered_pairs(where, "realism.ce.", params, ("percentile_range",))

    def perturb_extrinsics(self, ctx: SimContext, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray] | None:
        p = self.params
        rot_err = rng.uniform(-p.max_rotation_error_deg, p.max_rotation_error_deg, size=3)
        t_err = rng.uniform(-p.max_translation_error_m, p.max_translation_error_m, size=3)
        if not p.physical:
            return None
        return rotation_matrix(rot_err) @ ctx.rotation, ctx.translation_m + t_err

    def apply(self, state: ZoneState, ctx: SimContext, rng: np.random.Generator) -> None:
        p = self.params
        assert state.uv is not None and state.depth_m is not None
        pct = rng.uniform(*p.percentile_range)
        angle = rng.uniform(0.0, 2.0 * np.pi)
        mag = rng.uniform(0.0, p.max_shift_zones) * ctx.zone_pitch_px
        gt = ctx.frame.depth[::8, ::8]  # a percentile needs no full-resolution sort
        gt = gt[gt > 0]
        moved = np.zeros(state.n_zones, bool)
        if p.physical:
            moved |= state.valid
        if gt.size:
            kth = min(int(round(pct / 100.0 * (gt.size - 1))), gt.size - 1)
            thr = np.partition(gt, kth)[kth]  # nearest-rank percentile
            background = state.valid & (state.depth_m > thr)
            state.uv = np.where(background[:, None], state.uv + mag * np.array([np.cos(angle), np.sin(angle)]), state.uv)
            moved |= background
        label_moved(state, ctx, moved)
