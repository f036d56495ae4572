"""`ZoneState`: the mutable per-zone working record that physics fills and components edit.

Arrays are flat over zones (Z = rows·cols, row-major). It carries the per-sub-ray ground truth
(ranges, weights, materials) so that components can label what they change, and is turned into
a `Measurement` once all stages have run.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..frame import Frame
from .geometry import ZoneRays

if TYPE_CHECKING:
    from ..profile import SensorProfile

__all__ = ["SimContext", "ZoneState"]


@dataclass
class SimContext:
    """What every stage may read: the frame, profile, nominal ray bundle and the extrinsics
    (`rotation`, `translation_m`) used to project returns into the RGB image."""

    frame: Frame
    profile: SensorProfile
    rays: ZoneRays
    rotation: np.ndarray
    translation_m: np.ndarray
    physics_multipath: bool = False  # transient physics: mirrors/glass already act physically

    @property
    def zone_pitch_px(self) -> float:
        """Zone pitch in RGB pixels at the image centre (mean of both axes)."""
        k = self.frame.intrinsics
        px = k[0, 0] * np.tan(np.deg2rad(self.rays.pitch_deg[0]))
        py = k[1, 1] * np.tan(np.deg2rad(self.rays.pitch_deg[1]))
        return float(0.5 * (px + py))


@dataclass
class ZoneState:
    """Per-zone values (Z,) plus per-sample ground truth (Z, S)."""

    range_m: np.ndarray
    valid: np.ndarray
    label: np.ndarray
    sigma_m: np.ndarray
    signal: np.ndarray
    ambient: np.ndarray
    targets_m: np.ndarray
    histogram: np.ndarray | None
    sample_range_m: np.ndarray  # (Z, S) GT radial distance of each sub-ray, NaN = no GT
    sample_weight: np.ndarray  # (Z, S) relative return energy ρ·cosθ/r²
    sample_material: np.ndarray | None  # (Z, S) uint8 material codes, or None
    depth_m: np.ndarray | None = None  # (Z,) planar depth in the RGB camera, after projection
    uv: np.ndarray | None = None  # (Z, 2) pixel (x, y)

    @property
    def n_zones(self) -> int:
        return int(self.range_m.shape[0])

    def invalidate(self, mask: np.ndarray, label: int) -> None:
        """Drop the returns under `mask` and record why: no range, σ, signal or target remains
        (a lost zone must not carry the truth the sensor never reported)."""
        if not np.any(mask):  # most rules reject nothing in most frames
            return
        self.valid = self.valid & ~mask
        self.label = np.where(mask, np.uint8(label), self.label).astype(np.uint8)
        for name in ("range_m", "sigma_m", "signal"):
            setattr(self, name, np.where(mask, np.nan, getattr(self, name)))
        self.targets_m = np.where(np.asarray(mask)[:, None], np.nan, self.targets_m)
        if self.depth_m is not None:
            self.depth_m = np.where(mask, np.nan, self.depth_m)

    def set_range(self, mask: np.ndarray, range_m: np.ndarray, label: int) -> None:
        """Replace the primary range under `mask` with a wrong value and record why; the primary
        target becomes that value and the only one (σ and signal stay those of the return that was
        measured)."""
        if not np.any(mask):
            return
        self.range_m = np.where(mask, range_m, self.range_m)
        self.targets_m = np.where(np.asarray(mask)[:, None], np.nan, self.targets_m)
        self.targets_m[:, 0] = np.where(mask, self.range_m, self.targets_m[:, 0])
        self.label = np.where(mask, np.uint8(label), self.label).astype(np.uint8)

    def material_fraction(self, code: int) -> np.ndarray:
        """(Z,) share of a zone's GT-hitting sub-rays that see material `code` (0 if unknown)."""
        if self.sample_material is None:
            return np.zeros(self.n_zones)
        hit = np.isfinite(self.sample_range_m)
        n = np.maximum(hit.sum(axis=1), 1)
        return ((self.sample_material == code) & hit).sum(axis=1) / n
