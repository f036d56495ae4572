"""What every dataset adapter shares: the error type, the lazy Frame sequence and the raw → metres
conversion (scale, invalid value, non-finite policy, radial → planar).

Adapters resolve their file lists when a dataset is opened (globs, split lists: no pixel data)
and read a sample's files only when that item is indexed.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, overload

import numpy as np

from ..frame import Frame
from ..materials import MATERIALS
from .entry import DatasetError, Entry

if TYPE_CHECKING:
    from ..measurement import Measurement

__all__ = [
    "FrameSequence",
    "Item",
    "materials_from_semantics",
    "raw_to_planar_depth",
    "reading",
]


@contextmanager
def reading(path: Path | str, what: str = "") -> Iterator[None]:
    """Turn any failure while reading `path` into a `DatasetError` that names the file."""
    try:
        yield
    except DatasetError:
        raise
    except Exception as exc:  # readers raise OSError, ValueError, KeyError, RuntimeError ...
        label = f" ({what})" if what else ""
        raise DatasetError(f"cannot read {path}{label}: {type(exc).__name__}: {exc}") from exc


@dataclass(frozen=True)
class Item:
    """One sample before loading: its files by role (rgb, depth, ...) and free extras."""

    files: dict[str, Path]
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def source(self) -> str:
        main = self.files.get("depth") or next(iter(self.files.values()), None)
        key = self.extra.get("key")
        return f"{main}" + (f"[{key}]" if key is not None else "")


class FrameSequence(Sequence[Frame]):
    """A lazy, indexable sequence of Frames of one dataset entry.

    `len(ds)`, `ds[i]` (negative indices too) and `ds[a:b]` (another lazy sequence) never read more
    than the items asked for. `ds.measurement(i)` returns the real sensor measurement paired with
    frame i for datasets that record one (`has_measurements`); others raise `DatasetError`.
    """

    has_measurements: bool = False

    def __init__(self, entry: Entry, items: Sequence[Item], load: Callable[[Item], Frame]) -> None:
        self.entry = entry
        self._items = list(items)
        self._load = load

    def __len__(self) -> int:
        return len(self._items)

    def _index(self, index: int) -> int:
        n = len(self._items)
        i = int(index)
        if i < -n or i >= n:
            raise IndexError(f"dataset '{self.entry.name}' has {n} items, index {index} is out of range")
        return i % n

    @overload
    def __getitem__(self, index: int) -> Frame: ...
    @overload
    def __getitem__(self, index: slice) -> FrameSequence: ...
    def __getitem__(self, index: int | slice) -> Frame | FrameSequence:
        if isinstance(index, slice):
            sub = self.__class__.__new__(self.__class__)
            sub.__dict__.update(self.__dict__)
            sub._items = self._items[index]
            return sub
        item = self._items[self._index(index)]
        with self.entry.context(f"item {index}"):
            return self._load(item)

    def source(self, index: int) -> str:
        """Provenance of item `index` without reading it."""
        return f"{self.entry.name}:{self._items[self._index(index)].source}"

    def item(self, index: int) -> Item:
        """The unresolved files of item `index` (nothing is read)."""
        return self._items[self._index(index)]

    def measurement(self, index: int) -> Measurement:
        """The real dToF measurement recorded with frame `index` (only where `has_measurements`)."""
        raise DatasetError(
            f"dataset '{self.entry.name}' (adapter '{self.entry.adapter}', {self.entry.file}) has no "
            "recorded sensor measurements; simulate one with dtofsim.simulate(frame, profile)"
        )

    def pair(self, index: int) -> tuple[Frame, Measurement]:
        """(Frame, real Measurement) of item `index`."""
        return self[index], self.measurement(index)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.entry.name!r}, adapter={self.entry.adapter!r}, root='{self.entry.root}', n={len(self)})"


def _pixel_ray_norm(shape: tuple[int, int], k: np.ndarray) -> np.ndarray:
    """|K⁻¹ [u, v, 1]ᵀ| per pixel: radial distance = planar depth × this (pixel centres at integers)."""
    h, w = shape
    kinv = np.linalg.inv(np.asarray(k, np.float64))
    u = np.arange(w, dtype=np.float64)[None, :]
    v = np.arange(h, dtype=np.float64)[:, None]
    x = kinv[0, 0] * u + kinv[0, 1] * v + kinv[0, 2]
    y = kinv[1, 0] * u + kinv[1, 1] * v + kinv[1, 2]
    z = kinv[2, 0] * u + kinv[2, 1] * v + kinv[2, 2]
    return np.sqrt(x * x + y * y + z * z) / np.abs(z)


def raw_to_planar_depth(raw: np.ndarray, entry: Entry, k: np.ndarray, path: Path | str) -> np.ndarray:
    """Raw depth file values → (H, W) float32 planar metres, 0 = unknown.

    Order: the entry's `invalid_depth` raw value → 0; NaN / ±inf / negative values → 0 when
    `bad_depth = "invalid"`, else a `DatasetError` naming the file; multiply by `depth_scale`;
    for `depth_meaning = "radial"` divide by |K⁻¹ p| (Euclidean distance → z).
    """
    opt = entry.options
    d = np.asarray(raw)
    if d.ndim != 2:
        raise DatasetError(f"{path}: depth must be a single-channel image, got shape {d.shape}")
    d = d.astype(np.float64)
    invalid = opt.get("invalid_depth")
    unknown = np.zeros(d.shape, bool)
    if invalid is not None:
        unknown = np.isnan(d) if np.isnan(invalid) else d == invalid
    bad = ~unknown & (~np.isfinite(d) | (d < 0))
    if bad.any():
        if opt["bad_depth"] != "invalid":
            vals = d[bad]
            n_nan, n_inf = int(np.isnan(vals).sum()), int(np.isinf(vals).sum())
            n_neg = int(vals.size - n_nan - n_inf)
            raise DatasetError(
                f"{path}: raw depth has {n_nan} NaN, {n_inf} infinite and {n_neg} negative values; "
                f"set bad_depth = \"invalid\" in entry '{entry.name}' to treat them as unknown"
            )
        unknown |= bad
    d[unknown] = 0.0
    d *= float(opt["depth_scale"])
    if opt["depth_meaning"] == "radial":
        d /= _pixel_ray_norm(d.shape, k)
    return d.astype(np.float32)


def materials_from_semantics(
    labels: np.ndarray,
    mapping: dict[int, int],
    default_code: int,
    albedo: np.ndarray | None = None,
    dark_albedo: float = 0.05,
) -> np.ndarray:
    """Per-pixel semantic ids → `dtofsim.MATERIALS` codes through a look-up table (vectorised).

    Ids ≤ 0 (unlabelled in NYU40 / Hypersim) → unknown; ids in `mapping` → their class; other
    labelled ids → `default_code`. Diffuse pixels whose albedo is below `dark_albedo` become dark
    (DEPTHOR++ §III-B: photon-starved surfaces).
    """
    lab = np.asarray(labels).astype(np.int64)
    top = int(max(lab.max(initial=0), max(mapping, default=0)))
    lut = np.full(top + 1, default_code, np.uint8)
    for k, code in mapping.items():
        if k > 0:
            lut[k] = code
    out = np.where(lab > 0, lut[np.clip(lab, 0, top)], MATERIALS["unknown"]).astype(np.uint8)
    if albedo is not None:
        dark = (out == MATERIALS["diffuse"]) & (np.asarray(albedo) < dark_albedo)
        out[dark] = MATERIALS["dark"]
    return out


def check_same_shape(entry: Entry, shapes: dict[str, tuple[tuple[int, ...], Path]]) -> None:
    """Raise a `DatasetError` naming every file when the images of one sample differ in (H, W)."""
    hw = {role: (s[:2], p) for role, (s, p) in shapes.items()}
    if len({v[0] for v in hw.values()}) > 1:
        listing = ", ".join(f"{role} {s[0]}x{s[1]} ({p})" for role, (s, p) in hw.items())
        raise DatasetError(f"image sizes differ: {listing}")


def make_frame(entry: Entry, source: str, **fields: Any) -> Frame:
    """Build a Frame, re-raising its validation error with the dataset entry and source named."""
    try:
        return Frame(source=source, **fields)
    except ValueError as exc:
        raise DatasetError(f"invalid frame from {source}: {exc}") from exc
