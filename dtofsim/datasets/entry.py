"""What a `datasets.toml` entry may say (`Key`, the common keys) and the validated entry (`Entry`).

An entry is a table `[datasets.NAME]`. Keys every adapter understands:

| key | type | meaning |
|---|---|---|
| `adapter` | str | one of `adapters()` (required) |
| `root` | str | dataset folder; relative to the TOML file's folder; `~` and `$VARS` expanded (required) |
| `description` | str | free text |
| `split` | str | split name where the adapter has split lists (nyuv2, hypersim, zju-l5, folder) |
| `depth_meaning` | "planar" / "radial" | what the stored value is: z along the optical axis, or Euclidean distance to the camera centre (converted to planar with the intrinsics) |
| `depth_scale` | number | metres per raw unit (0.001 for millimetre PNGs) |
| `invalid_depth` | number | raw value meaning "no depth" (e.g. 0; `nan` allowed) |
| `bad_depth` | "error" / "invalid" | what NaN, ±inf and negative raw values are: an error (default) or unknown depth |
| `materials` | table | semantic class (id or name) → material name of `dtofsim.MATERIALS` |
| `default_material` | str | material of labelled pixels whose class is not in `materials` |
| `dark_albedo` | number | diffuse pixels with albedo below this become `dark` (0.05) |

Adapters add their own keys (documented in each adapter's module). Any other key is an error
naming the file, the entry and the key (`dtofsim.datasets.registry.load_entries`).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..frame import intrinsics_matrix
from ..materials import DARK_ALBEDO, MATERIALS

__all__ = ["COMMON_KEYS", "INTRINSICS_KEYS", "NUMBER", "REQUIRED", "DatasetError", "Entry", "Key"]


class DatasetError(ValueError):
    """A dataset entry or one of its files is unusable; the message names the entry and the file."""


_REQUIRED = object()


@dataclass(frozen=True)
class Key:
    """One allowed entry key: accepted TOML types, default (`_REQUIRED` = must be given), choices."""

    types: tuple[type, ...]
    default: Any = None
    choices: tuple[Any, ...] | None = None
    help: str = ""

    @property
    def required(self) -> bool:
        return self.default is _REQUIRED


NUMBER = (int, float)
REQUIRED = _REQUIRED

COMMON_KEYS: dict[str, Key] = {
    "adapter": Key((str,), _REQUIRED, help="adapter name"),
    "root": Key((str,), _REQUIRED, help="dataset folder (relative to the TOML file's folder)"),
    "description": Key((str,), "", help="free text"),
    "split": Key((str,), None, help="split name"),
    "depth_meaning": Key((str,), "planar", ("planar", "radial"), "planar z or radial distance"),
    "depth_scale": Key(NUMBER, 1.0, help="metres per raw unit"),
    "invalid_depth": Key(NUMBER, None, help="raw value meaning no depth"),
    "bad_depth": Key((str,), "error", ("error", "invalid"), "NaN/inf/negative raw depth policy"),
    "materials": Key((dict,), None, help="semantic class -> material name"),
    "default_material": Key((str,), "diffuse", tuple(MATERIALS), "material of other labelled pixels"),
    "dark_albedo": Key(NUMBER, DARK_ALBEDO, help="diffuse below this albedo -> dark"),
}

INTRINSICS_KEYS: dict[str, Key] = {
    "intrinsics": Key((dict,), None, help="{fx, fy, cx, cy} in pixels"),
    "intrinsics_file": Key((str,), None, help="Open3D JSON, 3x3 text matrix or 'fx fy cx cy' text"),
}


@dataclass(frozen=True)
class Entry:
    """A validated `datasets.toml` entry; `options` holds every key with defaults filled in."""

    name: str
    file: Path
    adapter: str
    root: Path
    options: dict[str, Any] = field(repr=False)

    def path(self, rel: str) -> Path:
        """A path from the entry, relative to the dataset root unless absolute."""
        p = Path(os.path.expandvars(os.path.expanduser(rel)))
        return p if p.is_absolute() else self.root / p

    def fail(self, why: str) -> DatasetError:
        return DatasetError(f"dataset '{self.name}' ({self.file}): {why}")

    @contextmanager
    def context(self, what: str) -> Iterator[None]:
        """Prefix errors raised inside with the entry name, its TOML file and `what`."""
        try:
            yield
        except (DatasetError, OSError, KeyError, RuntimeError) as exc:
            if isinstance(exc, DatasetError) and str(exc).startswith(f"dataset '{self.name}'"):
                raise
            raise DatasetError(f"dataset '{self.name}' ({self.file}), {what}: {exc}") from exc

    def require_root(self) -> None:
        if not self.root.is_dir():
            raise self.fail(f"root folder {self.root} does not exist (set 'root' in {self.file})")

    def intrinsics(self, default: np.ndarray | None = None, base: Path | None = None) -> np.ndarray:
        """K from `intrinsics = {fx, fy, cx, cy}` or `intrinsics_file` (relative to `base` or root)."""
        table = self.options.get("intrinsics")
        rel = self.options.get("intrinsics_file")
        if table is not None:
            return intrinsics_matrix(*(float(table[k]) for k in ("fx", "fy", "cx", "cy")))
        if rel is not None:
            from .readers import read_intrinsics_file

            path = (base / rel) if base is not None and not Path(rel).is_absolute() else self.path(rel)
            return read_intrinsics_file(path)
        if default is not None:
            return default
        raise self.fail("needs intrinsics: set intrinsics = {fx = ..., fy = ..., cx = ..., cy = ...} or intrinsics_file")

    def material_codes(self, defaults: dict[Any, str]) -> dict[str, int]:
        """`materials` (or the adapter's defaults) as {class key as text: material code}."""
        table = self.options.get("materials")
        src = defaults if table is None else table
        return {str(k): MATERIALS[v] for k, v in src.items()}
