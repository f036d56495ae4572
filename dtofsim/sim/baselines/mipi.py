"""The MIPI 2022 RGB+ToF depth completion challenge's spot simulation (Sun et al., "MIPI 2022
Challenge on RGB+ToF Depth Completion: Dataset and Report", ECCV Workshops 2022;
docs/BASELINES.md §3), re-implemented from the report's description.

A staggered grid of spots (every other row offset by half a stride) is placed on the image with
a random stride and a random centre offset, bent by a pincushion distortion r_d = r_u + k·r_u³,
k ~ U(1e-5, 5e-5), jittered by Gaussian noise of σ ~ U(0, 0.3) px, and each spot reads the GT
depth with noise N(0, d·ρ·0.01), ρ = clip(N(1, 0.333), 0.01, 3). Optionally only the spots inside
one random rectangle are kept. The noise is the sensor model itself, so valid spots carry label 0.

Mapping to a profile: one spot per zone (rows × cols, row-major). The challenge's constants are
quoted for 640×480: stride U(40, 59) px when the zone pitch min(H/rows, W/cols) is 60 px, centre
offset ±25 px, jitter σ ≤ 0.3 px. They scale with the zone pitch (stride, offset) and with the
image height (jitter), so coarse and fine grids keep the same pattern shape.

Distortion units: r_u is the distance from the principal point in *MIPI spot-stride units*, i.e.
pixels at the challenge's 256-px image width divided by its 5.5-px mean stride. k·r_u² then bends
the image corner by 1–4 % whatever the frame's resolution or zone grid.
"""

from __future__ import annotations

import numpy as np

from ... import labels as L
from ...frame import Frame
from ...measurement import Measurement
from ...profile import SensorProfile
from . import register
from .common import build_measurement, ref_scale, sample_nearest

__all__ = ["mipi", "spot_grid"]

STRIDE_FRACTION = (40.0 / 60.0, 59.0 / 60.0)
"""Stride as a share of the zone pitch (40–59 px at a 60-px pitch, 640×480)."""
CENTRE_OFFSET_PX = 25.0  # at a 60-px pitch
K_RANGE = (1e-5, 5e-5)
JITTER_MAX_PX = 0.3  # at 640×480
MIPI_WIDTH_PX, MIPI_STRIDE_PX = 256.0, 5.5


def spot_grid(rows: int, cols: int, stride_px: float, centre_xy: tuple[float, float]) -> np.ndarray:
    """(rows, cols, 2) staggered spot grid: odd rows shifted right by half a stride, the pattern's
    bounding box centred on `centre_xy`."""
    i, j = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    x = (j + 0.5 * (i % 2)) * stride_px
    y = i * float(stride_px)
    width = (cols - 1 + (0.5 if rows > 1 else 0.0)) * stride_px
    height = (rows - 1) * stride_px
    return np.stack([x - width / 2 + centre_xy[0], y - height / 2 + centre_xy[1]], axis=-1)


def pincushion(uv: np.ndarray, principal: np.ndarray, k: float, unit_px: float) -> np.ndarray:
    """r_d = r_u + k·r_u³ about the principal point, r in units of `unit_px`."""
    rel = (uv - principal) / unit_px
    r2 = (rel**2).sum(axis=-1, keepdims=True)
    return principal + rel * (1.0 + k * r2) * unit_px


@register("mipi")
def mipi(frame: Frame, profile: SensorProfile, rng: np.random.Generator, *, keep_histogram: bool = True,
         keep_rectangle: bool = False) -> Measurement:
    """MIPI-style spots on the profile's zone grid; `keep_histogram` is ignored (no histogram).

    Args:
        keep_rectangle: keep only the spots inside one random rectangle (sides U(0.5, 1) of the
            image, random position); the others are missing with label OUTSIDE_FOV.
    """
    rows, cols = profile.rows, profile.cols
    h, w = frame.shape
    k_mat = frame.intrinsics
    pitch = min(h / rows, w / cols)
    stride = pitch * rng.uniform(*STRIDE_FRACTION)
    offset = rng.uniform(-1.0, 1.0, 2) * CENTRE_OFFSET_PX * pitch / 60.0
    k = rng.uniform(*K_RANGE)
    jitter = rng.uniform(0.0, JITTER_MAX_PX) * ref_scale(frame)
    rho = float(np.clip(rng.normal(1.0, 0.333), 0.01, 3.0))
    centre = ((w - 1) / 2 + offset[0], (h - 1) / 2 + offset[1])
    uv = spot_grid(rows, cols, stride, centre)
    principal = np.array([k_mat[0, 2], k_mat[1, 2]])
    uv = pincushion(uv, principal, k, MIPI_STRIDE_PX * w / MIPI_WIDTH_PX)
    uv = uv + rng.normal(0.0, 1.0, uv.shape) * jitter
    gt, inside = sample_nearest(frame.depth, uv)
    gt = gt.astype(np.float64)
    sigma = gt * rho * 0.01
    depth = gt + rng.normal(0.0, 1.0, gt.shape) * sigma
    valid = inside & (gt > 0) & (depth > 0)
    if keep_rectangle:
        size = rng.uniform(0.5, 1.0, 2) * (w, h)
        x0 = rng.uniform(0.0, w - size[0])
        y0 = rng.uniform(0.0, h - size[1])
        in_rect = (uv[..., 0] >= x0) & (uv[..., 0] < x0 + size[0]) & (uv[..., 1] >= y0) & (uv[..., 1] < y0 + size[1])
        valid &= in_rect
    label = np.where(valid, L.ACCURATE, L.OUTSIDE_FOV).astype(np.uint8)
    return build_measurement(frame, profile, depth_m=depth, valid=valid, label=label, uv=uv, sigma_m=sigma)
