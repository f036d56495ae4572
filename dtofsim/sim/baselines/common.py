"""Shared pieces of the baseline simulations: zone pixel blocks, nearest-pixel sampling and
assembling a `Measurement` from per-zone arrays (docs/BASELINES.md).

The public simulators work on the RGB image grid, not on sensor rays: a zone is a block of
pixels (Deltar, DVSR) or one sampled pixel (MIPI, DEPTHOR). Their pixel constants are quoted at
640×480; `ref_scale` converts them to the frame's resolution.
"""

from __future__ import annotations

import numpy as np

from ...frame import Frame, nearest_pixel
from ...measurement import Measurement
from ...profile import SensorProfile

__all__ = [
    "REF_HEIGHT_PX",
    "block_centres",
    "build_measurement",
    "hsv_value",
    "pixel_zone_map",
    "radial_range",
    "ref_scale",
    "sample_nearest",
]

REF_HEIGHT_PX = 480
"""Image height at which the papers quote pixel sizes (640×480)."""


def ref_scale(frame: Frame) -> float:
    """Factor from 640×480 pixel constants to this frame's pixels (by height)."""
    return frame.height / REF_HEIGHT_PX


def _origin(size: int, n: int, block: int, what: str) -> int:
    if block < 1 or n * block > size:
        raise ValueError(f"{what}: {n} blocks of {block} px do not fit in {size} px")
    return (size - n * block) // 2


def pixel_zone_map(shape: tuple[int, int], rows: int, cols: int, block_hw: tuple[int, int]) -> np.ndarray:
    """(H, W) int64 zone index (row-major) of each pixel for a centred grid of `rows × cols`
    blocks of `block_hw` = (height, width) px; -1 outside every block."""
    h, w = shape
    bh, bw = block_hw
    y0 = _origin(h, rows, bh, "block height")
    x0 = _origin(w, cols, bw, "block width")
    iy = np.arange(h) - y0
    ix = np.arange(w) - x0
    ry = np.where((iy >= 0) & (iy < rows * bh), iy // bh, -1)
    cx = np.where((ix >= 0) & (ix < cols * bw), ix // bw, -1)
    zone = ry[:, None] * cols + cx[None, :]
    return np.where((ry[:, None] >= 0) & (cx[None, :] >= 0), zone, -1).astype(np.int64)


def block_centres(shape: tuple[int, int], rows: int, cols: int, block_hw: tuple[int, int]) -> np.ndarray:
    """(rows, cols, 2) float32 pixel (x, y) of each block's centre (pixel centres at integers)."""
    h, w = shape
    bh, bw = block_hw
    y0 = _origin(h, rows, bh, "block height")
    x0 = _origin(w, cols, bw, "block width")
    ys = y0 + (np.arange(rows) + 0.5) * bh - 0.5
    xs = x0 + (np.arange(cols) + 0.5) * bw - 0.5
    gx, gy = np.meshgrid(xs, ys)
    return np.stack([gx, gy], axis=-1).astype(np.float32)


def sample_nearest(image: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest-pixel values of `image` (H, W[, C]) at float pixel positions `uv` (..., 2).

    Returns the values (zeros where outside) and a bool mask of positions inside the image.
    """
    xi, yi, inside = nearest_pixel(uv, image.shape)
    vals = image[yi, xi]
    mask = inside if vals.ndim == inside.ndim else inside[..., None]
    return np.where(mask, vals, 0), inside


def hsv_value(rgb: np.ndarray) -> np.ndarray:
    """HSV value V = max(R, G, B) / 255 of a uint8 image, float32 in [0, 1]."""
    return rgb.max(axis=-1).astype(np.float32) / 255.0


def radial_range(uv: np.ndarray, depth_m: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Radial distance √(x² + y² + z²) of the point at pixel `uv` with planar depth `depth_m`."""
    x = (uv[..., 0] - k[0, 2]) / k[0, 0]
    y = (uv[..., 1] - k[1, 2]) / k[1, 1]
    return depth_m * np.sqrt(x * x + y * y + 1.0)


def build_measurement(frame: Frame, profile: SensorProfile, *, depth_m: np.ndarray, valid: np.ndarray,
                      label: np.ndarray, uv: np.ndarray, sigma_m: np.ndarray | None = None,
                      signal: np.ndarray | None = None, histogram: np.ndarray | None = None) -> Measurement:
    """A `Measurement` from (rows, cols) zone arrays of planar depth in the RGB camera.

    `range` is the radial distance of the back-projected point (the baselines work in the RGB
    camera, so the sensor and the camera share their centre); `targets[..., 0]` repeats it.
    Unmodelled quantities: sigma NaN, signal and ambient 0.
    """
    r, c = profile.rows, profile.cols
    f32 = np.float32
    valid = np.asarray(valid, bool) & np.isfinite(depth_m) & (depth_m > 0)
    depth = np.where(valid, depth_m, np.nan)
    uv = np.asarray(uv, np.float64)
    rng_m = np.where(valid, radial_range(uv, np.nan_to_num(depth), frame.intrinsics), np.nan)
    sig = np.full((r, c), np.nan) if sigma_m is None else np.where(valid, sigma_m, np.nan)
    targets = np.full((r, c, profile.photons.max_targets), np.nan, f32)
    targets[..., 0] = rng_m.reshape(r, c)
    return Measurement(
        depth=depth.astype(f32).reshape(r, c),
        range=rng_m.astype(f32).reshape(r, c),
        valid=valid.reshape(r, c),
        label=np.asarray(label).astype(np.uint8).reshape(r, c),
        uv=uv.astype(f32).reshape(r, c, 2),
        sigma=sig.astype(f32).reshape(r, c),
        signal=(np.zeros((r, c)) if signal is None else np.nan_to_num(signal)).astype(f32).reshape(r, c),
        ambient=np.zeros((r, c), f32),
        targets=targets,
        image_shape=frame.shape,
        histogram=None if histogram is None else np.asarray(histogram, f32).reshape(r, c, -1),
    )
