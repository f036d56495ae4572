"""Add or replace per-frame datasets in finished shards, safely (verify, rewrite, rename).

Used to attach results computed after generation: the MDE prior (`mde_inv`) and the anomaly
detector's masks (`zone_anomaly`). A rewrite first checks the shard it keeps against the
manifest (size and file sha256; without a manifest, the shard's own `content_sha256`) and
refuses, naming the file, when they differ: recording fresh checksums over damaged content
would make `verify` call it good. The shard is then loaded into memory (an in-memory file object), the
datasets are written there (one frame per chunk, the shard's own compression, Fletcher-32),
the checksum attributes are recomputed, and the new file image replaces the original through a
process-unique temp file and `os.replace`; then the manifest's record (bytes, sha256,
content_sha256) is updated atomically. A crash leaves the old shard intact and at most a temp
file. The directory's lock (`dtofsim.shards.lock`) is held throughout.
"""

from __future__ import annotations

import dataclasses
import io
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from .lock import directory_lock
from .schema import CorruptShardError

__all__ = ["check_before_rewrite", "shard_paths", "update_shard"]


def shard_paths(directory: str | Path) -> list[Path]:
    """Shard files of a directory: the manifest's finished shards, else every `*.h5`, sorted."""
    d = Path(directory)
    if not d.is_dir():
        raise FileNotFoundError(f"{d}: not a directory")
    if (d / "manifest.json").is_file():
        from .manifest import Manifest

        names = sorted(Manifest.load(d).shards)
        if not names:
            raise ValueError(f"{d}: the manifest lists no finished shard yet (a `dtofsim generate` still writing "
                             "there, or one that was interrupted: finish it with --resume)")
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


def check_before_rewrite(path: str | Path) -> None:
    """Raise CorruptShardError (naming the file) unless the shard at `path` is what its
    manifest records (size + file sha256) or, without a manifest record, what its own
    `content_sha256` attribute says."""
    from .manifest import MANIFEST_NAME, Manifest, file_sha256

    path = Path(path)
    if (path.parent / MANIFEST_NAME).is_file():
        rec = Manifest.load(path.parent).shards.get(path.name)
        if rec is not None:
            size = path.stat().st_size
            if size != rec.bytes or file_sha256(path) != rec.sha256:
                raise CorruptShardError(
                    f"{path}: differs from {path.parent / MANIFEST_NAME} ({size} bytes, sha256 mismatch); "
                    "refusing to rewrite a damaged shard (`dtofsim shards verify` names the damage; "
                    "`dtofsim generate ... --resume` rewrites it)")
            return
    from .reader import attrs_dict, content_checksum, open_shard

    with open_shard(path) as f:
        stored = attrs_dict(f).get("content_sha256")
        if stored is None:
            return  # not written by dtofsim's writer: nothing to check against
        try:
            got = content_checksum(f)
        except (OSError, RuntimeError, KeyError, ValueError) as err:
            raise CorruptShardError(f"{path}: unreadable data ({err}); refusing to rewrite a damaged shard") from err
    if got != stored:
        raise CorruptShardError(f"{path}: arrays do not match its content_sha256; refusing to rewrite a damaged shard")


def update_shard(path: str | Path, datasets: dict[str, np.ndarray], attrs: dict[str, Any] | None = None,
                 command: str = "") -> None:
    """Write `datasets` (each (N, ...) with N = the shard's frame count) into the shard at `path`."""
    import hdf5plugin  # noqa: F401  (Blosc filter)

    from .writer import LIBVER, attrs_digest, publish_image

    path = Path(path)
    with directory_lock(path.parent, command):
        check_before_rewrite(path)
        # Edit a copy in memory; only the finished image goes to disk (HDF5 never meets a full disk).
        buf = io.BytesIO(path.read_bytes())
        with h5py.File(buf, "r+", libver=LIBVER) as f:
            n = f["zone_depth"].shape[0] if "zone_depth" in f else None
            filt = _filters(f) or {"fletcher32": True}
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
                from .reader import attrs_dict, content_checksum

                f.attrs["content_sha256"] = content_checksum(f)
                if "attrs_sha256" in f.attrs:
                    f.attrs["attrs_sha256"] = attrs_digest(attrs_dict(f))
        publish_image(buf.getvalue(), path)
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
