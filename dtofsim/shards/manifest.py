"""`manifest.json`: the job that writes a shard directory and the shards it has finished.

A shard is listed only after its file is complete and renamed into place, so a listed shard with
a matching file checksum is finished and anything else is not (a run killed at any moment leaves
at worst an unlisted file or a `.shard-*.h5.tmp`, which `--resume` redoes). The manifest itself
is replaced atomically (temp file + fsync + rename) after every finished shard.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from ..atomic import atomic_write_text

__all__ = [
    "MANIFEST_NAME",
    "Manifest",
    "ShardRecord",
    "check_shard_name",
    "file_sha256",
    "job_id",
    "shard_bounds",
    "shard_count",
    "shard_name",
]

MANIFEST_NAME = "manifest.json"
MANIFEST_FORMAT = "dtofsim-shards-manifest"
MAX_SHARDS = 1_000_000
"""More shards than this in one directory is a damaged manifest or a mistyped --frames."""


def shard_name(index: int) -> str:
    """File name of shard `index` (5 digits: 100k shards before names stop sorting)."""
    return f"shard-{index:05d}.h5"


def temp_name(index: int) -> str:
    """Prefix of the temp names shard `index` is written under before its rename (the writer
    appends `.PID-TOKEN.tmp`); hidden and never matched by `*.h5`."""
    return f".shard-{index:05d}.h5"


TEMP_GLOB = ".shard-*.tmp"
"""Temp files of shard writers and rewriters (any version's naming)."""
MANIFEST_TEMP_GLOB = f".{MANIFEST_NAME}.*.tmp"
"""Temp files of a manifest rewrite (`dtofsim.atomic.atomic_write_text`) that a kill interrupted."""

_INT_FIELDS = ("index", "first_frame", "frames", "bytes")
_SHARD_NAME = re.compile(r"shard-[0-9]{5,7}\.h5")
"""What `shard_name` makes: a plain file name, so no manifest entry can point outside its folder."""


def check_shard_name(name: Any, where: str = "shard") -> str:
    """`name` if it is a shard file name as `shard_name` writes it (no folder, no '..'), else
    ValueError naming it: a manifest is a file anyone may hand us, and every reader and writer
    joins its names to the shard directory (issue 19 §1)."""
    if not isinstance(name, str) or _SHARD_NAME.fullmatch(name) is None:
        raise ValueError(f"{where}: {str(name)[:200]!r} is not a shard file name inside the directory "
                         "(expected shard-NNNNN.h5, no folders)")
    return name
_HEX_FIELDS = ("sha256", "content_sha256")
_STORE_URL = re.compile(r"^([A-Za-z][A-Za-z0-9+.-]*://|(s3a?|gs|gcs|az|abfss?|memory|https?):/)")


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def parse_record(name: Any, rec: Any) -> ShardRecord:
    """One entry of the manifest's "shards", type-checked; ValueError naming the field otherwise."""
    where = f"shards[{str(name)[:200]!r}]"
    check_shard_name(name, where)
    if not isinstance(rec, dict):
        raise ValueError(f"{where} is {type(rec).__name__} {rec!r}, expected an object")
    fields = {f.name for f in dataclasses.fields(ShardRecord)}
    if set(rec) != fields:
        extra, missing = sorted(set(rec) - fields), sorted(fields - set(rec))
        raise ValueError(f"{where}: fields missing {missing}" + (f", unknown {extra}" if extra else ""))
    if rec["name"] != name:
        raise ValueError(f"{where}.name is {str(rec['name'])[:200]!r}, expected {name!r}")
    for key in _INT_FIELDS:
        if not _is_int(rec[key]) or rec[key] < 0:
            raise ValueError(f"{where}.{key} is {rec[key]!r}, expected an integer ≥ 0")
    if name != shard_name(rec["index"]):
        raise ValueError(f"{where}.index is {rec['index']}, but shard {rec['index']} is named "
                         f"{shard_name(rec['index'])!r}")
    for key in _HEX_FIELDS:
        v = rec[key]
        if not isinstance(v, str) or len(v) != 64 or any(c not in "0123456789abcdef" for c in v):
            raise ValueError(f"{where}.{key} is {v!r}, expected 64 hex digits")
    return ShardRecord(**rec)


def _check_in_job(rec: ShardRecord, num_shards: int, shard_size: int, frames_total: int) -> None:
    """A record must be one of the job's own shards, holding exactly that shard's frames (a foreign
    entry would otherwise be counted: 12 frames reported for an 8-frame job)."""
    where = f"shards[{rec.name!r}]"
    if rec.index >= num_shards:
        raise ValueError(f"{where}.index is {rec.index}, but the job has {num_shards} shard(s) "
                         f"(frames_total {frames_total}, shard_size {shard_size})")
    first, end = shard_bounds(rec.index, shard_size, frames_total)
    if (rec.first_frame, rec.frames) != (first, end - first):
        raise ValueError(f"{where}: first_frame {rec.first_frame}, frames {rec.frames}; shard {rec.index} "
                         f"of this job holds frames [{first}, {end})")


def file_sha256(path: Path, block: int = 1 << 22) -> str:
    """sha256 of a file's bytes, streamed."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(block):
            h.update(chunk)
    return h.hexdigest()


def job_id(job: dict[str, Any]) -> str:
    """sha256 of the canonical JSON of a job configuration (what shard content depends on)."""
    return hashlib.sha256(json.dumps(job, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


@dataclass(frozen=True)
class ShardRecord:
    """One finished shard: where its frames sit in the job, and two checksums.

    `sha256` covers the file bytes (detects truncation and any flipped byte);
    `content_sha256` covers the arrays and attributes except the command line, so it is equal
    between runs that differ only in `--workers`, `--engine` or `--resume`.
    """

    name: str
    index: int
    first_frame: int
    frames: int
    bytes: int
    sha256: str
    content_sha256: str


def shard_count(frames: int, shard_size: int) -> int:
    """Shards of `shard_size` frames needed for `frames` (the last one may be short)."""
    return -(-frames // shard_size)


def shard_bounds(index: int, shard_size: int, frames: int) -> tuple[int, int]:
    """[first, end) global frame indices of shard `index`: shard k holds [k·K, min((k+1)·K, N))."""
    first = index * shard_size
    return first, min(first + shard_size, frames)


@dataclass
class Manifest:
    """The job configuration and the finished shards of one output directory."""

    job: dict[str, Any]
    frames_total: int
    shard_size: int
    shards: dict[str, ShardRecord] = field(default_factory=dict)
    commands: list[str] = field(default_factory=list)  # every command that wrote here
    resolved_job: dict[str, Any] | None = None  # every content option, paths absolute (generate --config)

    @property
    def job_id(self) -> str:
        return job_id(self.job)

    @property
    def num_shards(self) -> int:
        return shard_count(self.frames_total, self.shard_size)

    def shard_range(self, index: int) -> tuple[int, int]:
        """[first, end) global frame indices of shard `index`."""
        return shard_bounds(index, self.shard_size, self.frames_total)

    @property
    def complete(self) -> bool:
        return all(shard_name(i) in self.shards for i in range(self.num_shards))

    @property
    def frames_done(self) -> int:
        return sum(r.frames for r in self.shards.values())

    def to_json(self) -> str:
        data = {
            "format": MANIFEST_FORMAT,
            "job_id": self.job_id,
            "job": self.job,
            "frames_total": self.frames_total,
            "shard_size": self.shard_size,
            "num_shards": self.num_shards,
            "complete": self.complete,
            "frames_done": self.frames_done,
            "commands": self.commands,
            **({"resolved_job": self.resolved_job} if self.resolved_job is not None else {}),
            "shards": {name: asdict(rec) for name, rec in sorted(self.shards.items())},
        }
        return json.dumps(data, indent=2, sort_keys=True) + "\n"

    def save(self, directory: Path) -> None:
        atomic_write_text(Path(directory) / MANIFEST_NAME, self.to_json())

    @classmethod
    def load(cls, directory: Path) -> Manifest:
        """Read DIR/manifest.json; a clear ValueError naming the file and field when it is not one."""
        man, problems = cls.load_lenient(directory)
        if problems:
            raise ValueError(f"{Path(directory) / MANIFEST_NAME}: {problems[0]}")
        return man

    @classmethod
    def load_lenient(cls, directory: Path) -> tuple[Manifest, list[str]]:
        """The manifest with its well-formed shard records, and what is wrong with the rest.

        For `verify`, which reports every problem in one run: a malformed record is left out
        (and named), the others are kept. Anything wrong outside "shards" is fatal (ValueError).
        """
        if _STORE_URL.match(str(directory)):  # dtofsim.shards.store reads those (Path() turns :// into :/)
            raise ValueError(f"{directory}: an object store's URL; this reads shard folders only (generate, "
                             "shards verify/info and ShardDataset take URLs; copy the prefix to a folder first)")
        path = Path(directory) / MANIFEST_NAME
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no manifest (is this a dtofsim shard directory?)")
        return cls.parse_lenient(path.read_bytes(), str(path))

    @classmethod
    def parse_lenient(cls, content: bytes, path: str) -> tuple[Manifest, list[str]]:
        """`load_lenient` of a manifest's bytes; `path` names it in messages (a file, or an
        object store's key: dtofsim.shards.store)."""
        try:
            data = json.loads(content.decode("utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as err:
            raise ValueError(f"{path}: not valid JSON ({err})") from err
        if not isinstance(data, dict) or data.get("format") != MANIFEST_FORMAT:
            got = data.get("format") if isinstance(data, dict) else type(data).__name__
            raise ValueError(f"{path}: field 'format' is {got!r}, expected {MANIFEST_FORMAT!r}")
        if not isinstance(data.get("job"), dict):
            raise ValueError(f"{path}: field 'job' is {data.get('job')!r}, expected an object")
        for key in ("frames_total", "shard_size"):
            if not _is_int(data.get(key)) or data[key] < 1:
                raise ValueError(f"{path}: field {key!r} is {data.get(key)!r}, expected a positive integer")
        if -(-data["frames_total"] // data["shard_size"]) > MAX_SHARDS:
            raise ValueError(f"{path}: frames_total {data['frames_total']} / shard_size {data['shard_size']} "
                             f"makes more than {MAX_SHARDS} shards")
        commands = data.get("commands", [])
        if not isinstance(commands, list) or not all(isinstance(c, str) for c in commands):
            raise ValueError(f"{path}: field 'commands' is {commands!r}, expected a list of strings")
        problems: list[str] = []
        shards: dict[str, ShardRecord] = {}
        raw = data.get("shards")
        if not isinstance(raw, dict):
            problems.append(f"field 'shards' is {type(raw).__name__} {str(raw)[:60]}, expected an object "
                            "of shard records (none of them can be checked against it)")
            raw = {}
        num_shards = shard_count(data["frames_total"], data["shard_size"])
        for name, rec in raw.items():
            try:
                record = parse_record(name, rec)
                _check_in_job(record, num_shards, data["shard_size"], data["frames_total"])
                shards[name] = record
            except ValueError as err:
                problems.append(str(err))
        resolved = data.get("resolved_job")
        if resolved is not None and not isinstance(resolved, dict):
            raise ValueError(f"{path}: field 'resolved_job' is {resolved!r}, expected an object")
        man = cls(job=data["job"], frames_total=data["frames_total"], shard_size=data["shard_size"],
                  shards=shards, commands=list(commands), resolved_job=resolved)
        if data.get("job_id") != man.job_id:
            raise ValueError(f"{path}: field 'job_id' {data.get('job_id')!r} does not match its 'job' (edited by hand?)")
        return man, problems
