"""`dtofsim generate`: a source of ground-truth frames → simulate → shards, resumable and
worker-independent.

`sources` (procedural rooms, scene files, datasets, synthetic rooms: anything that yields
`Frame`s) · `job` (`GenerateSpec`, shard tasks, the local and Ray engines).
"""

from .job import (
    GenerateSpec,
    Progress,
    ResumeError,
    run_generate,
    shard_attrs,
    summary,
    write_shard,
)

__all__ = ["GenerateSpec", "Progress", "ResumeError", "run_generate", "shard_attrs", "summary", "write_shard"]
