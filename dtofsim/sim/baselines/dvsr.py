"""DVSR's dToF simulation (Sun et al., "Consistent Direct Time-of-Flight Video Depth
Super-Resolution", CVPR 2023, §3 / supplementary; docs/BASELINES.md §4), re-implemented from the
paper's description.

The image is split into blocks (16×16 px at 640×480 → 40×30 zones). Each zone's histogram has
1024 bins over normalised depth; every pixel adds weight = albedo / (1e-3 + d²), with the mean of
RGB standing in for albedo, and the zone reports the centre of the heaviest bin. There is no
Poisson noise, ambient light or pulse shape in this model (HVSR's extra peaks and CDF are not
reproduced).

Mapping to a profile: the image is split into rows × cols blocks of ⌊H/rows⌋ × ⌊W/cols⌋ px,
centred (remainder pixels unused). Depth is planar and normalised by `range.max_m`; pixels beyond
it fall outside the histogram.
"""

from __future__ import annotations

import numpy as np

from ... import labels as L
from ...frame import Frame
from ...measurement import Measurement
from ...profile import SensorProfile
from . import register
from .common import block_centres, build_measurement, pixel_zone_map

__all__ = ["dvsr"]

BINS = 1024
EPS_M2 = 1e-3


@register("dvsr")
def dvsr(frame: Frame, profile: SensorProfile, rng: np.random.Generator, *,
         keep_histogram: bool = True, bins: int = BINS) -> Measurement:
    """DVSR-style measurement on the profile's zone grid (deterministic: `rng` is unused).

    keep_histogram: keep the weighted (rows, cols, bins) histogram (float32; 4.9 MB a frame at
    30 × 40 × 1024); pass False when writing shards at scale.
    """
    del rng  # the model has no random part
    rows, cols = profile.rows, profile.cols
    h, w = frame.shape
    block = (h // rows, w // cols)
    zone = pixel_zone_map(frame.shape, rows, cols, block).ravel()
    d = frame.depth.ravel().astype(np.float64)
    albedo = frame.rgb.reshape(-1, 3).mean(axis=1) / 255.0
    nzones = rows * cols
    in_block = zone >= 0
    has_gt = np.bincount(zone[in_block], weights=(d[in_block] > 0), minlength=nzones) > 0
    idx = np.floor(d / profile.range.max_m * bins).astype(np.int64)
    ok = in_block & (d > 0) & (idx < bins)
    in_range = np.bincount(zone[ok], minlength=nzones) > 0
    weight = albedo[ok] / (EPS_M2 + d[ok] ** 2)
    hist = np.bincount(zone[ok] * bins + idx[ok], weights=weight, minlength=nzones * bins).reshape(nzones, bins)
    peak = np.argmax(hist, axis=1)
    valid = hist[np.arange(nzones), peak] > 0
    depth = (peak + 0.5) * profile.range.max_m / bins
    label = np.zeros(nzones, np.uint8)
    label[~valid] = L.LOW_SIGNAL  # only black pixels in range: no weight
    label[~valid & ~in_range] = L.OUT_OF_RANGE
    label[~valid & ~has_gt] = L.OUTSIDE_FOV
    uv = block_centres(frame.shape, rows, cols, block).reshape(-1, 2)
    return build_measurement(frame, profile, depth_m=depth, valid=valid, label=label, uv=uv,
                             histogram=hist if keep_histogram else None)
