"""`dtofsim generate`: source → frames → simulate → shards, resumable and worker-independent.

`run_generate` checks the output folder and the resources (`resume`), takes the folder's lock,
and writes every missing shard (`shard`) as one task of the executor (`dtofsim.executor`: inline,
a spawn process pool, or Ray), with one progress bar. A shard's arrays depend only on (root seed,
shard index, inputs, options), so any `--workers` or `--engine` writes the same content (the
`command` attribute is the only difference). `out_dir` is a folder or an object store's URL
(`s3://bucket/prefix`, dtofsim.shards.store): there each task stages its shard on its own node,
checks it and uploads it, so Ray nodes need no shared file system; with a folder and Ray, the
folder must be on storage every node sees.
"""

from __future__ import annotations

import errno
import json
import shlex
import sys
from pathlib import Path
from typing import Any

from ..executor import check_engine, run_tasks
from ..progress import Progress
from ..shards.manifest import Manifest, ShardRecord
from ..shards.store import LocalStore, RemoteStore, Store, open_store
from ..sources import source_kind
from .plausibility import warn_once
from .resume import (
    OutputError,
    ResumeError,
    check_resources,
    check_source_length,
    make_dir,
    prepare,
    save_manifest,
)
from .shard import shard_attrs, shard_task, worker_setup, write_shard
from .spec import DEFAULT_SHARD_SIZE, GenerateSpec

__all__ = ["DEFAULT_SHARD_SIZE", "GenerateSpec", "OutputError", "ResumeError", "run_generate", "shard_attrs",
           "summary", "write_shard"]


def run_generate(spec: GenerateSpec, out_dir: str | Path, *, workers: int = 1, engine: str = "local",
                 address: str | None = None, resume: bool = False, command: str | None = None,
                 progress: bool = True, resolved_job: dict[str, Any] | None = None) -> Manifest:
    """Write every missing shard of `spec` into `out_dir`; returns the final manifest.

    `resolved_job` (the CLI's every content option, dtofsim.generate.jobfile) is stored in the manifest."""
    check_engine(engine, workers)
    if str(out_dir).strip() == "":
        raise ValueError("out_dir: empty path; name the output directory (out_dir='.' for the current one)")
    store = open_store(out_dir)
    command = command if command is not None else shlex.join(sys.argv)
    check_source_length(spec)
    check_resources(spec, store, workers, resume)
    if isinstance(store, LocalStore):
        make_dir(store.root)
    elif isinstance(store, RemoteStore):
        store.check_reachable()
    out = store.location
    try:
        with store.lock(command):
            return _run_locked(spec, store, workers, engine, address, resume, command, progress, resolved_job)
    except PermissionError as err:
        raise OutputError(f"out_dir {out}: cannot write {err.filename or out} ({err.strerror})") from err
    except OSError as err:
        if err.errno in (errno.EROFS, errno.EACCES):
            raise OutputError(f"out_dir {out}: cannot write {err.filename or out} ({err.strerror})") from err
        raise


def _run_locked(spec: GenerateSpec, store: Store, workers: int, engine: str, address: str | None, resume: bool,
                command: str, progress: bool, resolved_job: dict[str, Any] | None = None) -> Manifest:
    man, todo = prepare(spec, store, resume, command)
    if resolved_job is not None and man.resolved_job != resolved_job:
        man.resolved_job = resolved_job
        save_manifest(store, man)
    bar = Progress(spec.frames, initial=man.frames_done, enabled=progress)

    def done(rec: ShardRecord) -> None:
        man.shards[rec.name] = rec
        save_manifest(store, man)

    # Ray tasks may run on another node: an absolute path (shared storage) or the store's URL
    target = str(store.root.resolve()) if isinstance(store, LocalStore) and engine == "ray" else store.location
    try:
        run_tasks(shard_task, [(spec, target, index, command) for index in todo], on_result=done, engine=engine,
                  workers=workers, address=address, bar=bar, units=lambda rec: rec.frames,
                  on_message=lambda message: warn_once(*message), worker_setup=worker_setup,
                  setup_args=(source_kind(spec.source)[1].renders,), retries=2)
    finally:
        bar.close()
    return man


def summary(man: Manifest) -> str:
    """One line for the end of a run."""
    size = sum(r.bytes for r in man.shards.values())
    return json.dumps({"frames": man.frames_done, "shards": len(man.shards), "bytes": size, "complete": man.complete})
