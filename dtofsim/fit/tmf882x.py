"""Reader for ams TMF882x histogram captures with a reference distance (`--format tmf882x-json`).

The format is the plane-sweep JSON of the ICCP 2025 single-photon summer school (a TMF8820 on a
robot arm facing a flat plane; docs/PROFILES.md §4): a JSON list, one record per pose, each with

- ``hists``: (zones, bins) raw photon counts per zone (TMF8820 3×3 mode: 9 × 128, row-major,
  zone 4 the centre), as the device's histogram dump gives them (24-bit sums, not shifted);
- ``reference_hist``: (bins,) the internal reference SPAD's histogram: the laser pulse as the
  device sees it, whose peak the device takes as its distance zero;
- ``dist_to_plane``: the reference distance in metres (sensor to plane, perpendicular);
- ``distances[0].depths_1`` / ``confs_1``: the on-device distance of the first target per zone
  in mm and its confidence (0–255; 0 = no target), optionally ``depths_2`` / ``confs_2``;
- ``pose``: optional 4×4 sensor pose from the arm (metres).

`read_tmf882x_json` returns a `HistogramCapture` of arrays; every malformed record fails with the
file, the record index and the field.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .logs import LogError

__all__ = ["HISTOGRAM_FORMATS", "HistogramCapture", "concat_captures", "is_tmf882x_json", "read_tmf882x_json"]

HISTOGRAM_FORMATS = ("tmf882x-json",)
"""Capture formats that hold raw per-zone histograms (fitted by `dtofsim.fit.histfit`)."""


@dataclass(frozen=True)
class HistogramCapture:
    """Per-zone histograms of a static target at known distances, one record per distance.

    Attributes:
        source: the file read.
        rows, cols: the zone grid (3×3 for 9 zones).
        hists: (N, Z, B) photon counts per record, zone (row-major) and bin.
        reference: (N, B) the reference SPAD's histogram per record.
        distance_m: (N,) reference distance to the plane (perpendicular, metres).
        device_range_m: (N, Z) the device's own first-target distance (NaN where confidence 0).
        confidence: (N, Z) the device's confidence (0–255).
    """

    source: str
    rows: int
    cols: int
    hists: np.ndarray
    reference: np.ndarray
    distance_m: np.ndarray
    device_range_m: np.ndarray
    confidence: np.ndarray

    @property
    def n_records(self) -> int:
        return int(self.distance_m.size)

    @property
    def bins(self) -> int:
        return int(self.hists.shape[2])

    @property
    def centre_zone(self) -> int:
        return (self.rows // 2) * self.cols + self.cols // 2

    def subset(self, index: np.ndarray) -> HistogramCapture:
        """The records `index` (e.g. every other distance, for cross-validation)."""
        i = np.asarray(index, np.int64)
        return HistogramCapture(self.source, self.rows, self.cols, self.hists[i], self.reference[i],
                                self.distance_m[i], self.device_range_m[i], self.confidence[i])


def _grid(zones: int, where: str) -> tuple[int, int]:
    side = int(round(math.sqrt(zones)))
    if side * side != zones:
        raise LogError(f"{where}: {zones} zone histograms do not form a square grid (TMF882x: 9 for 3×3, 16 for 4×4)")
    return side, side


def _numbers(value: Any, where: str, shape: tuple[int, ...] | None = None) -> np.ndarray:
    try:
        arr = np.asarray(value, np.float64)
    except (TypeError, ValueError):
        raise LogError(f"{where}: expected numbers, got {str(value)[:60]!r}") from None
    if shape is not None and arr.shape != shape:
        raise LogError(f"{where}: expected shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise LogError(f"{where}: holds a value that is not a finite number")
    return arr


def is_tmf882x_json(path: str | Path) -> bool:
    """Whether `path` looks like a TMF882x histogram capture (a .json list whose first record has
    ``hists``); used to guess `--format`."""
    p = Path(path)
    if p.suffix != ".json" or not p.is_file():
        return False
    with p.open("rb") as fh:
        head = fh.read(4096)
    return head.lstrip().startswith(b"[") and (b'"hists"' in head or b'"reference_hist"' in head)


def read_tmf882x_json(path: str | Path) -> HistogramCapture:
    """Read a TMF882x plane-sweep JSON capture (see the module docstring)."""
    p = Path(path)
    try:
        records = json.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise LogError(f"{p}: cannot read: {exc.strerror}") from None
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise LogError(f"{p}: not a TMF882x JSON capture (not JSON: {exc})") from None
    if not isinstance(records, list) or not records:
        raise LogError(f"{p}: not a TMF882x JSON capture: expected a non-empty list of records")
    hists, refs, dist, dev, conf = [], [], [], [], []
    shape: tuple[int, int] | None = None
    for i, rec in enumerate(records):
        where = f"{p}: record {i}"
        if not isinstance(rec, dict):
            raise LogError(f"{where}: expected an object with 'hists', 'reference_hist', 'dist_to_plane'")
        for key in ("hists", "reference_hist", "dist_to_plane"):
            if key not in rec:
                raise LogError(f"{where}: field '{key}' is missing (fields: {', '.join(sorted(rec))})")
        h = _numbers(rec["hists"], f"{where}: field 'hists'", shape)
        if h.ndim != 2 or h.shape[1] < 8:
            raise LogError(f"{where}: field 'hists': expected (zones, bins) counts, got shape {h.shape}")
        shape = (h.shape[0], h.shape[1])
        if (h < 0).any():
            raise LogError(f"{where}: field 'hists': photon counts must not be negative")
        ref = _numbers(rec["reference_hist"], f"{where}: field 'reference_hist'", (shape[1],))
        d = rec["dist_to_plane"]
        if isinstance(d, bool) or not isinstance(d, int | float) or not math.isfinite(d) or d <= 0:
            raise LogError(f"{where}: field 'dist_to_plane': expected a positive distance in metres, got {d!r}")
        depth = np.full(shape[0], np.nan)
        cf = np.zeros(shape[0])
        dists = rec.get("distances")
        if isinstance(dists, list) and dists and isinstance(dists[0], dict) and "depths_1" in dists[0]:
            depth = _numbers(dists[0]["depths_1"], f"{where}: field 'distances[0].depths_1'", (shape[0],)) / 1000.0
            cf = (_numbers(dists[0]["confs_1"], f"{where}: field 'distances[0].confs_1'", (shape[0],))
                  if "confs_1" in dists[0] else np.full(shape[0], 255.0))
        hists.append(h)
        refs.append(ref)
        dist.append(float(d))
        dev.append(np.where(cf > 0, depth, np.nan))
        conf.append(cf)
    assert shape is not None
    rows, cols = _grid(shape[0], str(p))
    return HistogramCapture(source=str(p), rows=rows, cols=cols, hists=np.stack(hists), reference=np.stack(refs),
                            distance_m=np.array(dist), device_range_m=np.stack(dev), confidence=np.stack(conf))


def concat_captures(captures: list[HistogramCapture]) -> HistogramCapture:
    """Several captures of one device as one (records kept in order)."""
    if not captures:
        raise LogError("no capture given")
    first = captures[0]
    for c in captures[1:]:
        if (c.rows, c.cols, c.bins) != (first.rows, first.cols, first.bins):
            raise LogError(f"{c.source}: {c.rows}×{c.cols} zones of {c.bins} bins, but {first.source} has "
                           f"{first.rows}×{first.cols} of {first.bins}")
    if len(captures) == 1:
        return first
    cat = lambda name: np.concatenate([getattr(c, name) for c in captures])  # noqa: E731
    return HistogramCapture(" + ".join(c.source for c in captures), first.rows, first.cols, cat("hists"),
                            cat("reference"), cat("distance_m"), cat("device_range_m"), cat("confidence"))
