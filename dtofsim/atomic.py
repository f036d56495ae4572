"""Write files so that a killed process never leaves a half-written one under the real name.

Everything dtofsim writes outside the shard writer (manifests, checkpoints, run records, reports,
previews, predicted depth) goes through `atomic_output` / `atomic_write_text`: a temporary file in
the same folder, fsynced, then `os.replace`d over the target (atomic on POSIX), the folder fsynced.
Append-only logs (`metrics.jsonl`) go through `append_line`, which never leaves half a line.

A failure to write names the target, never the temporary file: a full disk is
`dtofsim.diskspace.DiskFullError` (as the shard writer reports it), any other refusal of the file
system (read-only, no permission, a file where a folder should be) is `WriteError`.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from .diskspace import DiskFullError, device_of, free_bytes, is_enospc

__all__ = ["WriteError", "append_line", "atomic_output", "atomic_write_text", "current_umask", "fsync_dir",
           "write_error"]


class WriteError(OSError):
    """`path` cannot be written: the file system refused (read-only, permission, not a folder)."""

    def __init__(self, errno_: int | None, strerror: str, path: str | Path) -> None:
        super().__init__(errno_, strerror, str(path))

    def __str__(self) -> str:
        return f"cannot write {self.filename} ({self.strerror})"

    def __reduce__(self) -> tuple:  # survives the trip back from a worker process
        return (type(self), (self.errno, self.strerror, self.filename))


def write_error(err: OSError, path: str | Path, needed: int | None = None) -> OSError:
    """The error to raise for `err` while writing `path`: DiskFullError for a full disk,
    WriteError naming `path` for any other refusal, `err` itself when it already is one of them."""
    if isinstance(err, DiskFullError | WriteError):
        return err
    if is_enospc(err):
        return DiskFullError(device_of(path), str(path), needed, free_bytes(path))
    return WriteError(err.errno, err.strerror or str(err), path)


def current_umask() -> int:
    """The process umask, read without changing it where Linux reports it (/proc), else by the
    set-and-restore idiom."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def fsync_dir(path: Path) -> None:
    """Make a rename in `path` durable (no-op where directories cannot be opened)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextmanager
def atomic_output(path: str | Path, suffix: str | None = None, *, size: int | None = None) -> Iterator[Path]:
    """Yield a temporary path beside `path`; on success it replaces `path`, on error it is removed.

    `suffix` (default: the target's) keeps writers that pick a format by extension working;
    `size`, when the writer knows it, goes into a full disk's message.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix if suffix is None else suffix,
                                    dir=path.parent)
    except OSError as err:
        raise write_error(err, path) from err
    tmp = Path(name)
    try:
        # mkstemp makes the file 0600; the result gets the mode a plain open() would give it
        # (0666 minus the umask), so other users and tools on a shared machine can read it.
        os.fchmod(fd, 0o666 & ~current_umask())
    finally:
        os.close(fd)
    try:
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as err:
        tmp.unlink(missing_ok=True)
        if isinstance(err, OSError | RuntimeError) and is_enospc(err):  # h5py and savefig say it in the text
            raise write_error(OSError(28, str(err)), path, size) from err
        if isinstance(err, OSError) and err.errno is not None and _names(err, tmp, path):
            raise write_error(err, path, size) from err
        raise
    fsync_dir(path.parent)


def _names(err: OSError, *paths: Path) -> bool:
    """Whether `err` is about one of `paths` (not some other file the writer read)."""
    return err.filename is None or str(err.filename) in {str(p) for p in paths}


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write `text` (UTF-8) to `path` atomically."""
    data = text.encode("utf-8")
    with atomic_output(path, suffix=".tmp", size=len(data)) as tmp:
        tmp.write_bytes(data)


def append_line(path: str | Path, line: str) -> None:
    """Append `line` + newline to the log at `path`; on any failure the file is cut back to its
    old length, so a full disk never leaves half a record (then DiskFullError / WriteError)."""
    path = Path(path)
    data = (line.rstrip("\n") + "\n").encode("utf-8")
    try:
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
    except OSError as err:
        raise write_error(err, path, len(data)) from err
    try:
        size = os.fstat(fd).st_size
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view):]
        except OSError as err:
            os.ftruncate(fd, size)
            raise write_error(err, path, len(data)) from err
    finally:
        os.close(fd)
