"""Where a shard directory lives: a local folder, or a prefix of an object store named by an
fsspec URL (`s3://bucket/prefix`, `gs://…`; `file://PATH` is the local folder PATH).

Every reader and writer of a shard directory (generate and `--resume`, the manifest, `shards
verify` / `info`, `ShardDataset`) goes through one `Store`, so the rules hold on both:

- Names: only `manifest.json`, the lock and plain `shard-NNNNN.h5` names are ever joined to the
  directory (`check_key`; the same rule as `manifest.check_shard_name`), and a URL with `..`, `.`,
  empty segments, glob characters, a query or control characters is refused.
- Shards are never written in place on a remote store: the task writes the shard into a local
  staging folder on its worker, verifies it, then uploads it with one request, which the store
  applies whole or not at all (S3: a single PUT, below 5 GiB, carrying the shard's SHA-256, which
  S3 checks against the bytes it received and keeps: `stat` returns it, so `--resume` checks a
  listed shard with one HEAD request instead of downloading it).
- The manifest is replaced with one PUT (atomic on S3: a reader sees the old or the new object);
  on S3 the PUT is conditional (`If-Match` the ETag this run last read or wrote, `If-None-Match: *`
  when it creates one), so a second run that wrote the manifest meanwhile makes this run stop
  with `StoreConflict` instead of losing its records.
- What keeps two runs apart is the lock object `PREFIX/.dtofsim.lock` (`RemoteLock`): created
  with a conditional write (S3 `If-None-Match: *`: of two runs racing, exactly one creates it),
  kept alive by a heartbeat, and taken over when it is stale (its run died: no heartbeat for
  `LOCK_TTL_S`, or a pid on this host that no longer runs) with a write conditional on the stale
  object's ETag, so of two runs taking over, one wins. Stores that fsspec gives no conditional
  write for fall back to check-then-write, which does not exclude two runs started at the same
  moment (said once on stderr).

fsspec and the store's own package (s3fs for `s3://`) are optional extras (`pip install
dtofsim[s3]`); they are imported only when a URL is used. Credentials and the endpoint come from
the environment as the store's client reads them (for S3: `AWS_ACCESS_KEY_ID`,
`AWS_SECRET_ACCESS_KEY`, `AWS_ENDPOINT_URL`, or `~/.aws`), or from fsspec's configuration.
"""

from __future__ import annotations

import base64
import contextlib
import datetime as _dt
import fnmatch
import hashlib
import json
import os
import re
import secrets
import socket
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from .lock import LOCK_NAME, DirectoryLocked, _pid_alive, directory_lock
from .manifest import MANIFEST_NAME, Manifest, ShardRecord, check_shard_name, file_sha256

__all__ = ["LOCK_TTL_S", "LocalStore", "RemoteStore", "Stat", "Store", "StoreConflict", "StoreError",
           "check_key", "is_url", "open_store", "staging_dir"]

_URL = re.compile(r"^([A-Za-z][A-Za-z0-9+.-]*)://(.*)$", re.DOTALL)
_BAD_URL_CHARS = re.compile(r"[\x00-\x1f\x7f*?\[\]#\\]")
FIXED_NAMES = (MANIFEST_NAME, LOCK_NAME)
LOCK_TTL_S = float(os.environ.get("DTOFSIM_LOCK_TTL_S", "600"))
"""A remote lock whose heartbeat is older than this belongs to a run that died (the live owner
rewrites it every TTL/6)."""
SINGLE_PUT_LIMIT = 5 * 2**30
"""S3 takes at most 5 GiB in one PUT; a larger shard goes up in parts without the whole-object SHA-256."""
EXTRAS = {"s3": "s3", "s3a": "s3", "gs": "gcs", "gcs": "gcs"}


class StoreError(ValueError):
    """An output location that cannot be used: a malformed URL, a missing extra, an unreachable store."""


class StoreConflict(StoreError):
    """Another run changed the shard directory's manifest or took its lock while this run held it."""


def is_url(location: Any) -> bool:
    """True for "PROTOCOL://…" strings (fsspec URLs; `file://` included)."""
    return isinstance(location, str) and _URL.match(location) is not None


def check_key(name: Any, where: str = "key") -> str:
    """`name` if the store may join it to a shard directory: `manifest.json`, the lock, or a plain
    shard name (manifest.check_shard_name); ValueError naming it otherwise (issue 19 §1 for keys)."""
    if name in FIXED_NAMES:
        return str(name)
    return check_shard_name(name, where)


@dataclass(frozen=True)
class Stat:
    """Size of a stored file and its SHA-256 where the store keeps one (S3's checked checksum)."""

    size: int
    sha256: str | None = None


def _hash_stream(f: IO[bytes], block: int = 1 << 22) -> str:
    h = hashlib.sha256()
    while chunk := f.read(block):
        h.update(chunk)
    return h.hexdigest()


def staging_dir() -> Path:
    """Where a worker writes shards before uploading them: `$DTOFSIM_STAGING_DIR`, else the
    system's temp folder."""
    return Path(os.environ.get("DTOFSIM_STAGING_DIR") or tempfile.gettempdir())


class Store:
    """A shard directory (see the module docstring); `LocalStore` or `RemoteStore`."""

    location: str
    remote: bool = False

    def where(self, name: str) -> str:
        """How messages name `name` in this directory."""
        return f"{self.location.rstrip('/')}/{name}"

    # what each kind implements
    def is_file(self, name: str) -> bool:
        raise NotImplementedError

    def names(self, pattern: str) -> list[str]:
        """Sorted names of the directory's files matching the glob `pattern` (no recursion)."""
        raise NotImplementedError

    def stat(self, name: str) -> Stat | None:
        raise NotImplementedError

    def open(self, name: str) -> IO[bytes]:
        raise NotImplementedError

    def read_bytes(self, name: str) -> bytes:
        with self.open(name) as f:
            return f.read()

    def delete(self, name: str) -> None:
        raise NotImplementedError

    def load_manifest(self, *, lenient: bool = False) -> Any:
        raise NotImplementedError

    def save_manifest(self, man: Manifest) -> None:
        raise NotImplementedError

    def lock(self, command: str = "") -> contextlib.AbstractContextManager[Any]:
        raise NotImplementedError

    @contextlib.contextmanager
    def local_file(self, name: str) -> Iterator[Path]:
        """A local path holding the bytes of `name` for the block (the file itself, or a copy)."""
        raise NotImplementedError
        yield Path()  # pragma: no cover

    # shared
    def sha256(self, name: str) -> str:
        st = self.stat(name)
        if st is not None and st.sha256 is not None:
            return st.sha256
        with self.open(name) as f:
            return _hash_stream(f)

    def holds(self, rec: ShardRecord) -> bool:
        """True when the stored `rec.name` has the record's size and SHA-256 (what `--resume` keeps)."""
        st = self.stat(rec.name)
        if st is None or st.size != rec.bytes:
            return False
        return (st.sha256 if st.sha256 is not None else self.sha256(rec.name)) == rec.sha256

    def __reduce__(self) -> tuple[Any, ...]:  # DataLoader workers and Ray tasks reopen by location
        return (open_store, (self.location,))


class LocalStore(Store):
    """A folder on a file system this process sees (the behaviour dtofsim always had)."""

    remote = False

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.location = str(root)

    def where(self, name: str) -> str:
        return str(self.root / name)

    def path(self, name: str) -> Path:
        return self.root / name

    def is_file(self, name: str) -> bool:
        return (self.root / name).is_file()

    def names(self, pattern: str) -> list[str]:
        return sorted(p.name for p in self.root.glob(pattern))

    def stat(self, name: str) -> Stat | None:
        try:
            return Stat(os.stat(self.root / name).st_size)
        except FileNotFoundError:
            return None

    def sha256(self, name: str) -> str:
        return file_sha256(self.root / name)

    def open(self, name: str) -> IO[bytes]:
        return open(self.root / name, "rb")

    def delete(self, name: str) -> None:
        (self.root / name).unlink(missing_ok=True)

    def load_manifest(self, *, lenient: bool = False) -> Any:
        return Manifest.load_lenient(self.root) if lenient else Manifest.load(self.root)

    def save_manifest(self, man: Manifest) -> None:
        man.save(self.root)

    def lock(self, command: str = "") -> contextlib.AbstractContextManager[Any]:
        return directory_lock(self.root, command)

    @contextlib.contextmanager
    def local_file(self, name: str) -> Iterator[Path]:
        yield self.root / name

    def __reduce__(self) -> tuple[Any, ...]:
        return (LocalStore, (self.location,))


def _check_url(url: str) -> tuple[str, str]:
    """(protocol, path below it) of an output URL, or StoreError naming what is wrong."""
    m = _URL.match(url)
    assert m is not None
    proto, rest = m.group(1).lower(), m.group(2)
    bad = _BAD_URL_CHARS.search(url)
    if bad is not None:
        raise StoreError(f"{url[:200]!r}: character {bad.group()!r} is not allowed in a shard directory URL")
    segments = rest.rstrip("/").split("/")
    if proto != "file" and (not segments or segments[0] == ""):
        raise StoreError(f"{url[:200]!r}: no bucket (expected {proto}://BUCKET/PREFIX)")
    for seg in segments[1:] if proto != "file" else segments:
        if seg in ("..", "."):
            raise StoreError(f"{url[:200]!r}: '{seg}' segments are not allowed in a shard directory URL")
    if proto != "file" and "" in segments[1:]:
        raise StoreError(f"{url[:200]!r}: empty segment ('//') in the prefix")
    return proto, rest


def open_store(location: str | Path | Store) -> Store:
    """The `Store` of a shard directory: a path (or `file://` URL) is a `LocalStore`, any other
    fsspec URL a `RemoteStore`. StoreError for a malformed URL or a store whose package is missing."""
    if isinstance(location, Store):
        return location
    if not is_url(location):
        return LocalStore(location)
    url = str(location)
    proto, rest = _check_url(url)
    if proto == "file":
        return LocalStore(Path(rest or "/"))
    try:
        import fsspec
    except ImportError as err:
        raise StoreError(f"{url}: writing to an object store needs fsspec and the store's package: "
                         f"pip install 'dtofsim[{EXTRAS.get(proto, 's3')}]'") from err
    try:
        fs, path = fsspec.core.url_to_fs(url.rstrip("/"))
    except ImportError as err:
        raise StoreError(f"{url}: {err} (pip install 'dtofsim[{EXTRAS.get(proto, 's3')}]')") from err
    except ValueError as err:
        raise StoreError(f"{url}: {err}") from err
    if type(fs).__name__ == "S3FileSystem":
        return S3Store(fs, path, url)
    return RemoteStore(fs, path, url)


_ONCE: set[str] = set()


def _say_once(key: str, message: str) -> None:
    if key not in _ONCE:
        _ONCE.add(key)
        print(f"dtofsim: {message}", file=sys.stderr)


class RemoteStore(Store):
    """A prefix of an fsspec file system (not the local one). The S3 specifics are in `S3Store`."""

    remote = True
    conditional = False
    """Whether writes can be made conditional (atomic create, compare-and-swap); see `S3Store`."""

    def __init__(self, fs: Any, root: str, url: str) -> None:
        self.fs, self.root, self.location = fs, root.rstrip("/"), url.rstrip("/")

    def key(self, name: str) -> str:
        return f"{self.root}/{check_key(name, f'{self.location}: name')}"

    def is_file(self, name: str) -> bool:
        return self.stat(name) is not None

    def names(self, pattern: str) -> list[str]:
        self.fs.invalidate_cache(self.root)
        try:
            entries = self.fs.ls(self.root, detail=True)
        except FileNotFoundError:
            return []
        names = (str(e["name"]).rstrip("/").rsplit("/", 1)[-1] for e in entries if e.get("type") == "file")
        return sorted(n for n in names if fnmatch.fnmatchcase(n, pattern))

    def stat(self, name: str) -> Stat | None:
        key = self.key(name)
        self.fs.invalidate_cache(key)
        try:
            info = self.fs.info(key)
        except FileNotFoundError:
            return None
        if info.get("type") != "file":
            return None
        return Stat(int(info["size"]))

    def open(self, name: str, block_size: int = 1 << 21) -> IO[bytes]:
        """A read-only file object (ranged reads, `block_size` bytes read ahead)."""
        return self.fs.open(self.key(name), "rb", block_size=block_size, cache_type="readahead")

    def read_bytes(self, name: str) -> bytes:
        return bytes(self.fs.cat_file(self.key(name)))

    def delete(self, name: str) -> None:
        with contextlib.suppress(FileNotFoundError):
            self.fs.rm_file(self.key(name))

    def check_reachable(self) -> None:
        """StoreError naming the URL when the store cannot be listed (no bucket, no credentials, no network)."""
        try:
            self.names("*")
            bucket = self.root.split("/", 1)[0]
            if not self.fs.exists(bucket):
                raise FileNotFoundError(bucket)
        except FileNotFoundError as err:
            raise StoreError(f"{self.location}: the bucket {self.root.split('/', 1)[0]!r} does not exist "
                             "(create it first)") from err
        except (OSError, PermissionError, ValueError) as err:
            raise StoreError(f"{self.location}: cannot reach the store ({type(err).__name__}: {err})") from err

    # manifest ------------------------------------------------------------------------------
    def _read_versioned(self, name: str) -> tuple[bytes, str | None]:
        return self.read_bytes(name), None

    def load_manifest(self, *, lenient: bool = False) -> Any:
        where = self.where(MANIFEST_NAME)
        try:
            raw, self._manifest_tag = self._read_versioned(MANIFEST_NAME)
        except FileNotFoundError:
            raise FileNotFoundError(f"{where}: no manifest (is this a dtofsim shard directory?)") from None
        man, problems = Manifest.parse_lenient(raw, where)
        if lenient:
            return man, problems
        if problems:
            raise ValueError(f"{where}: {problems[0]}")
        return man

    def save_manifest(self, man: Manifest) -> None:
        lock = _REMOTE_HELD.get(self.location)
        if lock is not None and lock.lost is not None:
            raise StoreConflict(f"{self.where(LOCK_NAME)}: {lock.lost}; this run stops without writing the "
                                "manifest (its uploaded shards are redone by `--resume`)")
        self._put_manifest(man.to_json().encode("utf-8"))

    def _put_manifest(self, data: bytes) -> None:
        if not self.conditional:
            _say_once(f"cas {self.location}", f"{self.location}: this store has no conditional writes through "
                      "fsspec; only the lock object keeps two runs apart")
        self.fs.pipe_file(self.key(MANIFEST_NAME), data)

    # shards -------------------------------------------------------------------------------
    def upload(self, local: Path, name: str, sha256: str) -> None:
        """Put the finished local file `local` as `name` (one request the store applies whole)."""
        self.fs.put_file(str(local), self.key(name))

    @contextlib.contextmanager
    def local_file(self, name: str) -> Iterator[Path]:
        """Download `name` into a temp folder for the block (one GET), then remove the copy."""
        with tempfile.TemporaryDirectory(prefix="dtofsim-fetch-", dir=staging_dir()) as tmp:
            dest = Path(tmp) / check_key(name)
            self.fs.get_file(self.key(name), str(dest))
            yield dest

    def cached_copy(self, name: str, sha256: str, cache_dir: Path) -> Path:
        """`cache_dir/SHA256.h5`, downloaded once and checked against `sha256` (the manifest's) before
        it is renamed into place, so a file present there is complete and the one listed."""
        dest = Path(cache_dir) / f"{sha256}.h5"
        if dest.is_file():
            return dest
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp = dest.with_name(f".{dest.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp")
        try:
            self.fs.get_file(self.key(name), str(tmp))
            got = file_sha256(tmp)
            if got != sha256:
                raise ValueError(f"{self.where(name)}: downloaded sha256 {got[:12]}… is not the manifest's "
                                 f"{sha256[:12]}… (`dtofsim shards verify {self.location}` lists the damage)")
            os.replace(tmp, dest)
        finally:
            tmp.unlink(missing_ok=True)
        return dest

    # lock primitives (overridden where the store has conditional writes) -----------------
    def lock(self, command: str = "") -> contextlib.AbstractContextManager[Any]:
        return remote_lock(self, command)

    def create_if_absent(self, name: str, data: bytes) -> str | None:
        """Write `name` unless it exists; its version tag, or None when it existed."""
        key = self.key(name)
        _say_once(f"lock {self.location}", f"{self.location}: this store has no atomic create through fsspec; "
                  "two runs started at the same moment are not kept apart")
        self.fs.invalidate_cache(key)
        if self.fs.exists(key):
            return None
        self.fs.pipe_file(key, data)
        return secrets.token_hex(8)

    def replace_if(self, name: str, data: bytes, tag: str) -> str | None:
        """Overwrite `name` if it is still the version `tag`; the new tag, or None when it changed."""
        self.fs.pipe_file(self.key(name), data)
        return secrets.token_hex(8)

    def delete_if(self, name: str, tag: str) -> None:
        self.delete(name)

    def read_tagged(self, name: str) -> tuple[bytes, str, float] | None:
        """(bytes, version tag, age in seconds on the store's clock) of `name`, or None if absent."""
        key = self.key(name)
        self.fs.invalidate_cache(key)
        try:
            info = self.fs.info(key)
            data = bytes(self.fs.cat_file(key))
        except FileNotFoundError:
            return None
        modified = info.get("LastModified") or info.get("mtime") or info.get("created")
        age = 0.0
        if isinstance(modified, _dt.datetime):
            age = (_dt.datetime.now(_dt.UTC) - modified.astimezone(_dt.UTC)).total_seconds()
        elif isinstance(modified, (int, float)):
            age = time.time() - float(modified)
        return data, hashlib.sha256(data).hexdigest(), age


def _is_precondition(err: BaseException) -> bool:
    text = str(err)
    return (isinstance(err, FileExistsError) or "PreconditionFailed" in text or "pre-conditions" in text
            or "412" in text)


class S3Store(RemoteStore):
    """S3 (and S3-compatible servers): conditional writes and the SHA-256 S3 checks and keeps."""

    conditional = True

    def _bucket_key(self, name: str) -> tuple[str, str]:
        bucket, _, prefix = self.root.partition("/")
        key = self.key(name)[len(bucket) + 1:]
        return bucket, key

    def _call(self, method: str, **kwargs: Any) -> dict[str, Any]:
        return self.fs.call_s3(method, **kwargs)

    def _head(self, name: str) -> dict[str, Any] | None:
        bucket, key = self._bucket_key(name)
        try:
            return self._call("head_object", Bucket=bucket, Key=key, ChecksumMode="ENABLED")
        except FileNotFoundError:
            return None

    def stat(self, name: str) -> Stat | None:
        head = self._head(name)
        if head is None:
            return None
        digest = head.get("ChecksumSHA256")
        sha = None
        if isinstance(digest, str) and "-" not in digest:  # "…-N" is a multipart checksum of checksums
            with contextlib.suppress(ValueError):
                raw = base64.b64decode(digest, validate=True)
                sha = raw.hex() if len(raw) == 32 else None
        return Stat(int(head["ContentLength"]), sha)

    def upload(self, local: Path, name: str, sha256: str) -> None:
        size = local.stat().st_size
        if size >= SINGLE_PUT_LIMIT:
            super().upload(local, name, sha256)
            return
        bucket, key = self._bucket_key(name)
        data = local.read_bytes()
        self._call("put_object", Bucket=bucket, Key=key, Body=data, ChecksumAlgorithm="SHA256",
                   ChecksumSHA256=base64.b64encode(bytes.fromhex(sha256)).decode("ascii"))
        self.fs.invalidate_cache(self.key(name))

    def _read_versioned(self, name: str) -> tuple[bytes, str | None]:
        head = self._head(name)  # the tag first: a write in between makes our next write fail, never succeed
        if head is None:
            raise FileNotFoundError(self.where(name))
        return self.read_bytes(name), str(head["ETag"])

    def _put_manifest(self, data: bytes) -> None:
        bucket, key = self._bucket_key(MANIFEST_NAME)
        tag = getattr(self, "_manifest_tag", None)
        cond = {"IfMatch": tag} if tag else {"IfNoneMatch": "*"}
        try:
            out = self._call("put_object", Bucket=bucket, Key=key, Body=data, **cond)
        except Exception as err:
            if not _is_precondition(err):
                raise
            raise StoreConflict(f"{self.where(MANIFEST_NAME)}: changed by another run since this run read it; "
                                "this run stops (its uploaded shards are redone by `--resume`)") from err
        self._manifest_tag = str(out["ETag"])
        self.fs.invalidate_cache(self.key(MANIFEST_NAME))

    def create_if_absent(self, name: str, data: bytes) -> str | None:
        bucket, key = self._bucket_key(name)
        try:
            out = self._call("put_object", Bucket=bucket, Key=key, Body=data, IfNoneMatch="*")
        except Exception as err:
            if _is_precondition(err):
                return None
            raise
        return str(out["ETag"])

    def replace_if(self, name: str, data: bytes, tag: str) -> str | None:
        bucket, key = self._bucket_key(name)
        try:
            out = self._call("put_object", Bucket=bucket, Key=key, Body=data, IfMatch=tag)
        except Exception as err:
            if _is_precondition(err) or isinstance(err, FileNotFoundError):
                return None
            raise
        return str(out["ETag"])

    def delete_if(self, name: str, tag: str) -> None:
        bucket, key = self._bucket_key(name)
        try:
            self._call("delete_object", Bucket=bucket, Key=key, IfMatch=tag)
        except FileNotFoundError:
            pass
        except Exception as err:
            if _is_precondition(err):
                return  # someone else's lock now: leave it
            current = self.read_tagged(name)  # a store without conditional deletes: check, then delete
            if current is not None and current[1] == tag:
                self.delete(name)

    def read_tagged(self, name: str) -> tuple[bytes, str, float] | None:
        head = self._head(name)
        if head is None:
            return None
        data = self.read_bytes(name)
        date = head.get("ResponseMetadata", {}).get("HTTPHeaders", {}).get("date")
        now = _dt.datetime.now(_dt.UTC)
        if date:  # the store's own clock: no skew between this machine and the store
            with contextlib.suppress(ValueError, TypeError):
                from email.utils import parsedate_to_datetime

                now = parsedate_to_datetime(date)
        age = (now - head["LastModified"].astimezone(_dt.UTC)).total_seconds()
        return data, str(head["ETag"]), max(age, 0.0)


# ---------------------------------------------------------------------------------------------
# the lock of a remote shard directory
# ---------------------------------------------------------------------------------------------

_REMOTE_HELD: dict[str, RemoteLock] = {}


class RemoteLock:
    """`PREFIX/.dtofsim.lock` as a lease: created atomically, refreshed every `ttl_s / 6` by a
    heartbeat thread, released by a delete conditional on this run's version of it."""

    def __init__(self, store: RemoteStore, command: str, ttl_s: float = LOCK_TTL_S) -> None:
        self.store, self.command, self.ttl_s = store, command, float(ttl_s)
        self.token = secrets.token_hex(8)
        self.since = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        self.tag: str | None = None
        self.lost: str | None = None
        self.depth = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _body(self) -> bytes:
        return (json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "command": self.command,
                            "since": self.since, "token": self.token, "ttl_s": self.ttl_s}) + "\n").encode()

    def _describe(self, info: dict[str, Any], age: float) -> str:
        return (f"pid {info.get('pid', '?')} on {info.get('host', '?')} since {info.get('since', '?')}"
                + (f" ({info['command']})" if info.get("command") else "")
                + f", last heartbeat {age:.0f} s ago")

    def acquire(self) -> None:
        where = self.store.where(LOCK_NAME)
        for _ in range(5):
            tag = self.store.create_if_absent(LOCK_NAME, self._body())
            if tag is not None:
                self.tag = tag
                break
            current = self.store.read_tagged(LOCK_NAME)
            if current is None:
                continue  # released meanwhile: try again
            raw, old_tag, age = current
            try:
                info = json.loads(raw.decode("utf-8"))
                info = info if isinstance(info, dict) else {}
            except (ValueError, UnicodeDecodeError):
                info = {}
            ttl = float(info.get("ttl_s", self.ttl_s)) if isinstance(info.get("ttl_s"), (int, float)) else self.ttl_s
            dead_here = info.get("host") == socket.gethostname() and not _pid_alive(info.get("pid"))
            if not dead_here and age <= ttl:
                raise DirectoryLocked(f"{self.store.location}: another run is writing this directory: "
                                      f"{self._describe(info, age)}; wait for it to finish (a run that died "
                                      f"is taken over {ttl:.0f} s after its last heartbeat), or delete {where} "
                                      "if that run is gone")
            tag = self.store.replace_if(LOCK_NAME, self._body(), old_tag)
            if tag is None:
                raise DirectoryLocked(f"{self.store.location}: another run took over the stale lock {where} "
                                      "at the same moment; wait for it to finish")
            why = "that process no longer runs" if dead_here else f"no heartbeat for {age:.0f} s"
            print(f"dtofsim: taking over the stale lock {where} of {self._describe(info, age)}: {why}",
                  file=sys.stderr)
            self.tag = tag
            break
        else:
            raise DirectoryLocked(f"{self.store.location}: could not take the lock {where}")
        self._thread = threading.Thread(target=self._beat, name="dtofsim-lock-heartbeat", daemon=True)
        self._thread.start()

    def _beat(self) -> None:
        while not self._stop.wait(self.ttl_s / 6):
            try:
                tag = self.store.replace_if(LOCK_NAME, self._body(), self.tag or "")
            except Exception as err:  # a network hiccup: the next beat tries again
                print(f"dtofsim: could not refresh the lock {self.store.where(LOCK_NAME)} ({err})", file=sys.stderr)
                continue
            if tag is None:
                self.lost = "the lock was taken over by another run (this run's heartbeat stopped for too long)"
                return
            self.tag = tag

    def release(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=30)
        if self.tag is not None and self.lost is None:
            self.store.delete_if(LOCK_NAME, self.tag)


@contextlib.contextmanager
def remote_lock(store: RemoteStore, command: str = "", ttl_s: float | None = None) -> Iterator[RemoteLock]:
    """Hold the remote directory's lock for the block (re-entrant within a process, as the local one)."""
    held = _REMOTE_HELD.get(store.location)
    if held is not None:
        held.depth += 1
        try:
            yield held
        finally:
            held.depth -= 1
        return
    lock = RemoteLock(store, command, LOCK_TTL_S if ttl_s is None else ttl_s)
    lock.acquire()
    _REMOTE_HELD[store.location] = lock
    try:
        yield lock
    finally:
        _REMOTE_HELD.pop(store.location, None)
        lock.release()

