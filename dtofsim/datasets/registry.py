"""`datasets.toml`: where it is found, reading and validating its entries (`dtofsim.datasets.entry`
says what an entry may hold), and the adapter registry."""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..materials import MATERIALS
from ..registry import Registry
from .base import FrameSequence
from .entry import COMMON_KEYS, NUMBER, DatasetError, Entry, Key

__all__ = [
    "ENV_VAR",
    "adapters",
    "find_datasets_file",
    "load_entries",
    "register",
]

ENV_VAR = "DTOFSIM_DATASETS"


@dataclass(frozen=True)
class _Adapter:
    name: str
    keys: dict[str, Key]
    opener: Callable[[Entry], FrameSequence]
    doc: str


_ADAPTERS: Registry[_Adapter] = Registry("dataset adapter", package="dtofsim.datasets")
"""Adapter name → adapter; the package's modules (which register them) load on first lookup."""


def register(name: str, keys: dict[str, Key] | None = None, defaults: dict[str, Any] | None = None):
    """Decorator: register `opener(entry) -> FrameSequence` as adapter `name`.

    `keys` are the adapter's own entry keys; `defaults` override defaults of the common keys
    (pass `REQUIRED` to make one mandatory, e.g. `depth_scale` where no unit is implied).
    """

    def wrap(opener: Callable[[Entry], FrameSequence]) -> Callable[[Entry], FrameSequence]:
        merged = dict(COMMON_KEYS)
        for k, v in (defaults or {}).items():
            base = merged[k]
            merged[k] = Key(base.types, v, base.choices, base.help)
        merged.update(keys or {})
        doc = (opener.__module__ and sys.modules[opener.__module__].__doc__) or ""
        _ADAPTERS.add(name, _Adapter(name, merged, opener, doc.strip()))
        return opener

    return wrap


def adapters() -> dict[str, _Adapter]:
    """Registered adapters by name."""
    return dict(_ADAPTERS.items())


def find_datasets_file(datasets_file: str | os.PathLike | None = None) -> Path:
    """The datasets file: the argument, else $DTOFSIM_DATASETS, ./datasets.toml, the repository's
    datasets.toml (a source checkout: beside the `dtofsim/` folder), then the copy installed with
    the package (`dtofsim/datasets.toml`, package data of a built wheel; see setup.py)."""
    if datasets_file is not None:
        p = Path(datasets_file).expanduser()
        if not p.is_file():
            raise DatasetError(f"datasets file {p} does not exist")
        return p
    env = os.environ.get(ENV_VAR)
    if env:
        p = Path(env).expanduser()
        if not p.is_file():
            raise DatasetError(f"${ENV_VAR} points to {p}, which does not exist")
        return p
    package = Path(__file__).resolve().parents[1]  # the installed or checked-out dtofsim/ folder
    checkout = (package.parent / "setup.py").is_file()  # never true in site-packages
    candidates = [
        Path.cwd() / "datasets.toml",
        *([package.parent / "datasets.toml"] if checkout else []),
        package / "datasets.toml",
    ]
    for p in candidates:
        if p.is_file():
            return p
    raise DatasetError(
        "no datasets file found; looked for $" + ENV_VAR + ", " + ", ".join(str(c) for c in candidates)
    )


def _check_value(where: str, key: str, spec: Key, value: Any) -> None:
    ok = isinstance(value, spec.types) and not (isinstance(value, bool) and bool not in spec.types)
    if not ok:
        kinds = "/".join(t.__name__ for t in spec.types)
        raise DatasetError(f"{where}: key '{key}' must be {kinds}, got {value!r}")
    if spec.choices is not None and value not in spec.choices:
        raise DatasetError(f"{where}: key '{key}' = {value!r}, expected one of {list(spec.choices)}")
    if key == "depth_scale" and not (math.isfinite(value) and value > 0):
        raise DatasetError(f"{where}: key 'depth_scale' must be a positive finite number, got {value!r}")
    if key == "intrinsics":
        need = {"fx", "fy", "cx", "cy"}
        if set(value) != need:
            raise DatasetError(f"{where}: key 'intrinsics' needs exactly fx, fy, cx, cy; got {sorted(value)}")
        for k, v in value.items():
            if isinstance(v, bool) or not isinstance(v, NUMBER) or not math.isfinite(v):
                raise DatasetError(f"{where}: intrinsics.{k} must be a finite number, got {v!r}")
        if value["fx"] <= 0 or value["fy"] <= 0:
            raise DatasetError(f"{where}: intrinsics fx, fy must be positive, got {value['fx']}, {value['fy']}")
    if key == "materials":
        for k, v in value.items():
            if v not in MATERIALS:
                raise DatasetError(
                    f"{where}: materials.{k} = {v!r} is not a material; expected one of {list(MATERIALS)}"
                )


def _entry(name: str, table: Any, file: Path) -> Entry:
    where = f"{file}: entry '{name}'"
    if not isinstance(table, dict):
        raise DatasetError(f"{where}: expected a table [datasets.{name}], got {table!r}")
    adapter = table.get("adapter")
    known = adapters()
    if adapter not in known:
        raise DatasetError(f"{where}: adapter {adapter!r} is not one of {sorted(known)}")
    spec = known[adapter].keys
    for key, value in table.items():
        if key not in spec:
            raise DatasetError(
                f"{where}: unknown key '{key}' for adapter '{adapter}'; allowed keys: {sorted(spec)}"
            )
        _check_value(where, key, spec[key], value)
    options: dict[str, Any] = {}
    for key, s in spec.items():
        if key in table:
            options[key] = table[key]
        elif s.required:
            raise DatasetError(f"{where}: missing required key '{key}' (adapter '{adapter}')")
        else:
            options[key] = s.default
    if options.get("intrinsics") is not None and options.get("intrinsics_file") is not None:
        raise DatasetError(f"{where}: give either 'intrinsics' or 'intrinsics_file', not both")
    root = Path(os.path.expandvars(os.path.expanduser(options["root"])))
    if not root.is_absolute():
        root = file.parent / root
    return Entry(name=name, file=file, adapter=adapter, root=Path(os.path.normpath(root)), options=options)


def load_entries(datasets_file: str | os.PathLike | None = None) -> dict[str, Entry]:
    """Parse and validate every entry of the datasets file (see `find_datasets_file`)."""
    from ..tomlfile import read_toml

    file = find_datasets_file(datasets_file).resolve()
    data = read_toml(file, "a datasets file", DatasetError)
    extra = set(data) - {"datasets"}
    if extra:
        raise DatasetError(f"{file}: unknown top-level key(s) {sorted(extra)}; entries go in [datasets.NAME]")
    tables = data.get("datasets", {})
    if not isinstance(tables, dict):
        raise DatasetError(f"{file}: 'datasets' must be a table of [datasets.NAME] entries")
    if not tables:  # an empty or blank file given by mistake is not silently a registry of nothing
        raise DatasetError(f"{file}: holds no [datasets.NAME] entry; a datasets file lists at least one dataset")
    return {name: _entry(name, t, file) for name, t in tables.items()}
