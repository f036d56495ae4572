"""`zju-l5` adapter: ZJU-L5 (DELTAR, Li et al., ECCV 2022), the DEPTHOR++ real-sensor test set:
RealSense RGB-D frames with the zones of an ST VL53L5CX recorded at the same time.

Layout: `<root>/data.json` = {"train": [...], "test": [{"filename": "scene/ts.h5"}, ...]} (key
`split_json`; `split` default "test"), paths relative to root. Each h5 file holds
    rgb        (480, 640, 3) uint8
    depth      (480, 640) float, planar metres (RealSense ground truth), 0 = unknown
    hist_data  (64, 2) float: per zone [mean, sigma] of the distance distribution, metres
    fr         (64, 4) zone rectangles [y0, x0, y1, x1] in RGB pixels, half-open pixel slices
               (rows y0 ≤ y < y1, as DELTAR slices them; may pass the image edge)
    mask       (64,) bool: the zone reported a target
Zones are in row-major 8×8 order. Default intrinsics: fx 611.2, fy 609.6, cx 323.4, cy 244.9.

The real zones come back as a `dtofsim.Measurement` through `ds.measurement(i)` or
`frame, meas = ds.pair(i)` (one file read); they are never simulated. Assumptions, stated:
  * `depth` = `range` = the zone's mean distance: the file has no sensor-to-camera extrinsics and
    DELTAR compares this value with planar depth directly, so no radial → planar conversion;
  * `sigma` = the recorded sigma; `uv` = the centre of the zone's rectangle (unclipped) in
    dtofsim's pixel-centre convention: ((x0 + x1)/2 - ½, (y0 + y1)/2 - ½) for a half-open slice;
  * `valid` = `mask` and a finite, positive mean; `label` = 0 where valid and LOW_SIGNAL where the
    sensor reported nothing (a real capture has no finer cause labels); `signal`, `ambient` = NaN (not recorded); no histogram, no further targets.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..frame import Frame, intrinsics_matrix
from ..labels import ACCURATE, LOW_SIGNAL
from ..measurement import Measurement
from .base import FrameSequence, Item, make_frame, raw_to_planar_depth, reading
from .entry import INTRINSICS_KEYS, DatasetError, Entry, Key
from .registry import register

ZJU_K = intrinsics_matrix(611.2, 609.6, 323.4, 244.9)
ZONES = (8, 8)

KEYS = {
    "split_json": Key((str,), "data.json", help="split list"),
    **INTRINSICS_KEYS,
}


def _read(path: Path) -> dict[str, np.ndarray]:
    import h5py

    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    n = ZONES[0] * ZONES[1]
    want = {"rgb": None, "depth": None, "hist_data": (n, 2), "fr": (n, 4), "mask": (n,)}
    out = {}
    with h5py.File(path, "r") as h:
        for key, shape in want.items():
            if key not in h:
                raise KeyError(f"{path}: no dataset '{key}' (has {sorted(h)})")
            a = np.asarray(h[key][()])
            if shape is not None and a.shape != shape:
                a = a.reshape(-1, *shape[1:]) if a.size == int(np.prod(shape)) else a
                if a.shape != shape:
                    raise ValueError(f"{path}: '{key}' has shape {a.shape}, expected {shape}")
            out[key] = a
    return out


class ZjuL5Sequence(FrameSequence):
    """Frames of ZJU-L5 with the recorded VL53L5CX measurement of each (`measurement`, `pair`)."""

    has_measurements = True

    def __init__(self, entry: Entry, items: list[Item], k: np.ndarray) -> None:
        super().__init__(entry, items, lambda item: self._frame(item, _read_item(item)))
        self._k = k

    def _data(self, index: int) -> tuple[Item, dict[str, np.ndarray]]:
        item = self._items[self._index(index)]
        with self.entry.context(f"item {index}"), reading(item.files["h5"], "ZJU-L5 h5"):
            return item, _read(item.files["h5"])

    def measurement(self, index: int) -> Measurement:
        item, data = self._data(index)
        with self.entry.context(f"item {index}"):
            return to_measurement(data, item.files["h5"])

    def pair(self, index: int) -> tuple[Frame, Measurement]:
        item, data = self._data(index)
        with self.entry.context(f"item {index}"):
            return self._frame(item, data), to_measurement(data, item.files["h5"])

    def _frame(self, item: Item, data: dict[str, np.ndarray]) -> Frame:
        path = item.files["h5"]
        k = self._k
        rgb = np.asarray(data["rgb"])
        if rgb.dtype != np.uint8:
            raise DatasetError(f"{path}: 'rgb' must be uint8, got {rgb.dtype}")
        depth = raw_to_planar_depth(data["depth"], self.entry, k, f"{path}[depth]")
        return make_frame(
            self.entry, f"{self.entry.name}:{path}", rgb=rgb, depth=depth, intrinsics=k,
            scene={"dataset": "zju-l5", "file": item.extra["key"]},
        )


def to_measurement(data: dict[str, np.ndarray], path: Path) -> Measurement:
    """The recorded zones of one ZJU-L5 file as a real `Measurement` (see the module docstring)."""
    rows, cols = ZONES
    hist = np.asarray(data["hist_data"], np.float64)
    mean, sig = hist[:, 0], hist[:, 1]
    fr = np.asarray(data["fr"], np.float64)
    valid = np.asarray(data["mask"]).astype(bool) & np.isfinite(mean) & (mean > 0)
    d = np.where(valid, mean, np.nan).astype(np.float32).reshape(rows, cols)
    uv = np.stack([(fr[:, 1] + fr[:, 3]) / 2, (fr[:, 0] + fr[:, 2]) / 2], axis=1) - 0.5  # slice → pixel centres
    uv = uv.astype(np.float32)
    nan = np.full((rows, cols), np.nan, np.float32)
    h, w = np.asarray(data["rgb"]).shape[:2]
    return Measurement(
        depth=d,
        range=d.copy(),
        valid=valid.reshape(rows, cols),
        label=np.where(valid, ACCURATE, LOW_SIGNAL).astype(np.uint8).reshape(rows, cols),
        uv=uv.reshape(rows, cols, 2),
        sigma=np.where(valid, sig, np.nan).astype(np.float32).reshape(rows, cols),
        signal=nan.copy(),
        ambient=nan.copy(),
        targets=d[..., None].copy(),
        image_shape=(int(h), int(w)),
        histogram=None,
        config=f"real VL53L5CX capture (ZJU-L5) from {path}; depth = range = recorded zone mean distance",
    )


@register("zju-l5", keys=KEYS, defaults={"split": "test", "invalid_depth": 0})
def open_zju_l5(entry: Entry) -> FrameSequence:
    entry.require_root()
    path = entry.path(entry.options["split_json"])
    split = entry.options["split"]
    with entry.context("split_json"), reading(path, "split list"):
        lists = json.loads(path.read_text(encoding="utf-8"))
        if split not in lists:
            raise KeyError(f"split '{split}' not in {path}; splits: {sorted(lists)}")
        names = [rec["filename"] for rec in lists[split]]
    if not names:
        raise entry.fail(f"split '{split}' of {path} is empty")
    items = [Item({"h5": entry.path(n)}, {"key": n}) for n in names]
    return ZjuL5Sequence(entry, items, entry.intrinsics(ZJU_K))


def _read_item(item: Item) -> dict[str, np.ndarray]:
    with reading(item.files["h5"], "ZJU-L5 h5"):
        return _read(item.files["h5"])
