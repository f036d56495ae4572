"""Add or replace per-frame datasets in finished shards, safely (temp copy + rename).

Used to attach results computed after generation: the MDE prior (`mde_inv`) and the anomaly
detector's masks (`zone_anomaly`). The shard is copied to a hidden temp file beside it, the
datasets are written there (one frame per chunk, the shard's own compression), the content
checksum attribute is recomputed, and the copy replaces the original with `os.replace`; then the
manifest's record (bytes, sha256, content_sha256) is updated atomically. A crash leaves the old
shard intact and at most a `.NAME.tmp` file. Not safe against two writers on one directory.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
from pathlib import Path
from typing import Any

import h5py
import numpy as np

__all__ = ["shard_paths", "update_shard"]


def shard_paths(directory: str | Path) -> list[Path]:
    """Shard files of a directory: the manifest's finished shards, else every `*.h5`, sorted."""
    d = Path(directory)
    if not d.is_dir():
        raise FileNotFoundError(f"{d}: not a directory")
    if (d / "manifest.json").is_file():
        from .manifest import Manifest

        names = sorted(Manifest.load(d).shards)
        paths = [d / n for n in names]
        missing = [p.name for p in paths if not p.is_file()]
        if missing:
            raise FileNotFoundError(f"{d}/manifest.json lists shards that are missing: {missing}")
        return paths
    paths = sorted(d.glob("*.h5"))
    if not paths:
        raise FileNotFoundError(f"{d}: no manifest.json and no *.h5 shard files")
    return paths


def _filters(f: h5py.File) -> dict[str, Any]:
    comp = f.attrs.get("compression")
    if comp is None:
        return {}
    from .schema import compression_kwargs

    return compression_kwargs(comp.decode() if isinstance(comp, bytes) else str(comp))


def update_shard(path: str | Path, datasets: dict[str, np.ndarray], attrs: dict[str, Any] | None = None,
                 command: str = "") -> None:
    """Write `datasets` (each (N, ...) with N = the shard's frame count) into the shard at `path`."""
    import hdf5plugin  # noqa: F401  (Blosc filter)

    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    shutil.copyfile(path, tmp)
    try:
        with h5py.File(tmp, "r+") as f:
            n = f["zone_depth"].shape[0] if "zone_depth" in f else None
            filt = _filters(f)
            for name, value in datasets.items():
                arr = np.asarray(value)
                if n is not None and arr.shape[0] != n:
                    raise ValueError(f"{path}: dataset {name!r} has {arr.shape[0]} frames, the shard has {n}")
                if name in f:
                    del f[name]
                f.create_dataset(name, data=arr, chunks=(1, *arr.shape[1:]), track_times=False, **filt)
            for key, val in (attrs or {}).items():
                f.attrs[key] = val
            if "format" in f.attrs and "content_sha256" in f.attrs:
                from .reader import content_checksum

                f.attrs["content_sha256"] = content_checksum(f)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _update_manifest(path, command)


def _update_manifest(path: Path, command: str) -> None:
    man_path = path.parent / "manifest.json"
    if not man_path.is_file():
        return
    from .manifest import Manifest, file_sha256

    man = Manifest.load(path.parent)
    rec = man.shards.get(path.name)
    if rec is None:
        return
    with h5py.File(path, "r") as f:
        content = f.attrs.get("content_sha256", rec.content_sha256)
    content = content.decode() if isinstance(content, bytes) else str(content)
    man.shards[path.name] = dataclasses.replace(
        rec, bytes=path.stat().st_size, sha256=file_sha256(path), content_sha256=content)
    if command and (not man.commands or man.commands[-1] != command):
        man.commands.append(command)
    man.save(path.parent)
