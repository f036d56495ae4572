"""Write one shard: frames + measurements in, a complete `shard-XXXXX.h5` (or nothing) out.

The shard is built in memory (HDF5's core driver, no backing store) and only its finished file
image goes to disk: first a free-space check against its exact size, then a plain write to a
temp name unique to the process (`.shard-XXXXX.h5.PID-TOKEN.tmp`), fsync, rename. So HDF5
never meets a failing disk (a full disk used to end in an HDF5 traceback and a segfault), a
crash never leaves a partial file under a shard name, and two processes never share a temp
file. Files are byte-reproducible: HDF5 creation times are off (`track_times=False`), the
library version bounds are fixed and nothing time-dependent is stored, so equal inputs and
attributes give equal bytes. Every dataset is chunked with Fletcher-32 (schema 1.1).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import secrets
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ..atomic import fsync_dir
from ..diskspace import ensure_free, translate_enospc
from ..frame import Frame
from ..measurement import Measurement
from .manifest import ShardRecord
from .schema import (
    DATASETS,
    DEFAULT_COMPRESSION,
    FORMAT_NAME,
    REQUIRED_ATTRS,
    SCHEMA_VERSION,
    STRING_DATASETS,
    UNHASHED_ATTRS,
    compression_kwargs,
    numpy_dtype,
)

__all__ = ["ContentHasher", "ShardWriter", "attrs_digest", "frame_record", "publish_image", "strings_digest",
           "unique_temp"]

LIBVER = ("v110", "v110")
SMALL_FRAME_BYTES = 4096
"""Non-image per-frame datasets smaller than this are stored uncompressed, several frames per
chunk (a chunk per frame of a 3×3 matrix would cost more in chunk index than it holds)."""
SMALL_CHUNK_BYTES = 64 << 10
"""Target chunk size of those small datasets: one read checks (Fletcher-32) and caches many frames."""


def unique_temp(path: Path) -> Path:
    """A hidden temp name beside `path`, unique to this process and call (never `*.h5`)."""
    return path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp")


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


def publish_image(image: bytes, path: Path) -> str:
    """Write a finished file image as `path`: free-space check, temp file, fsync, rename.

    Returns the sha256 of the bytes. A full disk raises `DiskFullError` and leaves no temp file.
    """
    ensure_free(path, len(image))
    tmp = unique_temp(path)
    try:
        with translate_enospc(path, len(image)):
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
            try:
                _write_all(fd, image)
                os.fsync(fd)
            finally:
                os.close(fd)
            os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)
    return hashlib.sha256(image).hexdigest()


def _jsonable(value: Any) -> Any:
    if isinstance(value, bytes):
        return value.decode("utf-8")
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


def _hash_attrs(h: Any, attrs: dict[str, Any]) -> None:
    for key in sorted(attrs):
        if key not in UNHASHED_ATTRS:
            h.update(f"attr {key} {json.dumps(_jsonable(attrs[key]), sort_keys=True)}\n".encode())


def attrs_digest(attrs: dict[str, Any]) -> str:
    """`attrs_sha256`: sha256 over the attributes the content checksum covers (cheap enough to
    check on every open: HDF5 stores attribute values without a checksum of their own)."""
    h = hashlib.sha256()
    _hash_attrs(h, attrs)
    return h.hexdigest()


def strings_digest(rec: dict[str, Any]) -> np.ndarray:
    """`strings_sha256` of one frame (schema 1.2): sha256 over its strings in `STRING_DATASETS`
    order, each as an 8-byte little-endian length and its UTF-8 bytes, as (32,) uint8.

    HDF5 stores variable-length strings in its global heap with no filter, so Fletcher-32 cannot
    cover them; without this a flipped byte in `sim_config` or `scene_json` read back as other
    text (issue 19 §3). The digest itself is a chunked dataset with Fletcher-32."""
    h = hashlib.sha256()
    for name in STRING_DATASETS:
        value = rec.get(name, "")
        raw = value.encode("utf-8") if isinstance(value, str) else bytes(value)
        h.update(len(raw).to_bytes(8, "little"))
        h.update(raw)
    return np.frombuffer(h.digest(), np.uint8).copy()


class ContentHasher:
    """The content checksum: sha256 of every dataset (frame by frame) and every attribute but
    the command line. Writer and verifier stream through the same definition."""

    def __init__(self) -> None:
        self._data: dict[str, Any] = {}
        self._meta: dict[str, tuple[str, tuple[int, ...]]] = {}

    def start(self, name: str, dtype: str, shape: tuple[int, ...]) -> None:
        self._data[name] = hashlib.sha256()
        self._meta[name] = (dtype, tuple(int(s) for s in shape))

    def update(self, name: str, value: Any) -> None:
        h = self._data[name]
        if self._meta[name][0] == "str":
            raw = value.encode("utf-8") if isinstance(value, str) else bytes(value)
            h.update(len(raw).to_bytes(8, "little"))
            h.update(raw)
        else:
            h.update(np.ascontiguousarray(value, dtype=self._meta[name][0]).tobytes())

    def digest(self, attrs: dict[str, Any]) -> str:
        top = hashlib.sha256()
        _hash_attrs(top, attrs)
        for name in sorted(self._data):
            dtype, shape = self._meta[name]
            top.update(f"data {name} {dtype} {shape} {self._data[name].hexdigest()}\n".encode())
        return top.hexdigest()


def frame_record(
    frame: Frame,
    measurement: Measurement,
    *,
    frame_index: int,
    frame_seed: int = 0,
    mde_inv: np.ndarray | None = None,
) -> dict[str, Any]:
    """One frame as the per-frame values of the shard datasets (optional ones only when present)."""
    m = measurement
    if tuple(m.image_shape) != frame.shape:
        raise ValueError(
            f"measurement.image_shape {tuple(m.image_shape)} does not match frame {frame.source!r} shape {frame.shape}"
        )
    rec: dict[str, Any] = {
        "rgb": frame.rgb,
        "depth": frame.depth,
        "intrinsics": frame.intrinsics,
        "zone_depth": m.depth,
        "zone_range": m.range,
        "zone_valid": m.valid,
        "zone_label": m.label,
        "zone_uv": m.uv,
        "zone_sigma": m.sigma,
        "zone_signal": m.signal,
        "source": frame.source,
        "scene_json": json.dumps(frame.scene, sort_keys=True, default=_jsonable),
        "sim_config": m.config or "",
        "frame_index": int(frame_index),
        "frame_seed": int(frame_seed),
    }
    optional = {
        "zone_ambient": m.ambient,
        "zone_targets": m.targets,
        "zone_hist": m.histogram,
        "albedo": frame.albedo,
        "normals": frame.normals,
        "material": frame.material,
        "mde_inv": mde_inv,
    }
    rec.update({k: v for k, v in optional.items() if v is not None})
    if getattr(m, "conditions", None) is not None:  # physics presets: the sequence's conditions
        rec.update(m.conditions.as_record())
    return rec


class ShardWriter:
    """Append frames to a new shard of a known frame count; `close()` publishes it.

    Use as a context manager: leaving the block by an exception drops the shard (nothing on disk).
    """

    def __init__(
        self,
        path: Path,
        num_frames: int,
        attrs: dict[str, Any],
        compression: str = DEFAULT_COMPRESSION,
    ) -> None:
        self.path = Path(path)
        self.num_frames = int(num_frames)
        if self.num_frames < 1:
            raise ValueError(f"num_frames={num_frames}: a shard holds at least one frame")
        self.attrs = {"format": FORMAT_NAME, "schema_version": SCHEMA_VERSION, **attrs, "compression": compression}
        missing = [a for a in REQUIRED_ATTRS if a not in self.attrs]
        if missing:
            raise ValueError(f"ShardWriter({self.path.name}): missing attributes {missing}")
        self._filters = compression_kwargs(compression)
        self._hasher = ContentHasher()
        self._count = 0
        self._keys: tuple[str, ...] | None = None
        self._ds: dict[str, Any] = {}  # chunked datasets, written frame by frame
        self._buffers: dict[str, Any] = {}  # small datasets, written whole at close
        # In memory only: the name just has to be unique among this process's open files.
        self._file = h5py.File(str(unique_temp(self.path)), "w", driver="core", backing_store=False,
                               libver=LIBVER, track_order=True)
        for key, value in self.attrs.items():
            self._file.attrs[key] = value

    def __enter__(self) -> ShardWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self.abort()

    def _small_chunks(self, frame_shape: tuple[int, ...], itemsize: int) -> tuple[int, ...]:
        per_frame = max(1, int(np.prod(frame_shape, dtype=np.int64)) * itemsize)
        return (max(1, min(self.num_frames, SMALL_CHUNK_BYTES // per_frame)), *frame_shape)

    def _create(self, rec: dict[str, Any]) -> None:
        unknown = sorted(set(rec) - set(DATASETS))
        if unknown:
            raise ValueError(f"{self.path.name}: unknown datasets {unknown} (see dtofsim.shards.schema.DATASETS)")
        for name in DATASETS:
            if name not in rec:
                continue
            spec = DATASETS[name]
            if spec.dtype == "str":
                # HDF5 allows no filter on variable-length strings: provenance text is covered by
                # the content checksum (verify), not on read.
                self._file.create_dataset(name, shape=(self.num_frames,), dtype=h5py.string_dtype("utf-8"),
                                          track_times=False)
                self._hasher.start(name, "str", (self.num_frames,))
                self._buffers[name] = [""] * self.num_frames
                continue
            arr = np.asarray(rec[name])
            shape = (self.num_frames, *arr.shape)
            dtype = numpy_dtype(spec)
            if "H" in spec.dims or arr.size * dtype.itemsize >= SMALL_FRAME_BYTES:
                ds = self._file.create_dataset(name, shape=shape, dtype=dtype, track_times=False,
                                               chunks=(1, *arr.shape), **self._filters)
                self._ds[name] = ds
            else:
                self._file.create_dataset(name, shape=shape, dtype=dtype, track_times=False,
                                          chunks=self._small_chunks(arr.shape, dtype.itemsize), fletcher32=True)
                self._buffers[name] = np.zeros(shape, dtype)
            self._hasher.start(name, spec.dtype, shape)
        self._keys = tuple(k for k in DATASETS if k in rec)

    def add(self, rec: dict[str, Any]) -> None:
        """Write the next frame (a `frame_record`); all frames of a shard need the same keys and shapes."""
        if self._count >= self.num_frames:
            raise ValueError(f"{self.path.name}: already holds its {self.num_frames} frames")
        rec = {**rec, "strings_sha256": strings_digest(rec)}
        if self._keys is None:
            self._create(rec)
        keys = tuple(k for k in DATASETS if k in rec)
        if keys != self._keys:
            diff = sorted(set(keys) ^ set(self._keys or ()))
            raise ValueError(f"{self.path.name} frame {self._count}: datasets {diff} present in some frames only")
        i = self._count
        values = {}
        for name in self._keys:  # check every shape before writing anything
            value = rec[name]
            if DATASETS[name].dtype != "str":
                target = self._ds[name] if name in self._ds else self._buffers[name]
                value = np.asarray(value, dtype=target.dtype)
                if value.shape != target.shape[1:]:
                    raise ValueError(
                        f"{self.path.name} frame {i} ({rec.get('source', '')!r}): {name} has shape {value.shape}, "
                        f"the shard's first frame had {target.shape[1:]}"
                    )
            values[name] = value
        for name, value in values.items():
            if name in self._ds:
                self._ds[name][i] = value
            else:
                self._buffers[name][i] = value
            self._hasher.update(name, value)
        self._count += 1

    def close(self) -> ShardRecord:
        """Finish the file image, check free space, write it, fsync and rename into place;
        returns the record for the manifest."""
        if self._count != self.num_frames:
            self.abort()
            raise ValueError(f"{self.path.name}: got {self._count} frames, expected {self.num_frames}")
        try:
            for name, buf in self._buffers.items():
                self._file[name][...] = buf
            content = self._hasher.digest(self.attrs)
            self._file.attrs["content_sha256"] = content  # lets a reader self-check without the manifest
            self._file.attrs["attrs_sha256"] = attrs_digest(self.attrs)
            self._file.flush()
            image = self._file.id.get_file_image()
        finally:
            self.abort()
        digest = publish_image(image, self.path)
        return ShardRecord(
            name=self.path.name,
            index=int(self.attrs["shard_index"]),
            first_frame=int(self.attrs["first_frame"]),
            frames=self.num_frames,
            bytes=len(image),
            sha256=digest,
            content_sha256=content,
        )

    def abort(self) -> None:
        """Drop the in-memory file (nothing of it is on disk yet)."""
        with contextlib.suppress(Exception):  # already closed
            self._file.close()
