"""Mitsuba scene + camera → `dtofsim.Frame` (path-traced RGB and AOV ground truth)."""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from dtofsim.frame import Frame
from dtofsim.generate.resources import DEFAULT_SPP, check_render

from .aovs import render_buffers, render_rgb
from .camera import Camera, look_at
from .variant import use_variant

__all__ = ["frame_from_scene", "procedural_camera", "procedural_frame"]

log = logging.getLogger(__name__)


def frame_from_scene(scene: Any, camera: Camera, *, spp: int, seed: int, units_to_m: float,
                     source: str, description: dict[str, Any], max_depth: int = 8) -> Frame:
    """Render RGB (`spp` samples, sampler seed `seed`) and the ground-truth buffers into a Frame."""
    import mitsuba as mi

    buffers = render_buffers(scene, camera, units_to_m=units_to_m)
    rgb = render_rgb(scene, camera, spp=spp, seed=seed, max_depth=max_depth)
    description = {**description, "camera_render": camera.describe(), "variant": mi.variant(),
                   "spp": int(spp), "render_seed": int(seed), "max_depth": int(max_depth)}
    return Frame(rgb=rgb, depth=buffers.depth_m, intrinsics=camera.intrinsics(), albedo=buffers.albedo,
                 normals=buffers.normals, material=buffers.material, source=source, scene=description)


def procedural_camera(desc: dict[str, Any], width: int, height: int) -> Camera:
    """The camera of a procedural description at `width`×`height` pixels."""
    cam = desc["camera"]
    return Camera(to_world=look_at(np.array(cam["origin_m"]), np.array(cam["target_m"]), np.array(cam["up"])),
                  x_fov_deg=float(cam["x_fov_deg"]), width=int(width), height=int(height),
                  near_clip=1e-3, far_clip=100.0)


def procedural_frame(seed: int, width: int = 640, height: int = 480, spp: int = DEFAULT_SPP, *,
                     max_depth: int = 8, variant: str | None = None) -> Frame:
    """A Frame of the procedural room drawn from `seed` (the embedded default source; no files).

    The same seed gives the same description and the same image bytes (the path tracer is seeded
    with `seed` too). `Frame.scene` holds the description, which `build_scene` re-renders.
    """
    from .procedural import build_scene, describe_room

    _check_size(width, height, spp, seed)
    use_variant(variant)
    desc = describe_room(seed)
    scene = build_scene(desc)
    camera = procedural_camera(desc, width, height)
    return frame_from_scene(scene, camera, spp=spp, seed=seed, units_to_m=1.0,
                            source=f"procedural:{seed}", description=desc, max_depth=max_depth)


RENDER_SEED_LIMIT = 2**32
"""The path tracer's sampler seed is a 32-bit unsigned integer (Mitsuba `render(seed=...)`)."""


def _check_size(width: int, height: int, spp: int, seed: int = 0) -> None:
    """Refuse what Mitsuba cannot render before it starts: sizes below 1, more samples than one
    pass takes or more image than memory holds (`dtofsim.generate.resources.check_render`), and
    seeds outside its 32-bit sampler seed."""
    for name, value in (("width", width), ("height", height), ("spp", spp)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < RENDER_SEED_LIMIT:
        raise ValueError(f"seed: expected an integer with 0 ≤ seed < 2^32 (the path tracer's seed), got {seed!r}")
    check_render(int(width), int(height), int(spp))
