"""The MIPI 2022 RGB+ToF depth completion challenge's spot simulation (Sun et al., "MIPI 2022
Challenge on RGB+ToF Depth Completion: Dataset and Report", ECCV Workshops 2022;
docs/BASELINES.md §3), re-implemented after the challenge's public baseline data loader
(github.com/ZHUQINGPENG/MIPI2022-RGB-ToF-depth-completion: `dataload/dataload.py`,
`DataLoad.get_sparse_depth_grid` and `DataLoad.__getitem__`; defaults from `config.py`). Our own
code; none of theirs is copied.

What the loader does, on a 256×256 crop of an image resized to 288 px height:

* a staggered grid of spots (every other row offset by half a stride) at a fixed position in the
  crop; stride 5 or 6 px (`randint(5, 7)`);
* a pincushion distortion r_d = r_u + k·r_u³, k ~ U(1e-5, 5e-5), with r in *pixels of the crop*
  about a distortion centre at the crop centre ± U(-25, 25) px per axis: the ±25 px moves the
  distortion centre, not the grid (16–82 % radial stretch at the crop edge, r = 128 px);
* spot jitter N(0, σ²), σ ~ U(0, 0.3) px, then rounding to whole pixels; spots pushed out of the
  crop are dropped; GT beyond `max_depth` = 10 m reads 0 (no spot);
* depth noise N(0, (d·ρ·noise)²), ρ = clip(N(1, 0.333), 0.01, 3), with `noise` = 0 by default
  (`--noise`, default 0.0): the challenge's spots are exact GT samples unless asked otherwise;
* optionally (`--cut_mask`, off by default) only the spots inside one random rectangle are kept.

Mapping to a profile: one spot per zone (rows × cols, row-major). The frame plays the part of the
crop: one crop pixel is `min(H, W) / 256` frame pixels (the crop's side spans the frame's shorter
side), so distortion radius, centre offset and jitter are in crop pixels as the loader has them.
The stride is measured in the profile's zone pitch instead (U(40/60, 59/60) of min(H/rows, W/cols),
DEPTHOR's 40–59 px at 640×480 for MIPI's pattern), because the profile, not the challenge, fixes how
many spots there are; the grid is centred on the frame and never shifted.
"""

from __future__ import annotations

import numpy as np

from ... import labels as L
from ...frame import Frame
from ...measurement import Measurement
from ...profile import SensorProfile
from . import register
from .common import build_measurement, sample_nearest

__all__ = ["mipi", "spot_grid"]

STRIDE_FRACTION = (40.0 / 60.0, 59.0 / 60.0)
"""Stride as a share of the zone pitch (40–59 px at a 60-px pitch, 640×480)."""
CROP_PX = 256.0
"""Side of the loader's square crop, in the pixels distortion, centre offset and jitter use."""
CENTRE_OFFSET_PX = 25.0  # distortion centre offset, crop pixels
K_RANGE = (1e-5, 5e-5)  # per crop pixel²
JITTER_MAX_PX = 0.3  # crop pixels
MAX_DEPTH_M = 10.0  # the loader's `max_depth`: GT beyond it reads 0
DEPTH_NOISE = 0.0  # the loader's `--noise` default: no depth noise


def spot_grid(rows: int, cols: int, stride_px: float, centre_xy: tuple[float, float]) -> np.ndarray:
    """(rows, cols, 2) staggered spot grid: odd rows shifted right by half a stride, the pattern's
    bounding box centred on `centre_xy`."""
    i, j = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    x = (j + 0.5 * (i % 2)) * stride_px
    y = i * float(stride_px)
    width = (cols - 1 + (0.5 if rows > 1 else 0.0)) * stride_px
    height = (rows - 1) * stride_px
    return np.stack([x - width / 2 + centre_xy[0], y - height / 2 + centre_xy[1]], axis=-1)


def pincushion(uv: np.ndarray, centre: np.ndarray, k: float, unit_px: float) -> np.ndarray:
    """r_d = r_u + k·r_u³ about `centre`, r in units of `unit_px` frame pixels (one crop pixel)."""
    rel = (uv - centre) / unit_px
    r2 = (rel**2).sum(axis=-1, keepdims=True)
    return centre + rel * (1.0 + k * r2) * unit_px


@register("mipi")
def mipi(frame: Frame, profile: SensorProfile, rng: np.random.Generator, *, keep_histogram: bool = True,
         keep_rectangle: bool = False, depth_noise: float = DEPTH_NOISE) -> Measurement:
    """MIPI-style spots on the profile's zone grid; `keep_histogram` is ignored (no histogram).

    Args:
        keep_rectangle: keep only the spots inside one random rectangle (sides U(0.5, 1) of the
            image, random position); the others are missing with label OUTSIDE_FOV.
        depth_noise: the loader's `--noise` (σ = d·ρ·depth_noise); 0 (its default) reads exact GT.
    """
    if not depth_noise >= 0:
        raise ValueError(f"depth_noise: expected a non-negative factor, got {depth_noise!r}")
    rows, cols = profile.rows, profile.cols
    h, w = frame.shape
    unit = min(h, w) / CROP_PX  # frame pixels per crop pixel
    pitch = min(h / rows, w / cols)
    stride = pitch * rng.uniform(*STRIDE_FRACTION)
    offset = rng.uniform(-1.0, 1.0, 2) * CENTRE_OFFSET_PX * unit
    k = rng.uniform(*K_RANGE)
    jitter = rng.uniform(0.0, JITTER_MAX_PX) * unit
    rho = float(np.clip(rng.normal(1.0, 0.333), 0.01, 3.0))
    image_centre = np.array([(w - 1) / 2, (h - 1) / 2])
    uv = spot_grid(rows, cols, stride, (image_centre[0], image_centre[1]))  # fixed: never shifted
    uv = pincushion(uv, image_centre + offset, k, unit)
    uv = np.round(uv + rng.normal(0.0, 1.0, uv.shape) * jitter)  # whole pixels, as the loader
    read, inside = sample_nearest(frame.depth, uv)
    read = read.astype(np.float64)
    gt = np.where(read > MAX_DEPTH_M, 0.0, read)  # the loader zeroes GT beyond max_depth
    sigma = gt * rho * depth_noise
    depth = np.maximum(gt + rng.normal(0.0, 1.0, gt.shape) * sigma, 0.0) if depth_noise > 0 else gt
    valid = inside & (gt > 0) & (depth > 0)
    if keep_rectangle:
        size = rng.uniform(0.5, 1.0, 2) * (w, h)
        x0 = rng.uniform(0.0, w - size[0])
        y0 = rng.uniform(0.0, h - size[1])
        in_rect = (uv[..., 0] >= x0) & (uv[..., 0] < x0 + size[0]) & (uv[..., 1] >= y0) & (uv[..., 1] < y0 + size[1])
        valid &= in_rect
    label = np.where(valid, L.ACCURATE, L.OUTSIDE_FOV).astype(np.uint8)
    label[~valid & inside & (read > MAX_DEPTH_M)] = L.OUT_OF_RANGE
    return build_measurement(frame, profile, depth_m=depth, valid=valid, label=label, uv=uv,
                             sigma_m=sigma if depth_noise > 0 else None)
