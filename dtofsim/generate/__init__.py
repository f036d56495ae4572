"""`dtofsim generate`: a source of ground-truth frames → simulate → shards, resumable and
worker-independent.

`spec` (`GenerateSpec`: what shard content depends on) · `shard` (one shard, written in any
process) · `resume` (the output folder: checks, manifest, what is left to write) · `job`
(`run_generate`: the lock, and the shards as tasks of `dtofsim.executor`) · `jobfile`
(`--config`) · `plausibility` (the implausible-depth warning) · `resources` (size and memory
checks before a job starts). The frames come from `dtofsim.sources`.
"""

from .job import GenerateSpec, ResumeError, run_generate, summary
from .shard import shard_attrs, write_shard

__all__ = ["GenerateSpec", "ResumeError", "run_generate", "shard_attrs", "summary", "write_shard"]
