"""The output folder of a generation job: created and writable, enough room for what is left, and
its manifest: a new job, the same job resumed (only missing or damaged shards are rewritten), or
a refusal (another job's shards, shards without `--resume`)."""

from __future__ import annotations

import os
from pathlib import Path

from ..diskspace import translate_enospc
from ..shards.manifest import (
    MANIFEST_NAME,
    MANIFEST_TEMP_GLOB,
    TEMP_GLOB,
    Manifest,
    job_id,
    shard_name,
)
from ..shards.store import LocalStore, Store, staging_dir
from .shard import _context
from .spec import GenerateSpec

__all__ = ["OutputError", "ResumeError", "check_resources", "check_source_length", "make_dir", "prepare", "save_manifest"]


class ResumeError(ValueError):
    """The output directory holds another job's shards, or shards without `--resume`."""


class OutputError(ValueError):
    """The output directory cannot be created or written."""


def make_dir(out: Path) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
    except FileExistsError as err:
        raise OutputError(f"out_dir {out}: exists and is not a directory") from err
    except OSError as err:
        raise OutputError(f"out_dir {out}: cannot create the directory ({err.strerror}: {err.filename or out})") from err
    if not os.access(out, os.W_OK | os.X_OK):
        raise OutputError(f"out_dir {out}: the directory is not writable by this user")


def _frame_size(spec: GenerateSpec) -> tuple[int, int]:
    """(W, H) of the job's frames without rendering: the spec's, the source's, else frame 0's."""
    if spec.resolution is not None:
        return int(spec.resolution[0]), int(spec.resolution[1])
    _, source = _context(spec)
    res = getattr(source, "resolution", None)
    if res is not None:
        return int(res[0]), int(res[1])
    frame, _ = source.frame(0)
    return int(frame.width), int(frame.height)


def check_resources(spec: GenerateSpec, store: Store, workers: int, resume: bool) -> None:
    """Refuse, before anything is written, a job that cannot fit (dtofsim.generate.resources): on
    an object store, the shards that `workers` tasks stage at once must fit the local staging folder."""
    from ..profile import load_profile
    from ..sources import source_kind
    from .resources import DEFAULT_SPP, MAX_COMPRESSION, check_disk, check_frame, frame_stored_bytes

    profile = load_profile(spec.sensor)
    w, h = _frame_size(spec)
    left, per_frame, measured = spec.frames, frame_stored_bytes(profile, w, h, spec.keep_histogram) / MAX_COMPRESSION, False
    if resume and store.is_file(MANIFEST_NAME):
        try:
            man = store.load_manifest()
        except ValueError:
            man = None  # prepare reports it
        if man is not None and man.shards:
            left = max(0, spec.frames - man.frames_done)
            per_frame, measured = sum(r.bytes for r in man.shards.values()) / man.frames_done, True
    processes = min(workers, spec.num_shards)
    if isinstance(store, LocalStore):
        check_disk(store.root, left, per_frame, measured=measured)
    else:
        check_disk(staging_dir(), min(left, spec.shard_size * processes), per_frame, measured=measured)
    renders = source_kind(spec.source)[1].renders
    check_frame(profile, w, h, processes=processes, shard_frames=min(spec.shard_size, spec.frames),
                keep_histogram=spec.keep_histogram, spp=(spec.spp or DEFAULT_SPP) if renders else None)


def prepare(spec: GenerateSpec, store: Store, resume: bool, command: str) -> tuple[Manifest, list[int]]:
    """Load or start the manifest; return the shard indices still to write."""
    from ..profile import load_profile

    profile = load_profile(spec.sensor)
    job = spec.job(profile)
    out = store.location
    existing = store.names("shard-*.h5")
    if store.is_file(MANIFEST_NAME):
        if not resume:
            raise ResumeError(f"{out}: already holds a dtofsim job ({MANIFEST_NAME}); pass resume=True to finish it, or choose another `out_dir`")
        man = store.load_manifest()
        if man.job_id != job_id(job):
            diff = sorted(k for k in set(job) | set(man.job) if job.get(k) != man.job.get(k))
            detail = ", ".join(f"{k}: {man.job.get(k)!r} there, {job.get(k)!r} now" for k in diff)
            raise ResumeError(f"{out}/{MANIFEST_NAME}: written by a different job; cannot resume ({detail})")
    elif existing:
        raise ResumeError(f"{out}: holds shard files ({existing[0]}, ...) but no {MANIFEST_NAME}; choose an empty `out_dir`")
    else:
        man = Manifest(job=job, frames_total=spec.frames, shard_size=spec.shard_size)
    if isinstance(store, LocalStore):  # left by a killed run (we hold the lock); never a finished file
        for tmp in (*store.root.glob(TEMP_GLOB), *store.root.glob(MANIFEST_TEMP_GLOB)):
            tmp.unlink()
    todo = []
    for index in range(spec.num_shards):
        name = shard_name(index)
        rec = man.shards.get(name)
        if rec is not None and store.holds(rec):
            continue
        man.shards.pop(name, None)
        todo.append(index)
    man.commands.append(command)
    save_manifest(store, man)
    return man, todo


def save_manifest(store: Store, man: Manifest) -> None:
    """Replace the directory's manifest (a full local disk becomes DiskFullError naming it)."""
    if isinstance(store, LocalStore):
        with translate_enospc(store.path(MANIFEST_NAME)):
            store.save_manifest(man)
    else:
        store.save_manifest(man)


def check_source_length(spec: GenerateSpec) -> None:
    _, source = _context(spec)
    if source.length is not None and spec.frames > source.length:
        raise ValueError(f"frames {spec.frames}: source {spec.source!r} has only {source.length} frames")
