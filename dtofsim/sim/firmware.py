"""What the device itself decides and reports (`[firmware]` and `range.reports` of the profile).

- Validity rules: the firmware rejects returns that its detection test passed but that are too
  noisy (ST VL53L5CX status 3, σ above a limit) or inconsistent over time (status 10: a target
  with none at the previous range; UM2884). They become "missing" with the histogram kept: the
  light was there, the firmware chose not to report it.
- Reported values: a zone that the sensor lost stores no target, σ or signal; a zone with a
  wrong value stores that value as its target, and its histogram carries that value's peak, so
  nothing downstream (targets, σ, histograms in shards) reads the truth the sensor never had.
- Convention: `radial` reports the distance along the zone's centre ray; `perpendicular` the
  distance along the sensor axis (radial·cos of the zone angle), as the VL53L5CX does.
See docs/PHYSICS.md, "Range noise and firmware validity".
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .. import labels as L
from .arrays import nan_to

if TYPE_CHECKING:
    from ..profile import SensorProfile
    from .state import SimContext, ZoneState

__all__ = ["apply_validity", "describe_firmware", "redraw_histograms", "to_reported"]


def describe_firmware(profile: SensorProfile) -> str:
    """Readable text of the validity rules and convention, for `describe()`."""
    fw = profile.firmware
    rules = "off" if not fw.enabled else f"max_sigma_m={fw.max_sigma_m:g}, consecutive={fw.consecutive}"
    if fw.enabled and fw.consecutive and fw.max_step_m < 1000.0:
        rules += f", max_step_m={fw.max_step_m:g}"
    if fw.enabled and fw.frame_dropout > 0:
        rules += f", frame_dropout={fw.frame_dropout:g}"
        if fw.frame_dropout_within_m < 1000.0:
            rules += f" within {fw.frame_dropout_within_m:g} m"
    return f"firmware({rules}); reports={profile.range.reports}"


def apply_validity(state: ZoneState, profile: SensorProfile, prev_found: np.ndarray | None = None,
                   prev_range_m: np.ndarray | None = None, dropped: bool = False) -> None:
    """Reject valid primary returns by the firmware's rules (in place; histograms kept).

    `prev_found` (Z,) says whether the previous frame detected a target in each zone (the
    physics counts an independent histogram of the scene as the sensor saw it one frame earlier,
    `conditions.motion_m` further back); with `consecutive`, a return without one is rejected, so
    near the detection threshold a return survives with probability ≈ p², as ST's two-frame rule
    gives. Where `max_step_m` is set, a previous detection farther than that from the current
    range (`prev_range_m`, its strongest bin) does not count either. `dropped`: the device drops
    this whole frame (`frame_dropout`, drawn by the physics): every return becomes missing.
    """
    fw = profile.firmware
    if not fw.enabled:
        return
    noisy = state.valid & (nan_to(state.sigma_m, np.inf) > fw.max_sigma_m)
    if noisy.any():
        state.invalidate(noisy, L.SIGMA_TOO_HIGH)
    if fw.consecutive and prev_found is not None:
        seen = np.asarray(prev_found, bool)
        if prev_range_m is not None and fw.max_step_m < 1000.0:
            with np.errstate(invalid="ignore"):
                seen = seen & (np.abs(np.asarray(prev_range_m) - state.range_m) <= fw.max_step_m + profile.histogram.bin_m)
        lost = state.valid & ~seen
        if lost.any():
            state.invalidate(lost, L.INCONSISTENT)
    if dropped and state.valid.any():
        state.invalidate(state.valid.copy(), L.DROPPED_FRAME)


def redraw_histograms(state: ZoneState, mask: np.ndarray, profile: SensorProfile, rng: np.random.Generator) -> None:
    """Re-count the histograms of `mask` zones as the sensor would have recorded them: ambient
    plus, where the zone is valid, one pulse of its signal at its (possibly wrong) reported
    range; lost zones get ambient only (the light never came back)."""
    if state.histogram is None or not np.any(mask):
        return
    from .peaks import single_return_histogram

    idx = np.nonzero(mask)[0]
    amb = nan_to(state.ambient[idx], 0.0)[:, None]
    sig = np.where(state.valid[idx], nan_to(state.signal[idx], 0.0), 0.0)
    lam = amb + single_return_histogram(state.range_m[idx], sig, profile.histogram)
    state.histogram[idx] = rng.poisson(lam).astype(state.histogram.dtype)


def to_reported(state: ZoneState, ctx: SimContext) -> None:
    """Express range, targets and σ in the device's convention (after projection, which needs
    the radial range along the centre ray)."""
    if ctx.profile.range.reports != "perpendicular":
        return
    cos = np.abs(ctx.rays.centre.reshape(-1, 3)[:, 2])
    state.range_m = state.range_m * cos
    state.sigma_m = state.sigma_m * cos
    state.targets_m = state.targets_m * cos[:, None]
