"""Write files so that a killed process never leaves a half-written one under the real name.

Everything dtofsim writes outside the shard writer (manifests, checkpoints, run records, reports,
previews, predicted depth) goes through `atomic_output` / `atomic_write_text`: a temporary file in
the same folder, fsynced, then `os.replace`d over the target (atomic on POSIX), the folder fsynced.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = ["atomic_output", "atomic_write_text", "current_umask", "fsync_dir"]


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
def atomic_output(path: str | Path, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside `path`; on success it replaces `path`, on error it is removed.

    `suffix` (default: the target's) keeps writers that pick a format by extension working.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix if suffix is None else suffix,
                                dir=path.parent)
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
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write `text` (UTF-8) to `path` atomically."""
    with atomic_output(path, suffix=".tmp") as tmp:
        tmp.write_text(text, encoding="utf-8")
