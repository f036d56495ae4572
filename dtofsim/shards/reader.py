"""Read shards: open with a schema check, read one frame, turn it back into Frame + Measurement.

Damage never comes back as data: from schema 1.1 every dataset carries Fletcher-32, which HDF5
checks as it reads each chunk, and `attrs_sha256` is checked on open; any failure of HDF5 to
read (a bad chunk, unparseable metadata) becomes a `CorruptShardError` naming the file, and
for a frame read also the frame and the dataset.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import IO, Any

import h5py
import numpy as np

from ..frame import Frame
from ..measurement import Measurement
from .schema import (
    CHECKED_SINCE,
    DATASETS,
    FORMAT_NAME,
    REQUIRED_ATTRS,
    STRING_DATASETS,
    STRINGS_CHECKED_SINCE,
    CorruptShardError,
    SchemaError,
    check_version,
)
from .store import Store
from .writer import ContentHasher, attrs_digest, strings_digest

__all__ = ["attrs_dict", "format_components", "parse_components", "content_checksum", "open_shard", "open_stored_shard", "read_frame",
           "to_frame", "to_measurement", "validate"]

READ_ERRORS = (OSError, RuntimeError, KeyError, ValueError, TypeError, UnicodeDecodeError)
"""What h5py raises for damaged files: OSError for a failed filter (Fletcher-32) or read,
KeyError/RuntimeError for metadata that no longer parses, the others for garbage values."""

CACHE_BYTES = 8 << 20
"""Per-file chunk cache: a few frames' chunks; enough for frame-wise random access."""


def _py(value: Any) -> Any:
    if isinstance(value, bytes):
        return value.decode("utf-8")
    if isinstance(value, np.generic):
        return value.item()
    return value


def parse_components(text: str) -> tuple[str, ...] | None:
    """The `components` attribute: "" = the preset decides (None), "none" = (), else "od,sr,..."."""
    if text == "":
        return None
    if text == "none":
        return ()
    return tuple(c for c in text.split(",") if c)


def format_components(components: tuple[str, ...] | None) -> str:
    """Inverse of `parse_components`."""
    if components is None:
        return ""
    return ",".join(components) if components else "none"


def attrs_dict(f: h5py.File) -> dict[str, Any]:
    """File attributes as plain Python values."""
    return {k: _py(v) for k, v in f.attrs.items()}


def _version_at_least(version: str, floor: str) -> bool:
    try:
        return tuple(int(x) for x in version.split(".")) >= tuple(int(x) for x in floor.split("."))
    except ValueError:
        return False


def validate(f: h5py.File, where: str) -> None:
    """Raise SchemaError (naming `where` and the field) unless `f` is a readable shard;
    CorruptShardError when its metadata does not parse or its attributes fail `attrs_sha256`."""
    try:
        _validate(f, where)
    except SchemaError:
        raise
    except READ_ERRORS as err:
        raise CorruptShardError(f"{where}: damaged HDF5 metadata ({type(err).__name__}: {err})") from err


def _validate(f: h5py.File, where: str) -> None:
    fmt = _py(f.attrs.get("format"))
    if fmt != FORMAT_NAME:
        raise SchemaError(f"{where}: attribute format={fmt!r}, expected {FORMAT_NAME!r} (not a dtofsim shard)")
    if "schema_version" not in f.attrs:
        raise SchemaError(f"{where}: attribute schema_version missing")
    check_version(_py(f.attrs["schema_version"]), where)
    missing = [a for a in REQUIRED_ATTRS if a not in f.attrs]
    if missing:
        raise SchemaError(f"{where}: missing attributes {missing}")
    version = str(_py(f.attrs["schema_version"]))
    if _version_at_least(version, CHECKED_SINCE):
        attrs = attrs_dict(f)
        if attrs.get("attrs_sha256") != attrs_digest(attrs):
            raise CorruptShardError(f"{where}: attributes do not match their checksum attrs_sha256 (damaged file)")
    if _version_at_least(version, STRINGS_CHECKED_SINCE) and "strings_sha256" not in f:
        raise SchemaError(f"{where}: dataset 'strings_sha256' missing (required from schema {STRINGS_CHECKED_SINCE})")
    n = int(f.attrs["num_frames"])
    sizes: dict[str, int] = {}
    for name, spec in DATASETS.items():
        if name not in f:
            if spec.required:
                raise SchemaError(f"{where}: required dataset {name!r} missing")
            continue
        ds = f[name]
        if not isinstance(ds, h5py.Dataset):
            raise SchemaError(f"{where}: {name!r} is a {type(ds).__name__}, expected a dataset")
        if ds.ndim != 1 + len(spec.dims) or ds.shape[0] != n:
            raise SchemaError(f"{where}: dataset {name!r} has shape {ds.shape}, expected ({n}, {', '.join(map(str, spec.dims))})")
        for dim, size in zip(spec.dims, ds.shape[1:], strict=True):
            if isinstance(dim, int):
                if size != dim:
                    raise SchemaError(f"{where}: dataset {name!r} axis {dim} has size {size}")
            elif dim in ("H", "W", "R", "C") and sizes.setdefault(dim, size) != size:
                raise SchemaError(f"{where}: dataset {name!r} has {dim}={size}, other datasets have {sizes[dim]}")


class _StreamedFile(h5py.File):
    """An HDF5 file read through a Python file object (an object store's ranged reads), which it
    closes with itself."""

    def __init__(self, fileobj: IO[bytes], cache_bytes: int) -> None:
        super().__init__(fileobj, "r", rdcc_nbytes=cache_bytes)
        self._fileobj = fileobj

    def close(self) -> None:
        try:
            super().close()
        finally:
            self._fileobj.close()


def open_shard(path: str | Path | IO[bytes], cache_bytes: int = CACHE_BYTES, *, where: str | None = None) -> h5py.File:
    """Open a shard read-only after a schema check; the caller closes it. `path` may be a binary
    file object (it is closed with the shard); `where` names it in messages."""
    import hdf5plugin  # noqa: F401  (registers the Blosc filter)

    streamed = not isinstance(path, str | Path)
    name = where or (str(getattr(path, "path", "shard")) if streamed else str(path))
    try:
        f = _StreamedFile(path, cache_bytes) if streamed else h5py.File(Path(path), "r", rdcc_nbytes=cache_bytes)  # type: ignore[arg-type]
    except FileNotFoundError:
        raise
    except READ_ERRORS as err:
        if streamed:
            path.close()  # type: ignore[union-attr]
        raise CorruptShardError(f"{name}: cannot be opened as HDF5 ({err})") from err
    try:
        validate(f, name)
    except BaseException:
        f.close()
        raise
    return f


def open_stored_shard(store: Store, name: str, cache_bytes: int = CACHE_BYTES) -> h5py.File:
    """`open_shard` of `name` in a shard directory: the local file, or ranged reads of the object."""
    if not store.remote:
        return open_shard(store.where(name), cache_bytes)
    return open_shard(store.open(name), cache_bytes, where=store.where(name))


def read_frame(f: h5py.File, i: int, keys: tuple[str, ...] | None = None) -> dict[str, Any]:
    """Frame `i` of an open shard: every (or the named) dataset's slice; strings decoded.

    A chunk that fails its Fletcher-32 checksum (or any other read failure) raises
    CorruptShardError naming the shard, the frame and the dataset; so do strings that differ from
    the frame's `strings_sha256` (schema 1.2: all of the frame's strings are read to check one)."""
    wanted = tuple(keys or DATASETS)
    strings = [n for n in wanted if n in STRING_DATASETS]
    check = bool(strings) and "strings_sha256" in f
    if check:
        wanted = (*wanted, *(n for n in (*STRING_DATASETS, "strings_sha256") if n not in wanted))
    out: dict[str, Any] = {}
    for name in wanted:
        try:
            if name not in f:
                continue
            value = f[name][i]
            out[name] = _py(value) if DATASETS[name].dtype in ("str", "int64", "uint64") else value
        except READ_ERRORS as err:
            raise CorruptShardError(f"{f.filename}: frame {i}, dataset {name!r} cannot be read: damaged file "
                                    f"({type(err).__name__}: {err}); `dtofsim shards verify` lists the damage") from err
    if check:
        if not np.array_equal(strings_digest(out), np.asarray(out["strings_sha256"])):
            raise CorruptShardError(f"{f.filename}: frame {i}, strings {', '.join(STRING_DATASETS)} do not match "
                                    "strings_sha256: damaged file; `dtofsim shards verify` lists the damage")
        for name in (*STRING_DATASETS, "strings_sha256"):
            if keys is not None and name not in keys:
                out.pop(name, None)
    return out


def to_frame(rec: dict[str, Any]) -> Frame:
    """The ground-truth Frame of a `read_frame` record."""
    normals = rec.get("normals")
    return Frame(
        rgb=rec["rgb"],
        depth=rec["depth"],
        intrinsics=rec["intrinsics"],
        albedo=rec.get("albedo"),
        normals=None if normals is None else normals.astype(np.float32),
        material=rec.get("material"),
        source=rec.get("source", ""),
        scene=_scene(rec),
    )


def _scene(rec: dict[str, Any]) -> Any:
    """The frame's `scene_json`, parsed; SchemaError naming the frame when it is not JSON."""
    try:
        return json.loads(rec.get("scene_json", "null"))
    except (ValueError, RecursionError) as err:
        raise SchemaError(f"frame {rec.get('frame_index', '?')} ({rec.get('source', '')!r}): dataset 'scene_json' "
                          f"is not JSON ({err})") from None


def to_measurement(rec: dict[str, Any]) -> Measurement:
    """The stored Measurement of a `read_frame` record (NaN for fields the shard does not keep)."""
    shape = rec["zone_depth"].shape
    nan = np.full(shape, np.nan, np.float32)
    return Measurement(
        depth=rec["zone_depth"],
        range=rec["zone_range"],
        valid=rec["zone_valid"].astype(bool),
        label=rec["zone_label"],
        uv=rec["zone_uv"],
        sigma=rec["zone_sigma"],
        signal=rec["zone_signal"],
        ambient=rec.get("zone_ambient", nan),
        targets=rec.get("zone_targets", nan[..., None]),
        image_shape=tuple(rec["rgb"].shape[:2]),
        histogram=rec.get("zone_hist"),
        config=rec.get("sim_config", ""),
    )


def content_checksum(f: h5py.File) -> str:
    """Recompute the content checksum (see `ContentHasher`) by streaming every frame."""
    hasher = ContentHasher()
    for name, spec in DATASETS.items():
        if name not in f:
            continue
        ds = f[name]
        hasher.start(name, spec.dtype, ds.shape)
        if spec.dtype == "str":
            for value in ds.asstr()[:]:
                hasher.update(name, value)
        elif ds.chunks is None:
            for row in ds[:]:
                hasher.update(name, row)
        else:
            for i in range(ds.shape[0]):
                hasher.update(name, ds[i])
    for name in sorted(set(f) - set(DATASETS)):  # datasets added later by other tools are covered too
        ds = f[name]
        if isinstance(ds, h5py.Dataset) and ds.ndim >= 1 and ds.dtype.kind not in "OSU":
            hasher.start(name, ds.dtype.str, ds.shape)
            for i in range(ds.shape[0]):
                hasher.update(name, ds[i])
    return hasher.digest(attrs_dict(f))
