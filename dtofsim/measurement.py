"""`Measurement`: what a dToF sensor reports for one frame, one value per zone.

Zone arrays are (rows, cols) in the sensor's row-major zone order. `depth` is planar depth of the
primary return expressed in the RGB camera (what completion consumes); `range` is the sensor's
own distance (what the device reports: radial, or perpendicular per `range.reports`); `uv` is
where the return projects in the RGB image.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .frame import nearest_pixel
from .labels import wrong_value_mask

__all__ = ["Measurement", "sparse_map"]


def sparse_map(depth: np.ndarray, valid: np.ndarray, uv: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Splat zone depths to the nearest RGB pixel (pixel centres at integer coordinates): (H, W) float32, 0 where no point.

    Where two zones land on the same pixel, the nearer one wins (it occludes the other).
    """
    h, w = shape
    out = np.zeros((h, w), np.float32)
    d = np.asarray(depth, np.float32).reshape(-1)
    ok = np.asarray(valid, bool).reshape(-1) & np.isfinite(d) & (d > 0)
    x, y, inside = nearest_pixel(np.asarray(uv, np.float32).reshape(-1, 2), (h, w))
    ok &= inside
    if not ok.any():
        return out
    x, y, d = x[ok], y[ok], d[ok]
    order = np.argsort(-d, kind="stable")  # far first, so near overwrites
    out[y[order], x[order]] = d[order]
    return out


@dataclass(eq=False)
class Measurement:
    """One simulated (or real) dToF frame; see the module docstring for the conventions.

    Attributes:
        depth: (R, C) float32 planar depth in the RGB camera, metres, NaN where no return.
        range: (R, C) float32 distance the sensor reports, metres, NaN where no return: radial, or
            perpendicular to the sensor where the profile's `range.reports` says so (physics presets).
        valid: (R, C) bool, a return is reported.
        label: (R, C) uint8 codes of `dtofsim.LABELS`; 0 = accurate.
        uv: (R, C, 2) float32 pixel (x, y) in the RGB image of each zone's point.
        sigma: (R, C) float32 range uncertainty in metres (NaN where no return).
        signal: (R, C) float32 peak signal counts; ambient: (R, C) float32 ambient counts per bin.
        targets: (R, C, K) float32 ranges of further returns, NaN where none.
        histogram: (R, C, B) float32 photon counts, or None when not kept.
        image_shape: (H, W) of the RGB image the points project into.
        config: readable text of what produced this measurement (preset, components, seed).
        conditions: the sequence's conditions the physics ran under (`dtofsim.sim.conditions`;
            None for the `ideal` and baseline presets and for real data).
    """

    depth: np.ndarray
    range: np.ndarray
    valid: np.ndarray
    label: np.ndarray
    uv: np.ndarray
    sigma: np.ndarray
    signal: np.ndarray
    ambient: np.ndarray
    targets: np.ndarray
    image_shape: tuple[int, int]
    histogram: np.ndarray | None = None
    config: str = field(default="", repr=False)
    conditions: Any = field(default=None, repr=False)

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols) of the zone grid."""
        return tuple(self.depth.shape)

    @property
    def wrong(self) -> np.ndarray:
        """(R, C) bool: reported but wrong (the anomaly detector's positives)."""
        return wrong_value_mask(self.valid, self.label)

    def sparse_map(self) -> np.ndarray:
        """(H, W) float32 sparse depth map at RGB resolution for completion, 0 where no point."""
        return sparse_map(self.depth, self.valid, self.uv, self.image_shape)

    def points(self) -> tuple[np.ndarray, np.ndarray]:
        """Valid points as (N,) planar depths and (N, 2) pixel coordinates, zone order."""
        v = self.valid & np.isfinite(self.depth)
        return self.depth[v], self.uv[v]
