"""Conditions of a sequence: what varies between captures of one device, drawn once per sequence.

A real capture is one sample of a sensor's conditions (docs/PHYSICS.md §16): the photon budget
(target reflectance, cover glass, temperature), the ambient light, the noise floor and the bias
change from capture to capture, and the sensor moves between frames. The profile's
`[conditions]` section gives each a distribution; every frame of a sequence (a job's run of
`sequence_length` consecutive frames, sequence = frame index // sequence_length) shares one draw
from its own generator, a child of `SeedSequence([seed, sequence])` with a fixed spawn key, so the
draw depends only on the root seed and the sequence, never on which worker simulates which frame,
and never changes the random draws of any other stage. With every width 0 the draw is the
nominal condition and the simulation is exactly what it was without conditions.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from ..seeds import conditions_rng

if TYPE_CHECKING:
    from ..profile import SensorProfile

__all__ = ["CONDITION_FIELDS", "Conditions", "apply_noise", "draw_conditions", "sequence_of"]

@dataclass(frozen=True)
class Conditions:
    """One sequence's draw (or a caller's choice): multipliers and offsets on the profile.

    signal_scale: photon-budget multiplier (signal_at_1m·signal_scale).
    ambient_scale: ambient multiplier (ambient_per_bin·ambient_scale; dark counts unchanged).
    noise_floor_m: the sequence's noise.floor_m (None: the profile's).
    bias_m: offset added to noise.bias_m.
    motion_m: the sensor's displacement along its axis since the previous frame (> 0 towards the
        scene), what firmware.consecutive's previous frame saw.
    sequence: the sequence id the draw belongs to (−1 when given by a caller).
    """

    signal_scale: float = 1.0
    ambient_scale: float = 1.0
    noise_floor_m: float | None = None
    bias_m: float = 0.0
    motion_m: float = 0.0
    sequence: int = -1

    @property
    def nominal(self) -> bool:
        """True when these conditions change nothing (the profile's own values)."""
        return (self.signal_scale == 1.0 and self.ambient_scale == 1.0 and self.noise_floor_m is None
                and self.bias_m == 0.0 and self.motion_m == 0.0)

    def resolved(self, profile: SensorProfile) -> Conditions:
        """The same conditions with the noise floor in metres (what a shard records)."""
        if self.noise_floor_m is not None:
            return self
        return dataclasses.replace(self, noise_floor_m=float(profile.noise.floor_m))

    def as_record(self) -> dict[str, float | int]:
        """The shard's per-frame `sequence_id` and `cond_*` values (docs/SHARDS.md)."""
        return {"sequence_id": int(self.sequence), "cond_signal_scale": float(self.signal_scale),
                "cond_ambient_scale": float(self.ambient_scale),
                "cond_noise_floor_m": float("nan") if self.noise_floor_m is None else float(self.noise_floor_m),
                "cond_bias_m": float(self.bias_m), "cond_motion_m": float(self.motion_m)}


CONDITION_FIELDS = ("sequence_id", "cond_signal_scale", "cond_ambient_scale", "cond_noise_floor_m", "cond_bias_m",
                    "cond_motion_m")
"""Shard datasets of `Conditions.as_record`, in order (docs/SHARDS.md)."""


def sequence_of(sample_id: int, profile: SensorProfile) -> int:
    """The sequence a frame belongs to: frame index // conditions.sequence_length."""
    return int(sample_id) // int(profile.conditions.sequence_length)


def _spread(profile: SensorProfile) -> bool:
    c = profile.conditions
    return bool(c.signal_log_sigma or c.ambient_log_sigma or c.floor_sigma_m or c.bias_sigma_m
                or c.motion_m != (0.0, 0.0) or c.signal_range[0] > 1.0 or c.signal_range[1] < 1.0
                or c.ambient_range[0] > 1.0 or c.ambient_range[1] < 1.0)


def draw_conditions(profile: SensorProfile, seed: int, sample_id: int) -> Conditions:
    """The conditions of frame `sample_id`'s sequence, drawn from the profile's `[conditions]`.

    Always five draws in a fixed order (four standard normals, one uniform), so widening one
    distribution never changes the draws of another; a profile whose distributions have no width
    gives the nominal `Conditions()` without drawing."""
    return _sequence_conditions(profile, int(seed), sequence_of(sample_id, profile))


@lru_cache(maxsize=64)
def _sequence_conditions(profile: SensorProfile, seed: int, seq: int) -> Conditions:
    """One sequence's draw, made once: every frame of the sequence asks for it (a frozen record)."""
    if not _spread(profile):
        return Conditions(sequence=seq)
    c = profile.conditions
    rng = conditions_rng(seed, seq)
    z = rng.standard_normal(4)
    u = float(rng.random())
    signal = float(np.clip(math.exp(c.signal_log_sigma * z[0]), *c.signal_range))
    ambient = float(np.clip(math.exp(c.ambient_log_sigma * z[1]), *c.ambient_range))
    floor = None
    if c.floor_sigma_m > 0:
        floor = float(np.clip(profile.noise.floor_m + c.floor_sigma_m * z[2], *c.floor_range_m))
    bias = float(np.clip(c.bias_sigma_m * z[3], *c.bias_range_m)) if c.bias_sigma_m > 0 else 0.0
    lo, hi = c.motion_m
    return Conditions(signal_scale=signal, ambient_scale=ambient, noise_floor_m=floor, bias_m=bias,
                      motion_m=float(lo + (hi - lo) * u), sequence=seq)


def apply_noise(profile: SensorProfile, cond: Conditions | None) -> SensorProfile:
    """`profile` with the sequence's noise floor and bias in `[noise]` (the same object when the
    conditions leave the noise alone)."""
    if cond is None or (cond.noise_floor_m is None and cond.bias_m == 0.0):
        return profile
    n = profile.noise
    noise = dataclasses.replace(n, floor_m=n.floor_m if cond.noise_floor_m is None else cond.noise_floor_m,
                                bias_m=n.bias_m + cond.bias_m)
    return dataclasses.replace(profile, noise=noise)
