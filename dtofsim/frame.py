"""`Frame`: one RGB-D ground-truth sample, the input of every simulation.

Depth is *planar* (z along the optical axis) in metres, in the RGB camera's frame. Sources that
store Euclidean ray distance (Hypersim, Mitsuba's depth AOV) convert before building a Frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

__all__ = ["Frame", "intrinsics_matrix", "nearest_pixel"]


def intrinsics_matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """3×3 pinhole matrix K from focal lengths and principal point, in pixels."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=np.float64)


def nearest_pixel(uv: np.ndarray, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Integer (x, y) of the pixel holding each point of `uv` (..., 2), and whether it lies inside
    an image of `shape` (H, W); pixel centres sit at integer coordinates, so x = round(u). x, y are
    0 where the point is outside (or NaN), so they can index directly."""
    h, w = shape[:2]
    with np.errstate(invalid="ignore"):
        x = np.floor(uv[..., 0] + 0.5)
        y = np.floor(uv[..., 1] + 0.5)
        inside = (x >= 0) & (x < w) & (y >= 0) & (y < h)  # False for NaN
    return np.where(inside, x, 0).astype(np.int64), np.where(inside, y, 0).astype(np.int64), inside


def _fail(arg: str, why: str, source: str) -> None:
    where = f" (frame {source})" if source else ""
    raise ValueError(f"Frame.{arg}{where}: {why}")


@dataclass(frozen=True, eq=False)
class Frame:
    """RGB + planar depth + intrinsics, with optional albedo, normals and material classes.

    Attributes:
        rgb: (H, W, 3) uint8 colour image.
        depth: (H, W) float32 planar depth in metres; 0 or NaN = unknown. Stored with NaN → 0.
        intrinsics: (3, 3) pinhole matrix K of the RGB camera, pixels.
        albedo: optional (H, W) diffuse reflectance in [0, 1] at the sensor's wavelength
            (renderers give the mean of RGB albedo; used as reflectance in the photon model).
        normals: optional (H, W, 3) unit surface normals in the camera frame (x right, y down,
            z forward); used for the cosθ term of the return.
        material: optional (H, W) uint8 codes of `dtofsim.MATERIALS`.
        source: provenance string (dataset entry and file, or scene id).
        scene: optional scene description (JSON-serialisable), stored with the shard.
    """

    rgb: np.ndarray
    depth: np.ndarray
    intrinsics: np.ndarray
    albedo: np.ndarray | None = None
    normals: np.ndarray | None = None
    material: np.ndarray | None = None
    source: str = ""
    scene: dict[str, Any] | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        src = self.source
        rgb = np.asarray(self.rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            _fail("rgb", f"expected an (H, W, 3) array, got shape {rgb.shape}", src)
        if rgb.dtype != np.uint8:
            _fail("rgb", f"expected dtype uint8, got {rgb.dtype}", src)
        h, w = rgb.shape[:2]
        depth = np.asarray(self.depth)
        if depth.shape != (h, w):
            _fail("depth", f"expected shape {(h, w)} to match rgb, got {depth.shape}", src)
        if not np.issubdtype(depth.dtype, np.floating):
            _fail("depth", f"expected a float array in metres, got dtype {depth.dtype}", src)
        depth = depth.astype(np.float32, copy=True)
        if np.isinf(depth).any():
            count = int(np.isinf(depth).sum())
            _fail("depth", f"{count} infinite values (use 0 or NaN for unknown depth)", src)
        neg = depth < 0
        if neg.any():
            _fail("depth", f"{int(neg.sum())} negative values, minimum {float(depth[neg].min()):.4g} m", src)
        np.nan_to_num(depth, copy=False, nan=0.0)
        k = np.asarray(self.intrinsics, dtype=np.float64)
        if k.shape != (3, 3):
            _fail("intrinsics", f"expected a 3×3 matrix, got shape {k.shape}", src)
        if not np.isfinite(k).all():
            _fail("intrinsics", "contains NaN or infinite values", src)
        if k[0, 0] <= 0 or k[1, 1] <= 0:
            _fail("intrinsics", f"focal lengths must be positive, got fx={k[0, 0]}, fy={k[1, 1]}", src)
        object.__setattr__(self, "rgb", rgb)
        object.__setattr__(self, "depth", depth)
        object.__setattr__(self, "intrinsics", k)
        if self.albedo is not None:
            a = np.asarray(self.albedo, dtype=np.float32)
            if a.shape != (h, w):
                _fail("albedo", f"expected shape {(h, w)}, got {a.shape}", src)
            if not np.isfinite(a).all() or a.min() < 0 or a.max() > 1:
                _fail("albedo", "values must be finite and within [0, 1]", src)
            object.__setattr__(self, "albedo", a)
        if self.normals is not None:
            n = np.asarray(self.normals, dtype=np.float32)
            if n.shape != (h, w, 3):
                _fail("normals", f"expected shape {(h, w, 3)}, got {n.shape}", src)
            if not np.isfinite(n).all():
                _fail("normals", "contains NaN or infinite values", src)
            object.__setattr__(self, "normals", n)
        if self.material is not None:
            m = np.asarray(self.material)
            if m.shape != (h, w):
                _fail("material", f"expected shape {(h, w)}, got {m.shape}", src)
            if not np.issubdtype(m.dtype, np.integer):
                _fail("material", f"expected integer codes of dtofsim.MATERIALS, got dtype {m.dtype}", src)
            from .materials import MATERIAL_NAMES

            bad = ~np.isin(m, list(MATERIAL_NAMES))
            if bad.any():
                _fail("material", f"unknown material code {int(m[bad][0])} (see dtofsim.MATERIALS)", src)
            object.__setattr__(self, "material", m.astype(np.uint8))

    @property
    def height(self) -> int:
        return int(self.rgb.shape[0])

    @property
    def width(self) -> int:
        return int(self.rgb.shape[1])

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) of the RGB image."""
        return (self.height, self.width)

    @property
    def valid_depth(self) -> np.ndarray:
        """(H, W) bool: pixels whose depth is known."""
        return self.depth > 0

    def with_(self, **changes: Any) -> Frame:
        """A copy with some fields replaced (validated again)."""
        return replace(self, **changes)
