"""Zone geometry: the sensor's ray bundle, its pose, and ray–depth-map lookup.

Pixel convention (OpenCV): pixel (x, y) has its centre at integer coordinates, so the pixel of a
projected point (u, v) is (round(u), round(v)) (`dtofsim.frame.nearest_pixel`).

Zone centres are spaced evenly in angle over the FoV (VL53L5CX: 45°/8 ≈ 5.6° per zone); each
zone's iFoV is sampled by `samples × samples` stratified sub-rays covering `fill_factor` of the
pitch. Directions are unit vectors in the sensor frame (x right, y down, z forward).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from ..profile import SensorProfile


__all__ = ["ZoneRays", "lookup_depth", "project", "rotation_matrix", "zone_rays"]


def rotation_matrix(rotation_deg: tuple[float, float, float] | np.ndarray) -> np.ndarray:
    """R = Rz·Ry·Rx from rotations about x, y, z in degrees."""
    ax, ay, az = np.deg2rad(np.asarray(rotation_deg, np.float64))
    cx, sx, cy, sy, cz, sz = np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay), np.cos(az), np.sin(az)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


@dataclass(frozen=True)
class ZoneRays:
    """Ray bundle of one frame, in the sensor frame.

    centre: (R, C, 3) unit direction of each zone's nominal centre (what the device reports along).
    samples: (R·C, S, 3) unit sub-ray directions that sample each zone's (possibly perturbed) iFoV.
    pitch_deg: (horizontal, vertical) angular zone pitch.
    """

    centre: np.ndarray
    samples: np.ndarray
    pitch_deg: tuple[float, float]


def _angles_to_dirs(ax: np.ndarray, ay: np.ndarray) -> np.ndarray:
    """Unit directions (tan ax, tan ay, 1)/‖·‖ for separable zone angles."""
    tx, ty = np.tan(ax), np.tan(ay)
    inv = 1.0 / np.sqrt(1.0 + tx * tx + ty * ty)
    out = np.empty((*ax.shape, 3))
    out[..., 0] = tx * inv
    out[..., 1] = ty * inv
    out[..., 2] = inv
    return out


@lru_cache(maxsize=64)
def _base_offsets(rows: int, cols: int, samples: int, fill: float) -> tuple[np.ndarray, np.ndarray]:
    """Zone-centre indices and stratified sub-ray offsets, in units of the zone pitch."""
    jc = (np.arange(cols) + 0.5) - cols / 2.0
    ic = (np.arange(rows) + 0.5) - rows / 2.0
    centre = np.stack(np.meshgrid(jc, ic), axis=-1)  # (R, C, 2) as (x, y)
    s = ((np.arange(samples) + 0.5) / samples - 0.5) * fill
    sub = np.stack(np.meshgrid(s, s), axis=-1).reshape(-1, 2)  # (S, 2)
    return centre, sub


@lru_cache(maxsize=64)
def _flat_offsets(rows: int, cols: int, samples: int, fill: float) -> tuple[np.ndarray, ...]:
    """`_base_offsets` spread over every sub-ray, as (R·C·S,) arrays: zone-centre x, y and
    sub-ray x, y (what `zone_rays` adds, without a broadcast per frame)."""
    centre, sub = _base_offsets(rows, cols, samples, fill)
    n_sub = sub.shape[0]
    out = (np.repeat(centre[..., 0].reshape(-1), n_sub), np.repeat(centre[..., 1].reshape(-1), n_sub),
           np.tile(sub[:, 0], rows * cols), np.tile(sub[:, 1], rows * cols))
    for a in out:
        a.setflags(write=False)
    return out


@lru_cache(maxsize=64)
def _nominal(rows: int, cols: int, fov: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    centre, _ = _base_offsets(rows, cols, 1, 1.0)
    pitch = np.deg2rad(np.array(fov) / np.array([cols, rows]))
    nominal = centre * pitch
    return _angles_to_dirs(nominal[..., 0], nominal[..., 1]), pitch


def zone_rays(profile: SensorProfile, *, shift_zones: tuple[float, float] = (0.0, 0.0),
              roll_deg: float = 0.0, fov_scale: tuple[float, float] = (1.0, 1.0),
              samples: int | None = None) -> ZoneRays:
    """The zone ray bundle; `shift_zones`, `roll_deg` and `fov_scale` perturb the *sampled* iFoV
    (the `od` component, DEPTHOR++ §III-B) while `centre` stays nominal."""
    z = profile.zones
    n = z.samples if samples is None else samples
    cx, cy, sx, sy = _flat_offsets(z.rows, z.cols, n, z.fill_factor)
    centre_dirs, pitch = _nominal(z.rows, z.cols, tuple(z.fov_deg))
    scale = pitch * np.asarray(fov_scale)
    ax = ((cx + float(shift_zones[0])) + sx) * scale[0]
    ay = ((cy + float(shift_zones[1])) + sy) * scale[1]
    if roll_deg:
        c, s = np.cos(np.deg2rad(roll_deg)), np.sin(np.deg2rad(roll_deg))
        ax, ay = ax * c - ay * s, ax * s + ay * c
    dirs = _angles_to_dirs(ax, ay).reshape(z.rows * z.cols, n * n, 3)
    return ZoneRays(centre_dirs, dirs, (float(np.rad2deg(pitch[0])), float(np.rad2deg(pitch[1]))))


def project(points_cam: np.ndarray, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole projection of (..., 3) camera-frame points → (..., 2) pixel (x, y) and (...) z."""
    z = points_cam[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        x = k[0, 0] * points_cam[..., 0] / z + k[0, 2]
        y = k[1, 1] * points_cam[..., 1] / z + k[1, 2]
    return np.stack([x, y], axis=-1), z


@dataclass(frozen=True)
class DepthHits:
    """Where rays meet the ground-truth surface (flat arrays over rays).

    pixel: (N,) flat pixel index, -1 where the ray leaves the image or the GT is unknown.
    range_m: (N,) distance from the ray origin to the surface point (the ray's point at its
    pixel's GT depth), NaN where pixel is -1.
    """

    pixel: np.ndarray
    range_m: np.ndarray


def lookup_depth(depth: np.ndarray, k: np.ndarray, origin: np.ndarray, dirs: np.ndarray,
                 iterations: int = 2) -> DepthHits:
    """Intersect rays from `origin` (camera frame) with the planar depth map.

    Fixed-point iteration: project the ray's point at the current depth estimate, read the GT
    there, move along the ray to that depth. Exact for a camera-centred ray (origin 0); for the
    few-cm baselines of dToF modules two iterations bring the parallax error far below a pixel
    except right at occlusion edges, where the sensor itself sees a mixed return anyway.
    Works on the rays' x, y, z components as separate 1-D arrays (a (N, 3) broadcast costs
    several times more per element).
    """
    h, w = depth.shape
    flat = depth.reshape(-1)
    ox, oy, oz = (float(v) for v in np.asarray(origin, np.float64))
    d = dirs.reshape(-1, 3)
    dx, dy, dz = d[:, 0].copy(), d[:, 1].copy(), d[:, 2].copy()
    # start from the point at infinity (pure direction), i.e. the camera-centred answer
    pix = _project_pixels(dx, dy, dz, k, w, h)
    zval = np.where(pix >= 0, flat[np.maximum(pix, 0)], 0.0)
    if not (ox or oy or oz):
        iterations = 0  # a camera-centred ray meets the depth map where it projects
    with np.errstate(divide="ignore", invalid="ignore"):
        for _ in range(iterations):
            s = (zval - oz) / dz
            pix2 = _project_pixels(ox + s * dx, oy + s * dy, oz + s * dz, k, w, h)
            ok = (pix2 >= 0) & (zval > 0)
            pix = np.where(ok, pix2, pix)
            zval = np.where(pix >= 0, flat[np.maximum(pix, 0)], 0.0)
        pix = np.where(zval > 0, pix, -1)
        s = (zval - oz) / dz  # distance along the unit ray to the GT depth of its pixel
    return DepthHits(pix, np.where(pix >= 0, s, np.nan))


def _project_pixels(px: np.ndarray, py: np.ndarray, pz: np.ndarray, k: np.ndarray, w: int, h: int) -> np.ndarray:
    """Flat pixel index of camera-frame points (x, y, z components, each (N,)), -1 outside the
    image or behind nothing."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / pz
        x = np.floor(k[0, 0] * px * inv + (k[0, 2] + 0.5))
        y = np.floor(k[1, 1] * py * inv + (k[1, 2] + 0.5))
        inside = (x >= 0) & (x < w) & (y >= 0) & (y < h)
        return np.where(inside, y * w + x, -1.0).astype(np.int64)  # points at z = 0 give ±inf: outside


def normals_from_depth(depth: np.ndarray, k: np.ndarray, pixel: np.ndarray) -> np.ndarray:
    """(N, 3) unit surface normals at flat pixel indices from depth-map central differences.

    For P(u, v) = z·K⁻¹(u, v, 1), ∂P/∂u × ∂P/∂v ∝ (fx·z_u, fy·z_v, −(z + (u−cx)·z_u + (v−cy)·z_v))
    up to the factor z/(fx·fy); used for the cosθ term when a Frame has no normals. Only the
    sampled pixels are touched.
    """
    return np.stack(normal_components(depth, k, pixel), axis=1)


def normal_components(depth: np.ndarray, k: np.ndarray, pixel: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`normals_from_depth` as its x, y, z components, each (N,) (what the simulator's cosθ reads)."""
    h, w = depth.shape
    p = np.maximum(pixel, 0)
    ys = p // w
    xs = p - ys * w
    flat = depth.reshape(-1)
    has_left, has_right = xs > 0, xs < w - 1  # a border pixel differences with itself on that side
    has_up, has_down = ys > 0, ys < h - 1
    z = flat[p].astype(np.float64)
    zu = (flat[p + has_right] - flat[p - has_left]) / np.maximum(has_right.astype(np.int64) + has_left, 1)
    zv = (flat[p + w * has_down] - flat[p - w * has_up]) / np.maximum(has_down.astype(np.int64) + has_up, 1)
    fx, fy, cx, cy = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
    nx = fx * zu
    ny = fy * zv
    nz = -(z + (xs - cx) * zu + (ys - cy) * zv)
    norm = np.sqrt(nx * nx + ny * ny + nz * nz)
    with np.errstate(invalid="ignore", divide="ignore"):
        flat_ok = norm > 0
        return (np.where(flat_ok, nx / norm, 0.0), np.where(flat_ok, ny / norm, 0.0), np.where(flat_ok, nz / norm, -1.0))
