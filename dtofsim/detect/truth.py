"""Scoring a detector against ground truth rather than the simulator's labels (docs/DETECTOR.md §7).

The simulator labels the values it makes wrong (`dtofsim.labels`); physics rendered elsewhere
(mitransient transients, a real sensor beside a reference) has no such labels. Here a point is
judged by what it reports against the surface the RGB camera sees at the point's pixel:

- **wrong**: |d − d_gt| > max(3 cm, 5 % of d_gt), d_gt the planar ground-truth depth at the
  point's pixel (nearest pixel, as `dtofsim.frame.nearest_pixel`);
- **context** (for per-cause tables): what the zone's footprint holds, by priority glass >
  mirror > dark > specular (glossy) > edge > other. The footprint is the pixels the zone's
  sub-rays meet (`zone_rays`, from the sensor's pose) plus the 3×3 pixels around the point's
  pixel; "edge" means the ground truth there departs from d_gt by more than the tolerance above.
  Correct points get a context too, so precision can be split by cause as well as recall;
- **exposable**: a wrong point the prior can show to be wrong. The prior is aligned to the
  frame's *correct* points locally (scale of the 8 nearest correct points, by their median
  d/r), e = log(d / r̂) is the reading's disagreement with it, and the noise is the robust
  spread of e over the correct points (1.4826·MAD) combined with the point's own σ/d;
  exposable ⇔ wrong and |e| > 3 × that noise. It uses the truth (this is a scoring rule, not a
  detector), and it is what "recall over the points a prior can expose" counts;
- **misleading**: a *correct* point where the prior is wrong by the rule that judges the sensor:
  the prior, aligned locally to the true depth of the correct points, departs from the point's
  true depth by more than max(3 cm, 5 %) (a mirror read as the room it shows, an edge the prior
  blurs). A detector that trusts the prior is tempted on exactly these; the benches count its
  false positives on them apart.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..frame import Frame, nearest_pixel
from ..materials import MATERIALS
from ..measurement import Measurement
from ..profile import SensorProfile
from ..sim.geometry import lookup_depth, rotation_matrix, zone_rays

__all__ = ["CAUSES", "EXPOSE_K", "EXPOSE_Z", "TOLERANCE_M", "TOLERANCE_REL", "PointTruth",
           "exposable", "misleading", "point_truth", "wrong_against"]

TOLERANCE_M = 0.03
TOLERANCE_REL = 0.05
CAUSES = ("glass", "mirror", "dark", "specular", "edge", "other")
"""Context of a point's footprint, in priority order (index = `PointTruth.context`)."""
_MATERIAL_CAUSE = (("glass", "transparent"), ("mirror", "mirror"), ("dark", "dark"), ("specular", "glossy"))
EXPOSE_K = 8
"""Correct neighbours the prior is aligned to, per point (a zone grid's 3×3 ring)."""
EXPOSE_Z = 3.0
"""A wrong point is exposable when it departs from the aligned prior by more than this many σ."""


def wrong_against(depth_m: np.ndarray, gt_m: np.ndarray, tol_m: float = TOLERANCE_M,
                  tol_rel: float = TOLERANCE_REL) -> np.ndarray:
    """|d − d_gt| > max(tol_m, tol_rel·d_gt), elementwise (NaN readings or GT: False)."""
    d = np.asarray(depth_m, np.float64)
    g = np.asarray(gt_m, np.float64)
    with np.errstate(invalid="ignore"):
        return np.abs(d - g) > np.maximum(tol_m, tol_rel * g)


@dataclass(frozen=True)
class PointTruth:
    """Ground truth of a measurement's reported points (valid zones, row-major order).

    zone: (N,) flat zone index of each point.  depth_m: (N,) what the sensor reports (planar).
    gt_m: (N,) planar GT depth at the point's pixel (NaN where the pixel has none).
    wrong: (N,) bool.  context: (N,) int index into `CAUSES`.  known: (N,) bool, GT exists.
    """

    zone: np.ndarray
    depth_m: np.ndarray
    gt_m: np.ndarray
    wrong: np.ndarray
    context: np.ndarray
    known: np.ndarray

    def cause_mask(self, cause: str) -> np.ndarray:
        return self.context == CAUSES.index(cause)


def _footprint_pixels(frame: Frame, profile: SensorProfile) -> np.ndarray:
    """(Z, S) flat pixel index of each nominal sub-ray's ground-truth hit (-1 = none)."""
    rays = zone_rays(profile)
    rot = rotation_matrix(profile.extrinsics.rotation_deg)
    origin = np.asarray(profile.extrinsics.translation_m, np.float64)
    z, s, _ = rays.samples.shape
    hits = lookup_depth(frame.depth, frame.intrinsics, origin, rays.samples.reshape(-1, 3) @ rot.T)
    return hits.pixel.reshape(z, s)


def point_truth(m: Measurement, frame: Frame, profile: SensorProfile, *, tol_m: float = TOLERANCE_M,
                tol_rel: float = TOLERANCE_REL) -> PointTruth:
    """Wrong and context of every valid zone of `m` against `frame`'s ground truth (module doc)."""
    valid = (np.asarray(m.valid, bool) & np.isfinite(m.depth) & (m.depth > 0)).reshape(-1)
    zone = np.flatnonzero(valid)
    d = np.asarray(m.depth, np.float64).reshape(-1)[zone]
    h, w = frame.shape
    x, y, inside = nearest_pixel(np.asarray(m.uv, np.float64).reshape(-1, 2)[zone], (h, w))
    gt = np.where(inside, frame.depth[y, x], 0.0).astype(np.float64)
    known = gt > 0
    gt = np.where(known, gt, np.nan)
    wrong = wrong_against(d, gt, tol_m, tol_rel) & known

    # Footprint: the zone's sub-ray hits plus the 3×3 pixels at the point's pixel.
    pix = _footprint_pixels(frame, profile)[zone]
    win = np.stack([np.clip(y + dy, 0, h - 1) * w + np.clip(x + dx, 0, w - 1)
                    for dy in (-1, 0, 1) for dx in (-1, 0, 1)], axis=1)
    win = np.where(inside[:, None], win, -1)
    pix = np.concatenate([pix, win], axis=1)
    hit = pix >= 0
    flat_depth = frame.depth.reshape(-1).astype(np.float64)
    fd = np.where(hit, flat_depth[np.maximum(pix, 0)], np.nan)
    with np.errstate(invalid="ignore"):
        edge = np.max(np.where(hit & (fd > 0), np.abs(fd - gt[:, None]), 0.0), axis=1) > np.maximum(tol_m, tol_rel * gt)
    context = np.where(edge, CAUSES.index("edge"), CAUSES.index("other"))
    if frame.material is not None:
        mat = np.where(hit, frame.material.reshape(-1)[np.maximum(pix, 0)], MATERIALS["unknown"])
        for cause, name in reversed(_MATERIAL_CAUSE):  # lowest priority first, overwritten by higher
            context = np.where((mat == MATERIALS[name]).any(axis=1), CAUSES.index(cause), context)
    return PointTruth(zone=zone, depth_m=d, gt_m=gt, wrong=wrong, context=context.astype(np.int64), known=known)


def exposable(depth: np.ndarray, rel_depth: np.ndarray, uv: np.ndarray, wrong: np.ndarray,
              sigma: np.ndarray | None = None, *, k: int = EXPOSE_K, z: float = EXPOSE_Z) -> np.ndarray:
    """(N,) bool: wrong points whose reading the prior contradicts by more than the noise.

    `rel_depth` is the prior ordered like depth (as `detect_anomalies` takes it); `uv` any image
    coordinates; `sigma` the points' range σ in the unit of depth (optional). See the module doc.
    Frames with fewer than 2 correct points expose nothing (there is nothing to align to).
    """
    d = np.asarray(depth, np.float64)
    r = np.asarray(rel_depth, np.float64)
    bad = np.asarray(wrong, bool)
    good = np.flatnonzero(~bad)
    if good.size < 2 or not bad.any():
        return np.zeros(d.shape[0], bool)
    # Correct points: their k nearest *other* correct points; wrong points: their k nearest correct.
    e = np.log(d / r) - _local_median(np.log(d[good] / r[good]), np.asarray(uv, np.float64), good, k)
    spread = 1.4826 * float(np.median(np.abs(e[good] - np.median(e[good]))))
    noise2 = spread**2 + (0.0 if sigma is None else (np.nan_to_num(np.asarray(sigma, np.float64)) / d) ** 2)
    return bad & (np.abs(e) > z * np.sqrt(noise2))


def misleading(gt_m: np.ndarray, rel_depth: np.ndarray, uv: np.ndarray, wrong: np.ndarray, *,
               k: int = EXPOSE_K) -> np.ndarray:
    """(N,) bool: correct points where the *prior* is wrong, by the rule that judges the sensor.

    The prior is aligned to the true depth `gt_m` of the frame's correct points locally (scale of
    the k nearest other correct points, by their median gt/r, as `exposable` aligns it to the
    readings), and a correct point is misleading when that aligned prior departs from its true
    depth by more than max(3 cm, 5 %) (`wrong_against`). The exact prior misleads nowhere; a
    synthetic one where it reads a mirror as the room it shows or blurs an edge. Points without GT
    (NaN) are not misleading; frames with fewer than 2 correct points have none.
    """
    g = np.asarray(gt_m, np.float64)
    r = np.asarray(rel_depth, np.float64)
    bad = np.asarray(wrong, bool) | ~np.isfinite(g)
    good = np.flatnonzero(~bad)
    out = np.zeros(g.shape[0], bool)
    if good.size < 2:
        return out
    scale = np.exp(_local_median(np.log(g[good] / r[good]), np.asarray(uv, np.float64), good, k))
    return ~bad & wrong_against(r * scale, g)


def _local_median(values_good: np.ndarray, uv: np.ndarray, good: np.ndarray, k: int) -> np.ndarray:
    """For every point, the median of `values_good` (one per correct point) over its k nearest
    correct points other than itself."""
    kk = min(k, good.size - 1)
    _, nb = cKDTree(uv[good]).query(uv, k=kk + 1)
    nb = np.asarray(nb).reshape(uv.shape[0], kk + 1)
    is_self = np.zeros_like(nb, bool)
    is_self[good] = nb[good] == np.arange(good.size)[:, None]
    drop = np.where(is_self.any(axis=1, keepdims=True), is_self, np.arange(kk + 1)[None, :] == kk)
    return np.median(values_good[nb[~drop].reshape(uv.shape[0], kk)], axis=1)
