"""Data pre-processing that a public simulation's authors applied to the ground truth itself.

Some baselines change the frame, not only the zones: DEPTHOR halves far Hypersim depth maps and
clamps them before simulating (`depthor.hypersim_preprocess`). The model must then train against
that same depth, so `prepare_frame` is applied by generation (`dtofsim.generate.shard.write_shard`)
and by online re-simulation (`dtofsim.data.ShardDataset`) before `simulate`; the shard stores the
prepared ground truth next to zones simulated from it.
"""

from __future__ import annotations

from collections.abc import Callable

from ...frame import Frame
from ...registry import Registry

__all__ = ["FRAME_PREP", "prepare_frame", "register_prep"]

FRAME_PREP: Registry[Callable[[Frame], Frame]] = Registry("frame preparation", package="dtofsim.sim.baselines")
"""Preset name → Frame → Frame pre-processing (presets without an entry use the frame as is); the
baseline modules, which register theirs beside their simulation, load on first lookup."""

register_prep = FRAME_PREP.register


def prepare_frame(preset: str, frame: Frame) -> Frame:
    """`frame` as the preset's simulation and its stored ground truth use it."""
    return FRAME_PREP[preset](frame) if preset in FRAME_PREP else frame
