"""Data pre-processing that a public simulation's authors applied to the ground truth itself.

Some baselines change the frame, not only the zones: DEPTHOR halves far Hypersim depth maps and
clamps them before simulating (`depthor.hypersim_preprocess`). The model must then train against
that same depth, so `prepare_frame` is applied by generation (`dtofsim.generate.job.write_shard`)
and by online re-simulation (`dtofsim.data.ShardDataset`) before `simulate`; the shard stores the
prepared ground truth next to zones simulated from it.
"""

from __future__ import annotations

from collections.abc import Callable

from ...frame import Frame

__all__ = ["FRAME_PREP", "prepare_frame", "register_prep"]

FRAME_PREP: dict[str, Callable[[Frame], Frame]] = {}
"""Preset name → Frame → Frame pre-processing (presets without an entry use the frame as is)."""


def register_prep(name: str) -> Callable[[Callable[[Frame], Frame]], Callable[[Frame], Frame]]:
    def deco(fn: Callable[[Frame], Frame]) -> Callable[[Frame], Frame]:
        FRAME_PREP[name] = fn
        return fn

    return deco


def prepare_frame(preset: str, frame: Frame) -> Frame:
    """`frame` as the preset's simulation and its stored ground truth use it."""
    from . import BASELINES

    _ = preset in BASELINES  # imports every baseline module, which registers its pre-processing
    prep = FRAME_PREP.get(preset)
    return frame if prep is None else prep(frame)
