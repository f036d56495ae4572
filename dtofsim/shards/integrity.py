"""Shard directories: the public entry points (`verify`, `info`, `iter_shards`) over the schema
(`schema`), writer (`writer`), reader (`reader`) and manifest (`manifest`) of this package.

A shard directory is `DIR/manifest.json` + `DIR/shard-XXXXX.h5`; docs/SHARDS.md documents the
format for readers without dtofsim. `verify` trusts nothing: it checks every listed file's size,
byte checksum, schema, job id and recomputed array checksum, and names every file that fails.
It never stops at the first problem and never crashes on damage: a malformed manifest record,
HDF5 metadata that no longer parses and a missing file are all reported in one run.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from .manifest import (
    MANIFEST_NAME,
    MANIFEST_TEMP_GLOB,
    TEMP_GLOB,
    Manifest,
    ShardRecord,
    check_shard_name,
    file_sha256,
    shard_name,
)
from .reader import (
    attrs_dict,
    content_checksum,
    open_shard,
    open_stored_shard,
    read_frame,
    to_frame,
    to_measurement,
)
from .schema import DATASETS, SCHEMA_VERSION, SchemaError
from .store import Store, open_store
from .writer import ShardWriter, frame_record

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
    "verify_file",
]


@dataclass(frozen=True)
class Problem:
    """One file that is not what the manifest says: kind is missing, truncated, corrupt,
    foreign (another job's, or not listed) or unfinished (a shard the job still lacks)."""

    file: str
    kind: str
    detail: str

    def __str__(self) -> str:
        return f"{self.kind}: {self.file}: {self.detail}"


@dataclass
class VerifyReport:
    directory: str
    checked: int = 0
    problems: list[Problem] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


def _foreign(path: Path, job: str) -> str | None:
    """Why a file that fails its checksum is another job's shard, or None."""
    try:
        with open_shard(path) as f:
            other = attrs_dict(f).get("job_id")
    except Exception:
        return None
    return None if other == job else f"a shard of job {str(other)[:12]}, not this directory's {job[:12]}"


def _check_one(store: Store, rec: ShardRecord, man: Manifest, deep: bool) -> Problem | None:
    """The one problem of a listed shard, or None; whatever the damage, never raises."""
    try:
        if not store.is_file(rec.name):
            return Problem(rec.name, "missing", "listed in the manifest but the file is absent")
        with store.local_file(rec.name) as path:  # an object store's shard: downloaded once, then as local
            return _check_listed(path, rec, man.job_id, deep)
    except Exception as err:
        return Problem(rec.name, "corrupt", f"unreadable ({type(err).__name__}: {err})")


def verify_file(path: Path, rec: ShardRecord) -> Problem | None:
    """The problem of one shard file against its record (size, file SHA-256, schema, attribute and
    array checksums), or None: a worker checks the shard it staged before uploading it."""
    try:
        with open_shard(path) as f:
            job = str(attrs_dict(f).get("job_id"))
        return _check_listed(path, rec, job, deep=True)
    except Exception as err:
        return Problem(rec.name, "corrupt", f"unreadable ({type(err).__name__}: {err})")


def _check_listed(path: Path, rec: ShardRecord, job: str, deep: bool) -> Problem | None:
    if not path.is_file():
        return Problem(rec.name, "missing", "listed in the manifest but the file is absent")
    size = path.stat().st_size
    if size != rec.bytes or file_sha256(path) != rec.sha256:
        why = _foreign(path, job)
        if why is not None:
            return Problem(rec.name, "foreign", why)
        if size < rec.bytes:
            return Problem(rec.name, "truncated", f"{size} bytes, the manifest records {rec.bytes}")
        if size > rec.bytes:
            return Problem(rec.name, "corrupt", f"{size} bytes, the manifest records {rec.bytes}")
        return Problem(rec.name, "corrupt", "file sha256 differs from the manifest")
    try:
        f = open_shard(path)
    except SchemaError as err:
        return Problem(rec.name, "corrupt", str(err))
    with f:
        attrs = attrs_dict(f)
        if attrs.get("job_id") != job:
            return Problem(rec.name, "foreign", f"job_id {str(attrs.get('job_id'))[:12]} is not this directory's {job[:12]}")
        if int(attrs["shard_index"]) != rec.index or int(attrs["num_frames"]) != rec.frames:
            return Problem(rec.name, "foreign", f"holds shard {attrs['shard_index']} ({attrs['num_frames']} frames), listed as {rec.index} ({rec.frames})")
        if deep:
            try:
                got = content_checksum(f)
            except (OSError, RuntimeError, KeyError, ValueError) as err:  # a chunk fails Fletcher-32 / decompression
                return Problem(rec.name, "corrupt", f"unreadable data ({err})")
            if got != rec.content_sha256:
                return Problem(rec.name, "corrupt", "array checksum differs from the manifest")
    return None


def _foreign_unlisted(store: Store, name: str, job: str) -> str | None:
    """`_foreign` of an unlisted `*.h5` file; on an object store only for plain shard names (the
    store joins no other name to the directory)."""
    if store.remote:
        try:
            check_shard_name(name)
        except ValueError:
            return None
    try:
        with store.local_file(name) as path:
            return _foreign(path, job)
    except Exception:
        return None


def verify(directory: str | Path | Store, *, deep: bool = True) -> VerifyReport:
    """Check a shard directory (a folder or an object store's URL) against its manifest and the
    schema (see module docstring); an object store's shards are downloaded one at a time."""
    store = open_store(directory)
    report = VerifyReport(store.location)
    try:
        man, record_problems = store.load_manifest(lenient=True)
    except (FileNotFoundError, ValueError, OSError) as err:
        report.problems.append(Problem(MANIFEST_NAME, "missing" if isinstance(err, FileNotFoundError) else "corrupt", str(err)))
        for name in store.names("*.h5"):
            report.problems.append(Problem(name, "unfinished", "no readable manifest lists it"))
        return report
    for text in record_problems:
        report.problems.append(Problem(MANIFEST_NAME, "corrupt", text))
    malformed = {n for n in (t.split("'")[1] for t in record_problems if t.startswith("shards['"))}
    present = set(store.names("*.h5"))
    for index in range(man.num_shards):
        name = shard_name(index)
        rec = man.shards.get(name)
        if rec is None:
            if name in malformed:
                state = "its manifest record is malformed (see manifest.json above), so the file cannot be checked"
            elif name in present:
                state = "file present but not listed (its run was interrupted)"
            else:
                state = "not written yet"
            report.problems.append(Problem(name, "unfinished", f"{state}; `dtofsim generate ... --resume` writes it"))
            continue
        report.checked += 1
        problem = _check_one(store, rec, man, deep)
        if problem is not None:
            report.problems.append(problem)
    expected = {shard_name(i) for i in range(man.num_shards)}
    for name in sorted(present):
        if name not in expected and name not in man.shards:
            why = _foreign_unlisted(store, name, man.job_id) or "not listed in the manifest"
            report.problems.append(Problem(name, "foreign", why))
    for name in sorted(set(man.shards) - expected):
        report.problems.append(Problem(name, "foreign", "listed in the manifest but outside the job's shard range"))
    for tmp in (*store.names(TEMP_GLOB), *store.names(MANIFEST_TEMP_GLOB)):
        report.warnings.append(f"{tmp}: temp file of an interrupted run (never read; `dtofsim generate ... --resume` removes it)")
    return report


INFO_CHECKS = "existence, size and schema of every listed shard (not its checksums: `dtofsim shards verify`)"
"""What `info` checks of each shard before it counts the shard's frames (issue 19 §2)."""


def _light_check(store: Store, rec: ShardRecord, man: Manifest) -> Problem | None:
    """The problem `info` sees in a listed shard without reading its data, or None."""
    st = store.stat(rec.name)
    if st is None:
        return Problem(rec.name, "missing", "listed in the manifest but the file is absent")
    if st.size != rec.bytes:
        kind = "truncated" if st.size < rec.bytes else "corrupt"
        return Problem(rec.name, kind, f"{st.size} bytes, the manifest records {rec.bytes}")
    try:
        with open_stored_shard(store, rec.name) as f:
            attrs = attrs_dict(f)
    except Exception as err:  # SchemaError, CorruptShardError, an HDF5 that does not open
        return Problem(rec.name, "corrupt", str(err))
    if attrs.get("job_id") != man.job_id or int(attrs["shard_index"]) != rec.index:
        return Problem(rec.name, "foreign", f"shard {attrs.get('shard_index')} of job {str(attrs.get('job_id'))[:12]}, "
                       f"listed as shard {rec.index} of {man.job_id[:12]}")
    return None


def info(directory: str | Path | Store) -> dict[str, Any]:
    """A summary of a shard directory (a folder or an object store's URL): frames, sensor,
    preset, sizes, shapes.

    Frames are counted only in listed shards that exist, have their recorded size and open as a
    shard of this job (`INFO_CHECKS`); the others are named in "problems"."""
    store = open_store(directory)
    man = store.load_manifest()
    job = man.job
    summary: dict[str, Any] = {
        "directory": store.location,
        "job_id": man.job_id,
        "sensor": job.get("sensor_name", job.get("sensor")),
        "source": job.get("source"),
        "preset": job.get("preset"),
        "components": job.get("components"),
        "seed": job.get("seed"),
        "frames_total": man.frames_total,
        "shards_total": man.num_shards,
        "checked": INFO_CHECKS,
    }
    problems = {name: _light_check(store, rec, man) for name, rec in sorted(man.shards.items())}
    good = [man.shards[n] for n, prob in problems.items() if prob is None]
    summary |= {
        "frames_done": sum(r.frames for r in good),
        "shards_done": len(good),
        "complete": man.complete and len(good) == len(man.shards),
        "problems": [str(prob) for prob in problems.values() if prob is not None],
        "bytes": sum(r.bytes for r in good),
        "compression": job.get("compression"),
        "schema_version": job.get("schema_version"),
        "dtofsim_version": job.get("dtofsim_version"),
    }
    summary["bytes_per_frame"] = summary["bytes"] / summary["frames_done"] if summary["frames_done"] else None
    first = next((r.name for r in good), None)
    if first is not None:
        try:
            with open_stored_shard(store, first) as f:
                summary["datasets"] = {
                    name: {"shape_per_frame": list(f[name].shape[1:]), "dtype": str(f[name].dtype)}
                    for name in DATASETS if name in f
                }
                summary["max_range_m"] = float(f.attrs["max_range_m"])
        except SchemaError as err:
            summary["datasets_error"] = str(err)
    return summary


def report_dict(report: VerifyReport) -> dict[str, Any]:
    return {"directory": report.directory, "ok": report.ok, "checked": report.checked,
            "problems": [asdict(p) for p in report.problems], "warnings": report.warnings}


def iter_frames(directory: str | Path) -> Any:
    """Yield (global index, record dict) over every listed shard in order (for small tools)."""
    store = open_store(directory)
    man = store.load_manifest()
    for name in sorted(man.shards):
        rec = man.shards[name]
        with open_stored_shard(store, name) as f:
            for i in range(rec.frames):
                yield rec.first_frame + i, read_frame(f, i)
