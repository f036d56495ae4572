"""Ground-truth buffers from a Mitsuba scene: planar depth, albedo, camera-frame normals, materials.

One AOV render at one sample per pixel, taken exactly at the pixel centre (stratified sampler
without jitter) through a box filter, so no value is blended across an edge (Mitsuba's default
Gaussian filter would mix depths and shape ids of neighbouring pixels). The `depth` AOV is the
distance along the ray; planar depth is that times the cosine to the optical axis.

Material classes (`dtofsim.MATERIALS`, used by DEPTHOR++ §III-B specific-region anomalies) come
from the BSDF flags of the hit shape, so any Mitsuba BSDF maps without a name table: transmission
or null (pass-through) lobes → transparent; only delta reflection → mirror; glossy reflection
without a diffuse lobe → glossy; a diffuse lobe → diffuse, or dark where the albedo < 0.05.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from dtofsim.materials import DARK_ALBEDO, MATERIALS, SPECULAR_ALBEDO

from .camera import MI_TO_CV, Camera
from .variant import single_thread

__all__ = ["Buffers", "material_of_flags", "render_buffers", "render_rgb", "render_rgb_linear",
           "shape_materials"]


@dataclass(frozen=True)
class Buffers:
    """Per-pixel ground truth in metres and the camera frame (x right, y down, z forward)."""

    depth_m: np.ndarray  # (H, W) float32 planar, 0 where no surface
    albedo: np.ndarray  # (H, W) float32 in [0, 1]
    normals: np.ndarray  # (H, W, 3) float32 unit, facing the camera; 0 where no surface
    material: np.ndarray  # (H, W) uint8 MATERIALS codes
    shape_index: np.ndarray  # (H, W) int32 index into scene.shapes(), -1 where no surface


def material_of_flags(flags: int) -> int:
    """`MATERIALS` code of a BSDF from its `mi.BSDFFlags` bit set (before the dark test)."""
    # Bit values of mi.BSDFFlags (stable across Mitsuba 3 releases).
    null, diffuse_r, diffuse_t, glossy_r, glossy_t, delta_r, delta_t = 1, 2, 4, 8, 16, 32, 64
    if flags & (diffuse_r | diffuse_t):
        return MATERIALS["diffuse"]
    if flags & (glossy_t | delta_t | null):
        return MATERIALS["transparent"]
    if flags & glossy_r:
        return MATERIALS["glossy"]
    if flags & delta_r:
        return MATERIALS["mirror"]
    return MATERIALS["unknown"]


def shape_materials(scene: Any) -> np.ndarray:
    """(n_shapes,) uint8 material code per entry of `scene.shapes()`."""
    return np.array(
        [material_of_flags(int(s.bsdf().flags())) if s.bsdf() is not None else 0 for s in scene.shapes()],
        dtype=np.uint8,
    )


def _shape_lookup(mi: Any, scene: Any, raw: np.ndarray) -> np.ndarray:
    """Map the `shape_index` AOV to indices of `scene.shapes()` (-1 = no hit).

    LLVM variants write internal registry ids that change between loads; scalar ones write the
    index + 1 (0 = miss), as checked on the tutorial Cornell box.
    """
    raw = np.rint(raw).astype(np.int64)
    n = len(scene.shapes())
    if mi.variant().startswith("scalar"):
        idx = raw - 1
        idx[(idx < 0) | (idx >= n)] = -1
        return idx.astype(np.int32)
    import drjit as dr

    ids = np.asarray(dr.reinterpret_array(mi.UInt32, scene.shapes_dr()), dtype=np.int64)
    table = np.full(max(int(ids.max()), int(raw.max()), 0) + 1, -1, dtype=np.int32)
    table[ids] = np.arange(n, dtype=np.int32)
    idx = table[np.clip(raw, 0, None)]
    idx[raw <= 0] = -1
    return idx


def render_buffers(scene: Any, camera: Camera, *, units_to_m: float = 1.0) -> Buffers:
    """Render the AOVs of `scene` seen by `camera` and convert them to dtofsim's conventions."""
    import mitsuba as mi

    sensor = mi.load_dict(
        camera.sensor_dict(
            mi,
            film={"type": "hdrfilm", "width": camera.width, "height": camera.height,
                  "rfilter": {"type": "box"}, "pixel_format": "rgb"},
            sampler={"type": "stratified", "sample_count": 1, "jitter": False},
        )
    )
    integrator = mi.load_dict({"type": "aov", "aovs": "dd:depth,nn:sh_normal,al:albedo,si:shape_index"})
    with single_thread():  # the same bytes every run (see variant.single_thread)
        img = np.asarray(mi.render(scene, sensor=sensor, integrator=integrator, spp=1), dtype=np.float64)
    dist, n_world, alb_rgb, raw_shape = img[..., 0], img[..., 1:4], img[..., 4:7], img[..., 7]

    shape_index = _shape_lookup(mi, scene, raw_shape)
    hit = (shape_index >= 0) & np.isfinite(dist) & (dist > 0)
    rays = camera.ray_directions()  # camera frame, unit
    # Mitsuba starts camera rays on the near-clip plane, so the AOV distance misses near/cos.
    depth_m = np.where(hit, (dist * rays[..., 2] + camera.near_clip) * units_to_m, 0.0)

    # World → camera frame: inverse of the (possibly scaled) rotation part, then Mitsuba → OpenCV.
    rot = np.asarray(camera.to_world, dtype=np.float64)[:3, :3]
    n_cam = n_world @ np.linalg.inv(rot).T @ MI_TO_CV.T
    norm = np.linalg.norm(n_cam, axis=-1, keepdims=True)
    n_cam = np.divide(n_cam, norm, out=np.zeros_like(n_cam), where=norm > 1e-12)
    facing_away = np.sum(n_cam * rays, axis=-1) > 0  # two-sided shading: orient towards the camera
    n_cam[facing_away] *= -1
    n_cam[~hit] = 0.0

    albedo = np.clip(alb_rgb.mean(axis=-1), 0.0, 1.0)
    material = np.where(hit, shape_materials(scene)[np.clip(shape_index, 0, None)], MATERIALS["unknown"])
    material = material.astype(np.uint8)
    for code, value in SPECULAR_ALBEDO.items():
        albedo[material == code] = value
    material[(material == MATERIALS["diffuse"]) & (albedo < DARK_ALBEDO)] = MATERIALS["dark"]
    albedo[~hit] = 0.0
    return Buffers(
        depth_m=depth_m.astype(np.float32),
        albedo=albedo.astype(np.float32),
        normals=n_cam.astype(np.float32),
        material=material,
        shape_index=shape_index,
    )


def render_rgb(scene: Any, camera: Camera, *, spp: int, seed: int, max_depth: int = 8) -> np.ndarray:
    """(H, W, 3) uint8 sRGB path-traced image (Gaussian reconstruction filter, `spp` samples)."""
    import mitsuba as mi

    img = render_rgb_linear(scene, camera, spp=spp, seed=seed, max_depth=max_depth)
    bmp = mi.Bitmap(img).convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.UInt8, srgb_gamma=True)
    return np.array(bmp, dtype=np.uint8, copy=True)


def render_rgb_linear(scene: Any, camera: Camera, *, spp: int, seed: int, max_depth: int = 8) -> np.ndarray:
    """(H, W, 3) float32 linear radiance of `render_rgb`, before sRGB quantisation; the same
    bits every run for the same arguments (one Dr.Jit thread, `variant.single_thread`)."""
    import mitsuba as mi

    if spp < 1:
        raise ValueError(f"spp must be >= 1, got {spp}")
    sensor = mi.load_dict(
        camera.sensor_dict(
            mi,
            film={"type": "hdrfilm", "width": camera.width, "height": camera.height,
                  "rfilter": {"type": "gaussian"}, "pixel_format": "rgb"},
            sampler={"type": "independent", "sample_count": int(spp)},
        )
    )
    integrator = mi.load_dict({"type": "path", "max_depth": int(max_depth)})
    with single_thread():  # film accumulation order fixed: same bytes every run (variant.single_thread)
        # mitsuba's stub types seed as UInt32, though its own default is the int 0 (ints convert)
        img = mi.render(scene, sensor=sensor, integrator=integrator, spp=int(spp), seed=int(seed))  # type: ignore[arg-type]
        return np.array(img, dtype=np.float32, copy=True)  # evaluated inside the one-thread block
