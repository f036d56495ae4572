"""The `synthetic` frame source: random box rooms with boxes in them, ray-cast in closed form with
numpy (no renderer; milliseconds per frame), for tests, benchmarks and pipelines without Mitsuba.

Frame i is `synthetic_frame(source_seed(root, i), ...)` (`dtofsim.seeds`), registered in
`dtofsim.sources.SOURCES` as "synthetic".
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..frame import Frame, intrinsics_matrix
from ..materials import MATERIALS
from ..seeds import source_seed
from .base import DEFAULT_RESOLUTION, SOURCES, SourceKind, SourceOptions

__all__ = ["SyntheticSource", "synthetic_frame"]


@dataclass
class SyntheticSource:
    root_seed: int
    resolution: tuple[int, int]
    spec: str = "synthetic"
    length: int | None = None

    def frame(self, index: int) -> tuple[Frame, int]:
        seed = source_seed(self.root_seed, index)
        w, h = self.resolution
        return synthetic_frame(seed, w, h, index=index), seed


def _open(arg: str, o: SourceOptions) -> SyntheticSource:
    return SyntheticSource(o.root_seed, o.resolution or DEFAULT_RESOLUTION)


SOURCES.add("synthetic", SourceKind(_open, seeded=True))


# ---------------------------------------------------------------------------------------------
# synthetic: a box room with a few boxes, ray-cast in closed form
# ---------------------------------------------------------------------------------------------

_SYNTH_MATERIALS = (
    ("diffuse", 0.70),
    ("dark", 0.10),
    ("glossy", 0.08),
    ("mirror", 0.06),
    ("transparent", 0.06),
)


def _pick_material(rng: np.random.Generator) -> tuple[str, float]:
    names = [n for n, _ in _SYNTH_MATERIALS]
    probs = np.array([p for _, p in _SYNTH_MATERIALS])
    name = names[int(rng.choice(len(names), p=probs / probs.sum()))]
    albedo = float(rng.uniform(0.01, 0.045)) if name == "dark" else float(rng.uniform(0.15, 0.9))
    return name, albedo


def synthetic_frame(seed: int, width: int, height: int, index: int = 0) -> Frame:
    """A random room (floor, ceiling, 4 walls) with 1-4 boxes, planar depth in closed form.

    Per pixel the camera ray is r = K⁻¹(u, v, 1) with r_z = 1, so the ray parameter of a hit is
    its planar depth. Slab intersection for the boxes; vectorised over pixels, loop over ≤ 10
    surfaces. Colours are albedo-tinted Lambertian shading plus per-surface texture noise.
    """
    rng = np.random.default_rng(np.random.SeedSequence([int(seed)]))
    fov_x = np.deg2rad(rng.uniform(55.0, 75.0))
    fx = 0.5 * width / np.tan(fov_x / 2)
    k = intrinsics_matrix(fx, fx, (width - 1) / 2, (height - 1) / 2)
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    rx, ry = (u - k[0, 2]) / fx, (v - k[1, 2]) / fx  # r = (rx, ry, 1)

    half_w, half_h = rng.uniform(1.5, 3.5), rng.uniform(1.1, 1.6)
    cam_y = rng.uniform(-0.3, 0.3)  # camera height offset inside the room (y down)
    back = rng.uniform(2.5, 6.0)
    depth = np.full((height, width), np.inf)
    normal = np.zeros((height, width, 3))
    surf = np.full((height, width), -1, np.int64)
    surfaces: list[dict[str, Any]] = []

    def hit(z: np.ndarray, n: tuple[float, float, float], desc: dict[str, Any]) -> None:
        closer = (z > 1e-3) & (z < depth)
        depth[closer] = z[closer]
        normal[closer] = n
        surf[closer] = len(surfaces)
        surfaces.append(desc)

    with np.errstate(divide="ignore", invalid="ignore"):
        # walls: x = ±half_w, y = ±half_h - cam_y (floor positive y), z = back
        for axis, ray, offset, n_sign in (
            ("x", rx, half_w, -1.0), ("x", rx, -half_w, 1.0),
            ("y", ry, half_h - cam_y, -1.0), ("y", ry, -half_h - cam_y, 1.0),
        ):
            z = offset / ray
            n = (n_sign, 0.0, 0.0) if axis == "x" else (0.0, n_sign, 0.0)
            name, alb = _pick_material(rng) if rng.random() < 0.3 else ("diffuse", float(rng.uniform(0.3, 0.9)))
            hit(np.where(np.isfinite(z), z, np.inf), n, {"kind": "wall", "axis": axis, "at_m": offset, "material": name, "albedo": alb})
        name, alb = _pick_material(rng)
        hit(np.full_like(rx, back), (0.0, 0.0, -1.0), {"kind": "wall", "axis": "z", "at_m": back, "material": name, "albedo": alb})
        for _ in range(int(rng.integers(1, 5))):
            size = rng.uniform(0.2, 1.2, 3)
            cz = rng.uniform(0.8, back - 0.5)
            cx = rng.uniform(-half_w + size[0] / 2, half_w - size[0] / 2)
            cy = half_h - cam_y - size[1] / 2 if rng.random() < 0.6 else rng.uniform(-0.5, 0.5)
            lo = np.array([cx, cy, cz]) - size / 2
            hi = np.array([cx, cy, cz]) + size / 2
            ts = []
            for d_ray, a, b in ((rx, lo[0], hi[0]), (ry, lo[1], hi[1]), (np.ones_like(rx), lo[2], hi[2])):
                t1, t2 = a / d_ray, b / d_ray
                ts.append((np.minimum(t1, t2), np.maximum(t1, t2)))
            tn = np.stack([t[0] for t in ts])
            tf = np.stack([t[1] for t in ts])
            t_near, t_far = np.nanmax(tn, axis=0), np.nanmin(tf, axis=0)
            ok = (t_near <= t_far) & (t_near > 1e-3)
            face = np.argmax(tn, axis=0)  # which slab the ray enters through
            z = np.where(ok, t_near, np.inf)
            name, alb = _pick_material(rng)
            desc = {"kind": "box", "min_m": lo.round(4).tolist(), "max_m": hi.round(4).tolist(), "material": name, "albedo": alb}
            before = depth.copy()
            hit(z, (0.0, 0.0, 0.0), desc)
            won = depth < before
            rays = np.stack([rx, ry, np.ones_like(rx)], -1)
            n_box = np.zeros((height, width, 3))
            for ax in range(3):
                sel = won & (face == ax)
                n_box[sel, ax] = -np.sign(rays[sel, ax])
            normal[won] = n_box[won]

    albedo_of = np.array([s["albedo"] for s in surfaces])
    mat_of = np.array([MATERIALS[s["material"]] for s in surfaces], np.uint8)
    colour_of = rng.uniform(0.3, 1.0, (len(surfaces), 3))
    albedo = albedo_of[surf].astype(np.float32)
    material = mat_of[surf]
    rays = np.stack([rx, ry, np.ones_like(rx)], -1)
    cos = np.abs((normal * rays).sum(-1)) / np.linalg.norm(rays, axis=-1)
    shade = (0.25 + 0.75 * cos)[..., None] * albedo[..., None] * colour_of[surf]
    shade *= 1.0 + 0.08 * rng.standard_normal((height, width, 1))
    rgb = np.clip(shade * 255.0 / max(float(albedo_of.max()), 1e-3), 0, 255).astype(np.uint8)
    # "generator" names the function's home when the first shards were written; it is stored in
    # every shard's scene record, so it stays (shards stay byte-identical for the same seed).
    scene = {"generator": "dtofsim.generate.sources.synthetic_frame", "seed": int(seed), "fov_x_deg": float(np.rad2deg(fov_x)), "surfaces": surfaces}
    return Frame(
        rgb=rgb,
        depth=depth.astype(np.float32),
        intrinsics=k,
        albedo=albedo,
        normals=normal.astype(np.float32),
        material=material,
        source=f"synthetic[{index}]",
        scene=scene,
    )
