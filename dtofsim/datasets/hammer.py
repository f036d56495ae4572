"""`hammer` adapter: HAMMER (Jung et al., "Is my depth ground-truth good enough?", ICCV 2023),
a multi-sensor RGB-D set of table-top scenes with many specular and transparent objects.

Assumed layout (the released folders; not checked against a download here):
    <root>/<scene>/<camera>/rgb/NNNNNN.png
    <root>/<scene>/<camera>/<depth_folder>/NNNNNN.png      16-bit PNG, millimetres, 0 = unknown
with `scene` matching `scenes` ("scene*"), `camera` the capture rig folder ("polarization"; set
"" when rgb/ sits directly in the scene) and `depth_folder` "_gt" (rendered ground truth) or a
sensor's own depth: "depth_l515", "depth_d435", "depth_tof". Colour and depth are paired by file
stem; a stem present in one folder only is an error naming it.

Intrinsics: `intrinsics` = {fx, fy, cx, cy}, or `intrinsics_file` read from each
`<scene>/<camera>/` folder (e.g. "intrinsics.txt": a 3×3 matrix or fx fy cx cy). Depth is planar,
`depth_scale` 0.001 and `invalid_depth` 0 by default.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

from ..frame import Frame
from .base import FrameSequence, Item, check_same_shape, make_frame, raw_to_planar_depth, reading
from .entry import INTRINSICS_KEYS, Entry, Key
from .readers import read_depth, read_intrinsics_file, read_rgb
from .registry import register

KEYS = {
    "scenes": Key((str,), "scene*", help="glob of scene folders"),
    "camera": Key((str,), "polarization", help="rig folder inside a scene"),
    "rgb_folder": Key((str,), "rgb", help="colour folder"),
    "depth_folder": Key((str,), "_gt", help="depth folder (_gt, depth_l515, depth_d435, depth_tof)"),
    "pattern": Key((str,), "*.png", help="file glob inside the folders"),
    **INTRINSICS_KEYS,
}


def pair_by_stem(entry: Entry, rgb: list[Path], depth: list[Path], where: Path) -> list[tuple[Path, Path]]:
    """Colour/depth pairs with the same stem; an error naming the first unpaired file."""
    by_stem = {p.stem: p for p in depth}
    rgb_stems = {p.stem for p in rgb}
    lonely = [p for p in rgb if p.stem not in by_stem] + [p for p in depth if p.stem not in rgb_stems]
    if lonely:
        raise entry.fail(
            f"{len(rgb)} colour and {len(depth)} depth files in {where} do not pair by name; "
            f"no partner for {lonely[0]}"
        )
    return [(p, by_stem[p.stem]) for p in rgb]


@register("hammer", keys=KEYS, defaults={"depth_scale": 0.001, "invalid_depth": 0})
def open_hammer(entry: Entry) -> FrameSequence:
    entry.require_root()
    opt = entry.options
    scenes = sorted(p for p in entry.root.glob(opt["scenes"]) if p.is_dir())
    if not scenes:
        raise entry.fail(f"scenes pattern '{opt['scenes']}' matches no folder under {entry.root}")
    items = []
    for scene in scenes:
        cam = scene / opt["camera"] if opt["camera"] else scene
        rgb = sorted((cam / opt["rgb_folder"]).glob(opt["pattern"]))
        depth = sorted((cam / opt["depth_folder"]).glob(opt["pattern"]))
        if not rgb or not depth:
            missing = cam / (opt["rgb_folder"] if not rgb else opt["depth_folder"])
            raise entry.fail(f"no '{opt['pattern']}' files in {missing}")
        for r, d in pair_by_stem(entry, rgb, depth, cam):
            items.append(Item({"rgb": r, "depth": d}, {"camera_dir": cam, "scene": scene.name}))
    k_fixed = entry.intrinsics() if opt.get("intrinsics") is not None else None
    if k_fixed is None and opt.get("intrinsics_file") is None:
        raise entry.fail("needs intrinsics = {fx, fy, cx, cy} or intrinsics_file (per scene camera folder)")

    @lru_cache(maxsize=256)
    def scene_k(cam_dir: Path) -> np.ndarray:
        path = cam_dir / opt["intrinsics_file"]
        with reading(path, "intrinsics_file"):
            return read_intrinsics_file(path)

    def load(item: Item) -> Frame:
        k = k_fixed if k_fixed is not None else scene_k(item.extra["camera_dir"])
        return load_pair(entry, item, k)

    return FrameSequence(entry, items, load)


def load_pair(entry: Entry, item: Item, k: np.ndarray, material: np.ndarray | None = None) -> Frame:
    """Read one colour/depth pair (shared by `hammer` and `mirror3d`)."""
    f = item.files
    with reading(f["rgb"], "rgb"):
        rgb = read_rgb(f["rgb"])
    with reading(f["depth"], "depth"):
        raw = read_depth(f["depth"])
    shapes = {"rgb": (rgb.shape, f["rgb"]), "depth": (raw.shape, f["depth"])}
    if material is not None:
        shapes["mask"] = (material.shape, f.get("mask", f["depth"]))
    check_same_shape(entry, shapes)
    depth = raw_to_planar_depth(raw, entry, k, f["depth"])
    scene = {"dataset": entry.adapter}
    if "scene" in item.extra:
        scene["scene"] = str(item.extra["scene"])
    return make_frame(entry, f"{entry.name}:{f['depth']}", rgb=rgb, depth=depth, intrinsics=k, material=material, scene=scene)
