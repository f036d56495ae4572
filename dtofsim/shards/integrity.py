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
    file_sha256,
    shard_name,
)
from .reader import (
    attrs_dict,
    content_checksum,
    open_shard,
    read_frame,
    to_frame,
    to_measurement,
)
from .schema import DATASETS, SCHEMA_VERSION, SchemaError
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


def _foreign(path: Path, man: Manifest) -> str | None:
    """Why a file that fails its checksum is another job's shard, or None."""
    try:
        with open_shard(path) as f:
            other = attrs_dict(f).get("job_id")
    except Exception:
        return None
    return None if other == man.job_id else f"a shard of job {str(other)[:12]}, not this directory's {man.job_id[:12]}"


def _check_one(out: Path, rec: ShardRecord, man: Manifest, deep: bool) -> Problem | None:
    """The one problem of a listed shard, or None; whatever the damage, never raises."""
    try:
        return _check_listed(out, rec, man, deep)
    except Exception as err:
        return Problem(rec.name, "corrupt", f"unreadable ({type(err).__name__}: {err})")


def _check_listed(out: Path, rec: ShardRecord, man: Manifest, deep: bool) -> Problem | None:
    path = out / rec.name
    if not path.is_file():
        return Problem(rec.name, "missing", "listed in the manifest but the file is absent")
    size = path.stat().st_size
    if size != rec.bytes or file_sha256(path) != rec.sha256:
        why = _foreign(path, man)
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
        if attrs.get("job_id") != man.job_id:
            return Problem(rec.name, "foreign", f"job_id {str(attrs.get('job_id'))[:12]} is not this directory's {man.job_id[:12]}")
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


def verify(directory: str | Path, *, deep: bool = True) -> VerifyReport:
    """Check a shard directory against its manifest and the schema (see module docstring)."""
    out = Path(directory)
    report = VerifyReport(str(out))
    try:
        man, record_problems = Manifest.load_lenient(out)
    except (FileNotFoundError, ValueError, OSError) as err:
        report.problems.append(Problem(MANIFEST_NAME, "missing" if isinstance(err, FileNotFoundError) else "corrupt", str(err)))
        for path in sorted(out.glob("*.h5")):
            report.problems.append(Problem(path.name, "unfinished", "no readable manifest lists it"))
        return report
    for text in record_problems:
        report.problems.append(Problem(MANIFEST_NAME, "corrupt", text))
    malformed = {n for n in (t.split("'")[1] for t in record_problems if t.startswith("shards['"))}
    for index in range(man.num_shards):
        name = shard_name(index)
        rec = man.shards.get(name)
        if rec is None:
            if name in malformed:
                state = "its manifest record is malformed (see manifest.json above), so the file cannot be checked"
            elif (out / name).exists():
                state = "file present but not listed (its run was interrupted)"
            else:
                state = "not written yet"
            report.problems.append(Problem(name, "unfinished", f"{state}; `dtofsim generate ... --resume` writes it"))
            continue
        report.checked += 1
        problem = _check_one(out, rec, man, deep)
        if problem is not None:
            report.problems.append(problem)
    expected = {shard_name(i) for i in range(man.num_shards)}
    for path in sorted(out.glob("*.h5")):
        if path.name not in expected and path.name not in man.shards:
            why = _foreign(path, man) or "not listed in the manifest"
            report.problems.append(Problem(path.name, "foreign", why))
    for name in sorted(set(man.shards) - expected):
        report.problems.append(Problem(name, "foreign", "listed in the manifest but outside the job's shard range"))
    for tmp in sorted([*out.glob(TEMP_GLOB), *out.glob(MANIFEST_TEMP_GLOB)]):
        report.warnings.append(f"{tmp.name}: temp file of an interrupted run (never read; `dtofsim generate ... --resume` removes it)")
    return report


INFO_CHECKS = "existence, size and schema of every listed shard (not its checksums: `dtofsim shards verify`)"
"""What `info` checks of each shard before it counts the shard's frames (issue 19 §2)."""


def _light_check(out: Path, rec: ShardRecord, man: Manifest) -> Problem | None:
    """The problem `info` sees in a listed shard without reading its data, or None."""
    path = out / rec.name
    if not path.is_file():
        return Problem(rec.name, "missing", "listed in the manifest but the file is absent")
    size = path.stat().st_size
    if size != rec.bytes:
        kind = "truncated" if size < rec.bytes else "corrupt"
        return Problem(rec.name, kind, f"{size} bytes, the manifest records {rec.bytes}")
    try:
        with open_shard(path) as f:
            attrs = attrs_dict(f)
    except Exception as err:  # SchemaError, CorruptShardError, an HDF5 that does not open
        return Problem(rec.name, "corrupt", str(err))
    if attrs.get("job_id") != man.job_id or int(attrs["shard_index"]) != rec.index:
        return Problem(rec.name, "foreign", f"shard {attrs.get('shard_index')} of job {str(attrs.get('job_id'))[:12]}, "
                       f"listed as shard {rec.index} of {man.job_id[:12]}")
    return None


def info(directory: str | Path) -> dict[str, Any]:
    """A summary of a shard directory: frames, sensor, preset, sizes, shapes.

    Frames are counted only in listed shards that exist, have their recorded size and open as a
    shard of this job (`INFO_CHECKS`); the others are named in "problems"."""
    out = Path(directory)
    man = Manifest.load(out)
    job = man.job
    summary: dict[str, Any] = {
        "directory": str(out),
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
    problems = {name: _light_check(out, rec, man) for name, rec in sorted(man.shards.items())}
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
    first = next((out / r.name for r in good), None)
    if first is not None:
        try:
            with open_shard(first) as f:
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
    out = Path(directory)
    man = Manifest.load(out)
    for name in sorted(man.shards):
        rec = man.shards[name]
        with open_shard(out / name) as f:
            for i in range(rec.frames):
                yield rec.first_frame + i, read_frame(f, i)
