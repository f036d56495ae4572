"""Named RGB-D datasets as lazy sequences of `dtofsim.Frame` (issue 3, "Datasets").

    from dtofsim import datasets
    ds = datasets.open("redwood-sample")        # entry of datasets.toml
    frame = ds[0]; len(ds); ds[-1]              # files are read when an item is indexed
    l5 = datasets.open("zju-l5")
    frame, meas = l5.pair(0)                    # real VL53L5CX zones as a Measurement

The datasets file is found as described in `registry.find_datasets_file`; entry keys are listed in
`entry` and in each adapter module (`folder`, `hypersim`, `nyuv2`, `hammer`, `mirror3d`,
`zju_l5`). Every error is a `DatasetError` (a `ValueError`) naming the entry and the file.
"""

from __future__ import annotations

import os

from .base import FrameSequence, Item
from .entry import DatasetError, Entry
from .registry import ENV_VAR, adapters, find_datasets_file, load_entries, register

__all__ = [
    "ENV_VAR",
    "DatasetError",
    "Entry",
    "FrameSequence",
    "Item",
    "adapters",
    "entry",
    "find_datasets_file",
    "list_datasets",
    "load_entries",
    "open",
    "register",
]

def list_datasets(datasets_file: str | os.PathLike | None = None) -> dict[str, Entry]:
    """All validated entries of the datasets file, by name."""
    return load_entries(datasets_file)


def entry(name: str, datasets_file: str | os.PathLike | None = None) -> Entry:
    """One entry; an unknown name lists the known ones."""
    entries = load_entries(datasets_file)
    if name not in entries:
        file = find_datasets_file(datasets_file)
        known = ", ".join(sorted(entries)) or "(none)"
        raise DatasetError(f"unknown dataset '{name}' in {file}; known datasets: {known}")
    return entries[name]


def open(name: str, datasets_file: str | os.PathLike | None = None) -> FrameSequence:
    """Open dataset `name` of the datasets file as a lazy `FrameSequence` of Frames."""
    e = entry(name, datasets_file)
    return adapters()[e.adapter].opener(e)
