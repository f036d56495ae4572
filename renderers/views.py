"""Many views from one scene file: seeded camera poses for `scene:PATH` sources (`--views`).

- `fixed`: the scene's own camera (one view; frames differ only in their dToF draws);
- `jitter`: the scene's camera moved by N(0, 3 % of the scene's bounding-box diagonal) per axis and
  turned by N(0, 5°) in yaw and N(0, 3°) in pitch about its own up axis;
- `random`: a position drawn uniformly inside the scene's bounding box (a clearance margin in from
  its faces), a yaw uniform over the full turn about the scene camera's up axis and a pitch
  uniform in ±25°.

Every candidate is checked by casting rays from it: it is *collision-free* when 26 rays in all
directions (cube faces, edges, corners) meet no surface nearer than the clearance (4 % of the
diagonal) and it is not enclosed by back faces (all 26 rays hit, ≥ 90 % of them a back face: the
inside of a closed object; rooms of one-sided walls facing either way pass); it *looks at geometry* when ≥ 80 % of a 9×7 ray grid across its
field of view hits something, with a median hit distance of at least 20 % of the diagonal (a
view of the room, not a close-up of one wall).
Candidates are drawn from `numpy.random.default_rng(seed)` in batches of 16 (one vectorised ray
cast per batch) and the first that passes is used, so a seed gives one pose. The seed is the
frame's source seed (`SeedSequence([root, i, 1])`, dtofsim.seeds).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .camera import Camera, look_at

__all__ = ["VIEW_MODES", "sample_view"]

VIEW_MODES = ("fixed", "jitter", "random")
MAX_TRIES = 128
BATCH = 16
CLEARANCE = 0.04  # of the bounding-box diagonal
MIN_VIEW = 0.2  # of the diagonal: median distance of what the view sees (no close-up of one wall)
HIT_FRACTION = 0.8
BACKFACE_FRACTION = 0.9


def _cast(scene: Any, origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance to the first surface along each ray (inf on a miss) and whether it is a back face."""
    import mitsuba as mi

    if (mi.variant() or "").startswith("scalar"):  # scalar variants intersect one ray per call
        t = np.full(len(origins), np.inf)
        back = np.zeros(len(origins), bool)
        for i, (o, d) in enumerate(zip(origins, dirs, strict=True)):
            si = scene.ray_intersect(mi.Ray3f(mi.Point3f(*map(float, o)), mi.Vector3f(*map(float, d))))
            if si.is_valid():
                t[i] = float(si.t)
                back[i] = float(np.dot(np.asarray(si.n, np.float64), d)) > 0
        return t, back
    ray = mi.Ray3f(mi.Point3f(*origins.T.astype(np.float32)), mi.Vector3f(*dirs.T.astype(np.float32)))
    si = scene.ray_intersect(ray)
    valid = np.asarray(si.is_valid(), bool).reshape(-1)
    t = np.where(valid, np.asarray(si.t, np.float64).reshape(-1), np.inf)
    n = np.asarray(si.n, np.float64).reshape(3, -1).T
    back = valid & ((n * dirs).sum(-1) > 0)
    return t, back


def _probe_dirs() -> np.ndarray:
    """26 unit directions: the faces, edges and corners of a cube."""
    g = np.stack(np.meshgrid(*[np.array([-1.0, 0.0, 1.0])] * 3, indexing="ij"), -1).reshape(-1, 3)
    g = g[np.abs(g).sum(-1) > 0]
    return g / np.linalg.norm(g, axis=-1, keepdims=True)


def _view_dirs(camera: Camera) -> np.ndarray:
    """(63, 3) camera-frame unit directions through a 9×7 grid over the image."""
    k_inv = np.linalg.inv(camera.intrinsics())
    u, v = np.meshgrid(np.linspace(0, camera.width - 1, 9), np.linspace(0, camera.height - 1, 7))
    d = np.stack([u, v, np.ones_like(u)], -1).reshape(-1, 3) @ k_inv.T
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def _turn(forward: np.ndarray, up: np.ndarray, yaw: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    """Rotate `forward` by yaw about `up`, then pitch towards `up` (vectorised over the angles)."""
    f = forward - np.dot(forward, up) * up
    f /= np.linalg.norm(f)
    side = np.cross(up, f)
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    horiz = cy[:, None] * f + sy[:, None] * side
    return cp[:, None] * horiz + sp[:, None] * up


def sample_view(scene: Any, base: Camera, mode: str, seed: int, *, where: str = "scene") -> Camera:
    """The camera of one frame (see the module docstring); `base` is the scene's own camera."""
    if mode not in VIEW_MODES:
        raise ValueError(f"views={mode!r}: expected one of {', '.join(VIEW_MODES)}")
    if mode == "fixed":
        return base
    bb = scene.bbox()
    lo, hi = np.asarray(bb.min, np.float64).reshape(3), np.asarray(bb.max, np.float64).reshape(3)
    diag = float(np.linalg.norm(hi - lo))
    if not diag > 0 or not np.isfinite(diag):
        raise ValueError(f"{where}: the scene has no extent (bounding box {lo.tolist()}–{hi.tolist()}); cannot place views")
    clear = CLEARANCE * diag
    m = np.asarray(base.to_world, np.float64)
    up = m[:3, 1] / np.linalg.norm(m[:3, 1])
    fwd = m[:3, 2] / np.linalg.norm(m[:3, 2])
    rng = np.random.default_rng(np.random.SeedSequence([int(seed)]))
    probes, view = _probe_dirs(), _view_dirs(base)
    for _ in range(MAX_TRIES // BATCH):
        if mode == "random":
            margin = np.minimum(clear, (hi - lo) / 4)
            origin = rng.uniform(lo + margin, hi - margin, (BATCH, 3))
            forward = _turn(fwd, up, rng.uniform(0, 2 * math.pi, BATCH), np.deg2rad(rng.uniform(-25, 25, BATCH)))
        else:
            origin = m[:3, 3] + rng.normal(0.0, 0.03 * diag, (BATCH, 3))
            yaw, pitch = np.deg2rad(rng.normal(0, 5, BATCH)), np.deg2rad(rng.normal(0, 3, BATCH))
            forward = _turn(fwd, up, yaw, pitch + math.asin(float(np.clip(np.dot(fwd, up), -1, 1))))
        poses = [look_at(o, o + f, up) for o, f in zip(origin, forward, strict=True)]
        # rays: 26 clearance probes, then the view grid (camera → world: Mitsuba x left, y up)
        world_view = np.stack([view @ (p[:3, :3] @ np.diag([-1.0, -1.0, 1.0])).T for p in poses])
        dirs = np.concatenate([np.broadcast_to(probes, (BATCH, len(probes), 3)), world_view], 1)
        t, back = _cast(scene, np.repeat(origin, dirs.shape[1], 0), dirs.reshape(-1, 3))
        t, back = t.reshape(BATCH, -1), back.reshape(BATCH, -1)
        tp, bp, tv = t[:, : len(probes)], back[:, : len(probes)], t[:, len(probes):]
        hits = np.isfinite(tp)
        inside = hits.all(1) & (bp.sum(1) >= BACKFACE_FRACTION * len(probes))  # enclosed by back faces
        ok = (tp.min(1) >= clear) & ~inside
        seen = np.isfinite(tv)
        median = np.array([np.median(row[s]) if s.any() else 0.0 for row, s in zip(tv, seen, strict=True)])
        ok &= (seen.mean(1) >= HIT_FRACTION) & (median >= MIN_VIEW * diag)
        if ok.any():
            pose = poses[int(np.argmax(ok))]
            return Camera(to_world=pose, x_fov_deg=base.x_fov_deg, width=base.width, height=base.height,
                          near_clip=base.near_clip, far_clip=base.far_clip)
    raise ValueError(f"{where}: no collision-free {mode} view looking at geometry found in {MAX_TRIES} tries "
                     f"(seed {seed}); is the scene a closed space or an object seen from outside?")
