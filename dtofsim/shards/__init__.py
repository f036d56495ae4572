"""`Measurement`s on disk: HDF5 shards with a manifest (format: docs/SHARDS.md).

`schema` (names, dtypes, versions) · `writer` (one shard, atomically) · `reader` (frames back) ·
`manifest` (the job record and per-shard checksums) · `update` (add datasets to written shards) ·
`integrity` (`verify`, `info`: the public entry points).
"""

from .integrity import (
    DATASETS,
    SCHEMA_VERSION,
    Manifest,
    Problem,
    SchemaError,
    ShardRecord,
    ShardWriter,
    VerifyReport,
    frame_record,
    info,
    open_shard,
    read_frame,
    report_dict,
    to_frame,
    to_measurement,
    verify,
)

__all__ = [
    "DATASETS",
    "SCHEMA_VERSION",
    "Manifest",
    "Problem",
    "SchemaError",
    "ShardRecord",
    "ShardWriter",
    "VerifyReport",
    "frame_record",
    "info",
    "open_shard",
    "read_frame",
    "report_dict",
    "to_frame",
    "to_measurement",
    "verify",
]
