"""`nyuv2` adapter: the labelled NYU Depth V2 set (Silberman et al., ECCV 2012), 1449 frames.

`nyu_depth_v2_labeled.mat` is MATLAB v7.3, i.e. HDF5 behind a 512-byte header, read with h5py.
MATLAB writes arrays column-major, so h5py sees them with the axes reversed:
`images` (N, 3, W, H) uint8, `depths` / `rawDepths` (N, W, H) float metres (planar, registered to
the colour camera; `depths` is in-painted, `rawDepths` has 0 = unknown), `labels` (N, W, H)
uint16 indices into `names` (1-based, 0 = unlabelled; 894 classes). Each sample is transposed
back to (H, W[, 3]). Opening reads only the file's header (array shapes, class names); a
sample's pixels are read when it is indexed.

Keys: `file` (default "nyu_depth_v2_labeled.mat", relative to root), `depth_field` ("depths" or
"rawDepths"), `split_file` (the official `splits.mat`, MATLAB v5 with 1-based `trainNdxs` /
`testNdxs`; `split` = "train" or "test"), `intrinsics` (default: the toolbox's colour camera,
fx 518.857901, fy 519.469611, cx 325.582449, cy 253.736166). `materials` maps class *names* (or
1-based ids) to material classes; default mirror → mirror, window → transparent.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..frame import Frame, intrinsics_matrix
from ..materials import MATERIALS
from .base import (
    FrameSequence,
    Item,
    make_frame,
    materials_from_semantics,
    raw_to_planar_depth,
    reading,
)
from .entry import INTRINSICS_KEYS, Entry, Key
from .registry import register

NYU_K = intrinsics_matrix(5.1885790117450188e02, 5.1946961112127485e02, 3.2558244941119034e02, 2.5373616633400465e02)
DEFAULT_MATERIALS = {"mirror": "mirror", "window": "transparent"}

KEYS = {
    "file": Key((str,), "nyu_depth_v2_labeled.mat", help="labelled .mat file"),
    "depth_field": Key((str,), "depths", ("depths", "rawDepths"), "depth dataset"),
    "split_file": Key((str,), None, help="splits.mat"),
    **INTRINSICS_KEYS,
}


def _open_h5(path: Path):
    import h5py

    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    try:
        return h5py.File(path, "r")
    except OSError as exc:
        raise ValueError(f"{path}: not a MATLAB v7.3 (HDF5) file: {exc}") from exc


def _names(h5) -> list[str]:
    """The `names` cell array: HDF5 object references to uint16 character arrays."""
    if "names" not in h5:
        return []
    refs = np.asarray(h5["names"]).reshape(-1)
    return ["".join(map(chr, np.asarray(h5[ref]).reshape(-1))) for ref in refs]


def _split_indices(entry: Entry) -> np.ndarray | None:
    split = entry.options.get("split")
    rel = entry.options.get("split_file")
    if split is None and rel is None:
        return None
    if split not in ("train", "test") or rel is None:
        raise entry.fail("give both split = \"train\"/\"test\" and split_file = \"splits.mat\" (or neither)")
    path = entry.path(rel)
    with entry.context("split_file"), reading(path, "split_file"):
        from scipy.io import loadmat

        idx = np.asarray(loadmat(path)[f"{split}Ndxs"]).reshape(-1).astype(np.int64) - 1
    return idx


def _resolve_materials(entry: Entry, names: list[str]) -> dict[int, int]:
    table = entry.options.get("materials")
    src = DEFAULT_MATERIALS if table is None else table
    lookup = {n: i + 1 for i, n in enumerate(names)}
    out = {}
    for key, mat in src.items():
        if key.isdigit():
            out[int(key)] = MATERIALS[mat]
        elif key in lookup:
            out[lookup[key]] = MATERIALS[mat]
        elif table is not None:
            raise entry.fail(f"materials key '{key}' is not a class name of the labelled set")
    return out


@register("nyuv2", keys=KEYS)
def open_nyuv2(entry: Entry) -> FrameSequence:
    entry.require_root()
    path = entry.path(entry.options["file"])
    field = entry.options["depth_field"]
    with entry.context("labelled file"), reading(path, "NYUv2 labelled .mat"), _open_h5(path) as h5:
        for key in ("images", field):
            if key not in h5:
                raise KeyError(f"no dataset '{key}' (has {sorted(h5)})")
        img, dep = h5["images"].shape, h5[field].shape
        if len(img) != 4 or img[1] != 3 or len(dep) != 3 or dep != (img[0], img[2], img[3]):
            raise ValueError(f"expected images (N, 3, W, H) and {field} (N, W, H), got {img} and {dep}")
        n = img[0]
        has_labels = "labels" in h5
        names = _names(h5) if has_labels else []
    idx = _split_indices(entry)
    indices = np.arange(n) if idx is None else idx
    if indices.size and (indices.min() < 0 or indices.max() >= n):
        raise entry.fail(f"split indices out of range 1..{n} in {entry.options['split_file']}")
    mapping = _resolve_materials(entry, names) if has_labels else {}
    k = entry.intrinsics(NYU_K)
    items = [Item({"depth": path}, {"key": int(i)}) for i in indices]
    return FrameSequence(entry, items, lambda item: load_item(entry, item, k, mapping, has_labels))


def load_item(entry: Entry, item: Item, k: np.ndarray, mapping: dict[int, int], has_labels: bool) -> Frame:
    path, i = item.files["depth"], item.extra["key"]
    field = entry.options["depth_field"]
    with reading(path, f"sample {i}"), _open_h5(path) as h5:
        rgb = np.ascontiguousarray(np.asarray(h5["images"][i]).transpose(2, 1, 0))  # (3,W,H) → (H,W,3)
        raw = np.asarray(h5[field][i]).T
        labels = np.asarray(h5["labels"][i]).T if has_labels else None
    depth = raw_to_planar_depth(raw, entry, k, f"{path}[{field}][{i}]")
    material = None
    if labels is not None:
        material = materials_from_semantics(labels, mapping, MATERIALS[entry.options["default_material"]])
    return make_frame(
        entry,
        f"{entry.name}:{path}[{i}]",
        rgb=rgb.astype(np.uint8),
        depth=depth,
        intrinsics=k,
        material=material,
        scene={"dataset": "nyuv2", "index": i},
    )
