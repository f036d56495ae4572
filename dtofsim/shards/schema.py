"""The shard schema: which datasets a shard file holds, their dtypes and shapes, and its version.

A shard is one HDF5 file of N frames with every dataset at the file root, first axis = frame,
chunked one frame per chunk, so one random frame costs one decompression per dataset (the
HDF5 table in docs/INSTALL.md §4: 1.1 ms per frame with Blosc lz4). Plain h5py (+ `import
hdf5plugin` for the Blosc filter) reads everything; docs/SHARDS.md is the user-facing description.

Shape symbols: N frames, H×W RGB pixels, R×C zones, B histogram bins, K further targets.
Depth is *planar* (z along the optical axis) in metres in the RGB camera frame; `zone_range`
is the sensor's own distance in metres: radial, or perpendicular where the profile's
`range.reports` says so.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..registry import Registry

__all__ = [
    "COMPRESSIONS",
    "DATASETS",
    "FORMAT_NAME",
    "SCHEMA_VERSION",
    "CorruptShardError",
    "DatasetSpec",
    "SchemaError",
    "check_version",
    "compression_kwargs",
]

FORMAT_NAME = "dtofsim-shard"
SCHEMA_VERSION = "1.3"
"""major.minor: a reader accepts any minor of its major; a newer major is refused.
1.1: Fletcher-32 on every dataset (checked on every read) and `attrs_sha256`.
1.2: `strings_sha256`, a checksum of each frame's strings (HDF5 puts no filter on those), checked
whenever one of them is read.
1.3: the optional per-frame `sequence_id` and `cond_*` datasets (the sequence's conditions)."""

DEFAULT_COMPRESSION = "blosc-lz4"
"""Blosc lz4 + byte shuffle: about gzip's size at 25× its write speed and 14× its read speed
(docs/INSTALL.md §4: 93 MB vs 94 MB, 1.3 GB/s write, 2.8 GB/s read)."""


class SchemaError(ValueError):
    """A file is not a dtofsim shard of a version this reader understands."""


class CorruptShardError(SchemaError):
    """A shard's bytes are damaged: a chunk fails its Fletcher-32 checksum, HDF5 metadata does
    not parse, or a checksum recorded for it differs. The message names the file (and the frame
    and dataset when reading one)."""


@dataclass(frozen=True)
class DatasetSpec:
    """One root dataset of a shard: per-frame shape in symbols, dtype, and meaning."""

    name: str
    dims: tuple[str | int, ...]  # per-frame axes after N: symbols or fixed sizes, e.g. ("H", "W", 3)
    dtype: str  # numpy dtype name, or "str" for a variable-length UTF-8 string
    required: bool
    doc: str


DATASETS: dict[str, DatasetSpec] = {
    d.name: d
    for d in (
        DatasetSpec("rgb", ("H", "W", 3), "uint8", True, "colour image"),
        DatasetSpec("depth", ("H", "W"), "float32", True, "ground-truth planar depth, m; 0 = unknown"),
        DatasetSpec("intrinsics", (3, 3), "float64", True, "pinhole K of the RGB camera, pixels"),
        DatasetSpec("zone_depth", ("R", "C"), "float32", True, "planar depth of each zone's return in the RGB camera, m; NaN = none"),
        DatasetSpec("zone_range", ("R", "C"), "float32", True, "distance reported by the sensor (radial, or perpendicular per range.reports), m; NaN = none"),
        DatasetSpec("zone_valid", ("R", "C"), "bool", True, "a return is reported"),
        DatasetSpec("zone_label", ("R", "C"), "uint8", True, "outcome codes of dtofsim.LABELS (0 accurate, 1-5 missing, 16-21 wrong)"),
        DatasetSpec("zone_uv", ("R", "C", 2), "float32", True, "pixel (x, y) in the RGB image of each zone's point"),
        DatasetSpec("zone_sigma", ("R", "C"), "float32", True, "range uncertainty, m; NaN = none"),
        DatasetSpec("zone_signal", ("R", "C"), "float32", True, "peak signal, photon counts"),
        DatasetSpec("zone_ambient", ("R", "C"), "float32", False, "ambient counts per bin"),
        DatasetSpec("zone_targets", ("R", "C", "K"), "float32", False, "ranges of further returns, m; NaN = none"),
        DatasetSpec("zone_hist", ("R", "C", "B"), "float32", False, "per-zone photon-count histogram"),
        DatasetSpec("albedo", ("H", "W"), "float32", False, "diffuse reflectance in [0, 1]"),
        DatasetSpec("normals", ("H", "W", 3), "float16", False, "unit normals, camera frame (x right, y down, z forward); float16 to halve the size"),
        DatasetSpec("material", ("H", "W"), "uint8", False, "codes of dtofsim.MATERIALS"),
        DatasetSpec("mde_inv", ("H", "W"), "float32", False, "monocular-depth prior, relative inverse depth"),
        DatasetSpec("zone_anomaly", ("R", "C"), "bool", False, "zones the anomaly detector flags (added by `dtofsim detect`)"),
        DatasetSpec("source", (), "str", True, "provenance: where the frame came from"),
        DatasetSpec("scene_json", (), "str", True, "scene description as JSON ('null' when none)"),
        DatasetSpec("sim_config", (), "str", True, "the simulator's own text of what produced the zones"),
        DatasetSpec("frame_index", (), "int64", True, "global frame index in the job (the simulator's sample_id)"),
        DatasetSpec("frame_seed", (), "uint64", True, "seed the source used for this frame (0 when it uses none)"),
        DatasetSpec("strings_sha256", (32,), "uint8", False, "sha256 of the frame's strings (source, scene_json, "
                    "sim_config; each as 8-byte little-endian length + UTF-8), checked when one is read (1.2)"),
        DatasetSpec("sequence_id", (), "int64", False, "(1.3) sequence of the frame (frame_index // conditions.sequence_length); its frames share one draw of the conditions"),
        DatasetSpec("cond_signal_scale", (), "float32", False, "the sequence's photon-budget multiplier (signal_at_1m·scale)"),
        DatasetSpec("cond_ambient_scale", (), "float32", False, "the sequence's ambient multiplier (ambient_per_bin·scale)"),
        DatasetSpec("cond_noise_floor_m", (), "float32", False, "the sequence's noise floor (noise.floor_m), m"),
        DatasetSpec("cond_bias_m", (), "float32", False, "the sequence's range offset added to noise.bias_m, m"),
        DatasetSpec("cond_motion_m", (), "float32", False, "the sensor's displacement along its axis since the previous frame, m (> 0 towards the scene)"),
    )
}

# File attributes every shard carries (all strings unless noted).
REQUIRED_ATTRS = (
    "format",  # FORMAT_NAME
    "schema_version",  # SCHEMA_VERSION
    "dtofsim_version",
    "job_id",  # sha256 of the job configuration (manifest.json "job")
    "sensor",
    "profile_toml",
    "profile_sha256",
    "preset",
    "components",  # "od,sr,...", "none" for none, "" when the preset decides
    "source_spec",
    "root_seed",  # int
    "shard_index",  # int
    "first_frame",  # int
    "num_frames",  # int
    "max_range_m",  # float
    "compression",
    "command",  # the exact command line; the one attribute left out of the content checksum
)
CHECKED_SINCE = "1.1"
"""First schema version whose datasets all carry Fletcher-32 and whose file has `attrs_sha256`
(sha256 of the attributes, checked when a reader opens the file)."""
STRINGS_CHECKED_SINCE = "1.2"
"""First schema version whose shards carry `strings_sha256` (required from then on)."""
STRING_DATASETS = ("source", "scene_json", "sim_config")
"""The per-frame strings, in the order `strings_sha256` hashes them."""
UNHASHED_ATTRS = frozenset({"command", "content_sha256", "attrs_sha256"})
"""Attributes left out of the content checksum: the command line (differs between runs that
write the same content, e.g. another `--workers`) and the checksum itself."""


def check_version(version: object, where: str) -> None:
    """Refuse a schema this reader cannot read, naming the file and both versions."""
    text = str(version)
    try:
        major = int(text.split(".")[0])
    except ValueError as err:
        raise SchemaError(f"{where}: attribute schema_version={text!r} is not 'major.minor'") from err
    ours = int(SCHEMA_VERSION.split(".")[0])
    if major > ours:
        raise SchemaError(
            f"{where}: shard schema version {text} is newer than this dtofsim reads "
            f"({SCHEMA_VERSION}); upgrade dtofsim to read it"
        )
    if major < ours:
        raise SchemaError(f"{where}: shard schema version {text} is older than {SCHEMA_VERSION} and no longer read")


COMPRESSIONS: Registry[Callable[[], dict]] = Registry("compression")
"""Compression name (`--compression`) → h5py `create_dataset` keywords of its filter pipeline."""


@COMPRESSIONS.register("blosc-lz4")
def _blosc_lz4() -> dict:
    return _blosc("lz4")


@COMPRESSIONS.register("blosc-zstd")
def _blosc_zstd() -> dict:
    return _blosc("zstd")


def _blosc(cname: Literal["lz4", "zstd"]) -> dict:
    import hdf5plugin

    # nthreads is not part of the filter options, so output bytes do not depend on it.
    return {**hdf5plugin.Blosc(cname=cname, clevel=5, shuffle=hdf5plugin.Blosc.SHUFFLE), "fletcher32": True}


@COMPRESSIONS.register("gzip")
def _gzip() -> dict:
    return {"compression": "gzip", "compression_opts": 4, "shuffle": True, "fletcher32": True}


@COMPRESSIONS.register("lzf")
def _lzf() -> dict:
    return {"compression": "lzf", "shuffle": True, "fletcher32": True}


@COMPRESSIONS.register("none")
def _none() -> dict:
    return {"fletcher32": True}


def compression_kwargs(name: str) -> dict:
    """h5py `create_dataset` keywords for one of COMPRESSIONS, Fletcher-32 included (h5py puts
    it last in the pipeline, so it checks the stored, compressed bytes before decompression)."""
    if name not in COMPRESSIONS:
        raise ValueError(f"compression={name!r}: expected one of {', '.join(COMPRESSIONS.names())}")
    return COMPRESSIONS[name]()


def numpy_dtype(spec: DatasetSpec) -> np.dtype:
    """The numpy dtype a reader gets back for a dataset (object for strings)."""
    return np.dtype(object) if spec.dtype == "str" else np.dtype(spec.dtype)
