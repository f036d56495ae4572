"""`Measurement`s on disk: HDF5 shards with a manifest (format: docs/SHARDS.md).

`schema` (names, dtypes, versions) · `writer` (one shard, atomically) · `reader` (frames back) ·
`manifest` (the job record and per-shard checksums) · `update` (add datasets to written shards) ·
`integrity` (`verify`, `info`: the public entry points).
"""

from . import integrity
from .integrity import *  # noqa: F403  (the public names are integrity.__all__)

__all__ = list(integrity.__all__)
