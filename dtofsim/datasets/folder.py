"""`folder` adapter: any RGB-D folder described by glob patterns (Redwood, TUM, ClearGrasp, ...).

Keys (besides the common ones; `depth_scale` is required because a folder implies no unit):

| key | meaning |
|---|---|
| `rgb` | glob for colour images, relative to root (jpg/png 8 or 16 bit, exr, npy) — required |
| `depth` | glob for depth files (PNG16/PGM/TIFF, EXR, NPY, PFM) — required |
| `exr_channel` | EXR channel holding depth (default: the only one, else Z, Y, depth, R) |
| `albedo` | optional glob of diffuse-reflectance images (grey or RGB → mean) |
| `semantics` | optional glob of integer label images; `materials` maps label ids → classes |
| `split_file` | optional text file (relative to root) of sample names, one per line; keeps the items whose colour file stem is listed |
| `intrinsics` / `intrinsics_file` | camera K (required) |

Files of each role are sorted by path and paired in order; the counts must match.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..frame import Frame
from .base import (
    DatasetError,
    FrameSequence,
    Item,
    check_same_shape,
    make_frame,
    materials_from_semantics,
    raw_to_planar_depth,
    reading,
)
from .entry import INTRINSICS_KEYS, REQUIRED, Entry, Key
from .readers import read_albedo, read_depth, read_rgb
from .registry import register

KEYS = {
    "rgb": Key((str,), REQUIRED, help="glob of colour images"),
    "depth": Key((str,), REQUIRED, help="glob of depth files"),
    "exr_channel": Key((str,), None, help="EXR depth channel"),
    "albedo": Key((str,), None, help="glob of albedo images"),
    "semantics": Key((str,), None, help="glob of label images"),
    "split_file": Key((str,), None, help="text file of sample names"),
    **INTRINSICS_KEYS,
}


def glob_files(entry: Entry, key: str) -> list[Path]:
    """Sorted files matching the entry's glob `key`; an error naming the entry if none match."""
    pattern = entry.options[key]
    files = sorted(p for p in entry.root.glob(pattern) if p.is_file())
    if not files:
        raise entry.fail(f"{key} pattern '{pattern}' matches no file under {entry.root}")
    return files


def parse_material_ids(entry: Entry, defaults: dict[int, str]) -> dict[int, int]:
    """`materials` keys as integer label ids (an error naming the key if one is not an integer)."""
    out = {}
    for k, code in entry.material_codes(defaults).items():
        try:
            out[int(k)] = code
        except ValueError:
            raise entry.fail(f"materials key '{k}' must be an integer label id") from None
    return out


def read_split_names(entry: Entry) -> set[str] | None:
    rel = entry.options.get("split_file")
    if rel is None:
        if entry.options.get("split") is not None:
            raise entry.fail("'split' needs 'split_file' for the folder adapter")
        return None
    path = entry.path(rel)
    with entry.context("split_file"), reading(path, "split_file"):
        lines = path.read_text(encoding="utf-8").splitlines()
    return {Path(s.strip()).stem for s in lines if s.strip() and not s.lstrip().startswith("#")}


@register("folder", keys=KEYS, defaults={"depth_scale": REQUIRED})
def open_folder(entry: Entry) -> FrameSequence:
    entry.require_root()
    roles = ["rgb", "depth"] + [r for r in ("albedo", "semantics") if entry.options.get(r)]
    files = {r: glob_files(entry, r) for r in roles}
    counts = {r: len(v) for r, v in files.items()}
    if len(set(counts.values())) > 1:
        detail = ", ".join(f"{r} {n} ('{entry.options[r]}')" for r, n in counts.items())
        n = min(counts.values())
        first = next((i for i in range(n) if len({files[r][i].stem for r in roles}) > 1), n)
        hint = ", ".join(f"{r} {files[r][first] if first < len(files[r]) else '(none)'}" for r in roles)
        raise entry.fail(f"file counts differ: {detail}; first unpaired item #{first}: {hint}")
    items = [Item({r: files[r][i] for r in roles}) for i in range(counts["rgb"])]
    names = read_split_names(entry)
    if names is not None:
        items = [it for it in items if it.files["rgb"].stem in names]
        if not items:
            raise entry.fail(f"no colour file stem is listed in split_file {entry.path(entry.options['split_file'])}")
    with entry.context("intrinsics"):
        k = entry.intrinsics()
    mapping = parse_material_ids(entry, {}) if "semantics" in roles else {}
    return FrameSequence(entry, items, lambda item: load_item(entry, item, k, mapping))


def load_item(entry: Entry, item: Item, k: np.ndarray, mapping: dict[int, int]) -> Frame:
    opt = entry.options
    f = item.files
    with reading(f["rgb"], "rgb"):
        rgb = read_rgb(f["rgb"])
    with reading(f["depth"], "depth"):
        raw = read_depth(f["depth"], opt.get("exr_channel"))
    shapes = {"rgb": (rgb.shape, f["rgb"]), "depth": (raw.shape, f["depth"])}
    albedo = labels = None
    if "albedo" in f:
        with reading(f["albedo"], "albedo"):
            albedo = read_albedo(f["albedo"], opt.get("exr_channel"))
        shapes["albedo"] = (albedo.shape, f["albedo"])
    if "semantics" in f:
        with reading(f["semantics"], "semantics"):
            labels = read_depth(f["semantics"])
        if not np.issubdtype(labels.dtype, np.integer):
            raise DatasetError(f"{f['semantics']}: semantic labels must be integers, got {labels.dtype}")
        shapes["semantics"] = (labels.shape, f["semantics"])
    check_same_shape(entry, shapes)
    depth = raw_to_planar_depth(raw, entry, k, f["depth"])
    material = None
    if labels is not None:
        from ..materials import MATERIALS

        material = materials_from_semantics(
            labels, mapping, MATERIALS[opt["default_material"]], albedo, opt["dark_albedo"]
        )
    return make_frame(
        entry,
        f"{entry.name}:{f['depth']}",
        rgb=rgb,
        depth=depth,
        intrinsics=k,
        albedo=albedo,
        material=material,
    )
