"""DVSR's dToF simulation (Sun et al., "Consistent Direct Time-of-Flight Video Depth
Super-Resolution", CVPR 2023, §3 / supplementary; docs/BASELINES.md §4), re-implemented after the authors'
public code (github.com/facebookresearch/DVSR: `datasets/dtof_simulator.py`, `DToFSimulator.dtof_hist`
and the "peak" mode of `DToFSimulator.__call__`; depth scaling in `datasets/pipelines.py`,
`LoadDFromFileList._scale_depth`). Our own code; none of theirs is copied.

* Depth is normalised by 10 m and clipped to [0, 1]: a pixel beyond 10 m counts in the last bin
  (`np.clip(d, 0, 10) / 10`), it is not dropped. (The loader's extra ÷2 / ÷4 for sequences whose
  90th percentile lies beyond 20 / 40 m is a per-sequence rescale of outdoor TartanAir, not
  reproduced.)
* The image is split into blocks of `scale` px from the top-left corner (16 px at 640×480 →
  40×30 zones); rows and columns that do not fill a block are unused.
* Each zone's histogram has 1024 bins; a pixel of normalised depth d̂ lands in bin round(d̂·1023)
  with weight albedo / (1e-3 + d̂²), ε = 1e-3 in normalised units, the mean of RGB standing in for
  albedo; pixels without GT (d = 0) weigh 0.
* The zone reports the heaviest bin: depth = argmax / 1023 · 10 m (an empty histogram gives 0,
  i.e. no value). No Poisson noise, ambient light or pulse shape; HVSR's extra peaks and
  compressed CDF (`dtof_mpeak`, `rebin_hist`) are not reproduced.

Mapping to a profile: blocks of ⌊H/rows⌋ × ⌊W/cols⌋ px from the top-left corner. Depth is planar.
"""

from __future__ import annotations

import numpy as np

from ... import labels as L
from ...frame import Frame
from ...measurement import Measurement
from ...profile import SensorProfile
from . import register
from .common import block_centres, build_measurement

__all__ = ["dvsr"]

BINS = 1024
NORM_M = 10.0
"""DVSR's depth normalisation: d̂ = clip(d, 0, 10 m) / 10 m."""
EPS = 1e-3
"""Added to d̂² in the weight, normalised units (1e-3 · 100 m² = 0.1 m² in metres)."""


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
    if min(block) < 1:
        raise ValueError(f"dvsr: a {w}x{h} frame is too small for {rows}x{cols} zones")
    zone = _top_left_zones(frame.shape, rows, cols, block).ravel()
    d = frame.depth.ravel().astype(np.float64)
    albedo = frame.rgb.reshape(-1, 3).mean(axis=1) / 255.0
    nzones = rows * cols
    in_block = zone >= 0
    has_gt = np.bincount(zone[in_block], weights=(d[in_block] > 0), minlength=nzones) > 0
    dn = np.clip(np.nan_to_num(d, nan=0.0, posinf=NORM_M), 0.0, NORM_M) / NORM_M
    idx = np.round(dn * (bins - 1)).astype(np.int64)
    ok = in_block & (d > 0)
    weight = albedo[ok] / (EPS + dn[ok] ** 2)
    hist = np.bincount(zone[ok] * bins + idx[ok], weights=weight, minlength=nzones * bins).reshape(nzones, bins)
    peak = np.argmax(hist, axis=1)
    valid = (hist[np.arange(nzones), peak] > 0) & (peak > 0)  # argmax 0 is DVSR's "no value"
    depth = peak / (bins - 1) * NORM_M
    label = np.zeros(nzones, np.uint8)
    label[~valid] = L.LOW_SIGNAL  # only black pixels (no weight), or the peak in bin 0
    label[~valid & ~has_gt] = L.OUTSIDE_FOV
    uv = (block_centres(frame.shape, rows, cols, block) - _centring(frame.shape, rows, cols, block)).reshape(-1, 2)
    return build_measurement(frame, profile, depth_m=depth, valid=valid, label=label, uv=uv,
                             histogram=hist if keep_histogram else None)


def _centring(shape: tuple[int, int], rows: int, cols: int, block: tuple[int, int]) -> np.ndarray:
    """(x, y) offset of a centred block grid from the top-left one."""
    return np.array([(shape[1] - cols * block[1]) // 2, (shape[0] - rows * block[0]) // 2], np.float32)


def _top_left_zones(shape: tuple[int, int], rows: int, cols: int, block: tuple[int, int]) -> np.ndarray:
    """(H, W) zone index of each pixel for blocks from the top-left corner; -1 outside."""
    h, w = shape
    iy, ix = np.arange(h) // block[0], np.arange(w) // block[1]
    ok = (iy[:, None] < rows) & (ix[None, :] < cols)
    return np.where(ok, iy[:, None] * cols + ix[None, :], -1).astype(np.int64)
