"""Range errors beyond shot noise (`[noise]` of the profile): what makes real sensors noisier.

A real VL53L5CX reads a plane with a robust σ of 16–27 mm from 0.5 to 3.5 m, where Poisson
counting alone gives 1–5 mm (docs/PHYSICS.md, "Range noise and firmware validity"). The rest is timing: TDC
quantisation and jitter (a floor), clock jitter that grows with the time of flight (growth),
drift shared by a frame, and calibration residuals fixed per zone (offset, gain) or per
reflectance (range walk). Each is applied as a shift of the zone's time axis *before* peak
detection, so the histogram carries the same error as the reported range.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from .arrays import nan_to

if TYPE_CHECKING:
    from ..profile import RangeNoise, SensorProfile

__all__ = ["active", "describe_noise", "random_sigma_m", "range_shift_m", "shift_returns", "zone_calibration"]


def active(profile: SensorProfile) -> bool:
    """Whether the profile's `[noise]` does anything (enabled and some term non-zero)."""
    n = profile.noise
    return bool(n.enabled and any((n.floor_m, n.growth, n.frame_drift_m, n.bias_m, n.gain, n.zone_offset_m,
                                   n.zone_gain, n.walk_m)))


def describe_noise(profile: SensorProfile) -> str:
    """Readable text of the noise terms, for `describe()` (shard provenance)."""
    n = profile.noise
    if not active(profile):
        return "noise(off)"
    return (f"noise(floor_m={n.floor_m:g}, growth={n.growth:g}, frame_drift_m={n.frame_drift_m:g}, bias_m={n.bias_m:g}, "
            f"gain={n.gain:g}, zone_offset_m={n.zone_offset_m:g}, zone_gain={n.zone_gain:g}, "
            f"device_seed={n.device_seed}, walk_m={n.walk_m:g})")


@lru_cache(maxsize=64)
def _zone_calibration(n_zones: int, zone_offset_m: float, zone_gain: float, device_seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(np.random.SeedSequence([int(device_seed), n_zones]))
    offset = rng.standard_normal(n_zones) * zone_offset_m
    gain = rng.standard_normal(n_zones) * zone_gain
    offset.setflags(write=False)
    gain.setflags(write=False)
    return offset, gain


def zone_calibration(profile: SensorProfile) -> tuple[np.ndarray, np.ndarray]:
    """(offset_m (Z,), gain (Z,)): the device's fixed per-zone calibration residuals, the same in
    every frame (drawn from `noise.device_seed`, not from the frame's seed)."""
    n = profile.noise
    return _zone_calibration(profile.rows * profile.cols, float(n.zone_offset_m), float(n.zone_gain), int(n.device_seed))


def random_sigma_m(noise: RangeNoise, range_m: np.ndarray) -> np.ndarray:
    """σ of the random part per zone: √(floor² + (growth·r)² + drift²) (what the reported σ adds)."""
    r = nan_to(np.asarray(range_m, np.float64), 0.0)
    return np.sqrt(noise.floor_m**2 + (noise.growth * r) ** 2 + noise.frame_drift_m**2)


def range_shift_m(profile: SensorProfile, range_m: np.ndarray, reflectance: np.ndarray,
                  rng: np.random.Generator) -> np.ndarray:
    """(Z,) range error of each zone in this frame: bias + gain·r + per-zone calibration
    + walk·log2(0.5/ρ) + frame drift + N(0, floor² + (growth·r)²)."""
    n = profile.noise
    r = nan_to(np.asarray(range_m, np.float64), 0.0)
    z = r.shape[0]
    offset, zgain = zone_calibration(profile)
    rho = np.clip(nan_to(np.asarray(reflectance, np.float64), 0.5), 0.01, 1.0)
    shift = n.bias_m + (n.gain + zgain) * r + offset + n.walk_m * np.log2(0.5 / rho)
    drift = rng.standard_normal() * n.frame_drift_m
    jitter = rng.standard_normal(z) * np.sqrt(n.floor_m**2 + (n.growth * r) ** 2)
    return shift + drift + jitter


def shift_returns(returns: np.ndarray, shift_m: np.ndarray, bin_m: float) -> np.ndarray:
    """(Z, B) returns moved later by `shift_m` per zone (fractional bins by linear interpolation;
    energy moved past either end of the histogram is lost, as a real TDC would lose it).

    Output bin j takes (1 − f)·in[j − k] + f·in[j − k − 1] (k, f the whole and fractional bins
    of the shift; in[] is zero outside [0, B)): both terms come from one gather of B + 1 columns
    of the zero-padded input, in[j − k − 1] for j = 0 … B."""
    z, b = returns.shape
    s = np.asarray(shift_m, np.float64) / bin_m
    k = np.floor(s)
    f = (s - k)[:, None]
    k = np.clip(k, -(b + 1), b + 1).astype(np.int64)  # a shift past ±(B + 1) bins leaves nothing either way
    width = 3 * b + 4  # in[i] sits at column i + b + 2, so every i − k − 1 with |k| ≤ B + 1 is a column
    padded = np.zeros((z, width), returns.dtype)
    padded[:, b + 2 : 2 * b + 2] = returns
    col = (np.arange(z) * width + (b + 1) - k)[:, None] + np.arange(b + 1)[None, :]  # flat index of in[j − k − 1]
    g = padded.reshape(-1)[col]
    return (1.0 - f) * g[:, 1:] + f * g[:, :-1]


def centroid_range_m(returns: np.ndarray, bin_m: float) -> np.ndarray:
    """(Z,) energy-weighted mean bin-centre distance of each zone's returns from the histogram's start
    (NaN where a zone has none); less the time offset, its mean range."""
    centres = (np.arange(returns.shape[1]) + 0.5) * bin_m
    tot = returns.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(tot > 0, (returns * centres).sum(axis=1) / tot, math.nan)
