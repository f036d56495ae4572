"""`mirror3d` adapter: Mirror3D (Tan et al., 3DV 2021), NYUv2 / Matterport3D / ScanNet frames with
mirrors, their masks and depth refined on the mirror surface.

Assumed layout (one source per entry; `root` is e.g. `mirror3d_data/nyu`):
    <root>/mirror_color_images/<name>.jpg
    <root>/mirror_instance_mask_precise/<name>.png    instance mask, > 0 (any channel) = mirror
    <root>/refined_sensorD_precise/<name>.png         16-bit depth, planar, 0 = unknown
Folders are keys (`rgb_folder`, `mask_folder`, `depth_folder`; use the `_coarse` or `raw_sensorD`
variants by naming them). Files pair by stem. Mirror pixels get material class `mirror`; all
others `default_material` ("unknown" here: Mirror3D says nothing about them).

`depth_scale` is required: Mirror3D's depth shift is 1000 per metre for NYUv2 and ScanNet
(0.001) and 4000 for Matterport3D (0.00025). Intrinsics are required (NYUv2: fx 518.86,
fy 519.47, cx 325.58, cy 253.74).
"""

from __future__ import annotations

import numpy as np

from ..frame import Frame
from ..materials import MATERIALS
from .base import FrameSequence, Item, reading
from .entry import INTRINSICS_KEYS, REQUIRED, Entry, Key
from .hammer import load_pair, pair_by_stem
from .readers import read_mask
from .registry import register

KEYS = {
    "rgb_folder": Key((str,), "mirror_color_images", help="colour folder"),
    "mask_folder": Key((str,), "mirror_instance_mask_precise", help="mirror mask folder"),
    "depth_folder": Key((str,), "refined_sensorD_precise", help="depth folder"),
    **INTRINSICS_KEYS,
}


@register("mirror3d", keys=KEYS, defaults={"depth_scale": REQUIRED, "invalid_depth": 0, "default_material": "unknown"})
def open_mirror3d(entry: Entry) -> FrameSequence:
    entry.require_root()
    opt = entry.options
    files = {}
    for role in ("rgb", "mask", "depth"):
        folder = entry.root / opt[f"{role}_folder"]
        files[role] = sorted(p for p in folder.glob("*") if p.is_file() and p.suffix.lower() in (".png", ".jpg", ".jpeg"))
        if not files[role]:
            raise entry.fail(f"no image in {folder}")
    pairs = pair_by_stem(entry, files["rgb"], files["depth"], entry.root)
    masks = {p.stem: p for p in files["mask"]}
    items = []
    for rgb, depth in pairs:
        if rgb.stem not in masks:
            raise entry.fail(f"no mirror mask for {rgb} in {entry.root / opt['mask_folder']}")
        items.append(Item({"rgb": rgb, "depth": depth, "mask": masks[rgb.stem]}))
    with entry.context("intrinsics"):
        k = entry.intrinsics()

    def load(item: Item) -> Frame:
        with reading(item.files["mask"], "mirror mask"):
            mirror = read_mask(item.files["mask"])
        material = np.where(mirror, MATERIALS["mirror"], MATERIALS[opt["default_material"]]).astype(np.uint8)
        return load_pair(entry, item, k, material)

    return FrameSequence(entry, items, load)
