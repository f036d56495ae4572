"""Free disk space and "disk full" as one clear error instead of an HDF5 traceback or a crash.

Writers that know how many bytes they are about to write call `ensure_free` first; any write
that still fails with ENOSPC (another process filled the disk meanwhile) is turned into the same
`DiskFullError` by `translate_enospc`. The message form is fixed (issue 14):
"no space left on DEVICE while writing FILE (N MB needed, M MB free)".
"""

from __future__ import annotations

import errno
import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = ["RESERVE_BYTES", "DiskFullError", "device_of", "ensure_free", "free_bytes", "is_enospc",
           "translate_enospc"]

RESERVE_BYTES = 256 << 10
"""Kept free after a shard is written, for the manifest rewrite that follows it (a few kB) and
file-system block rounding; counted in the "needed" of the message."""


def _mb(n: int) -> str:
    return f"{n / 1e6:.1f}" if n >= 10e6 else f"{n / 1e6:.2f}"


class DiskFullError(OSError):
    """Not enough space on the device of `path` for `needed` bytes (`free` were free)."""

    def __init__(self, device: str, path: str, needed: int | None, free: int | None) -> None:
        self.device, self.path, self.needed, self.free = device, str(path), needed, free
        need = "?" if needed is None else _mb(needed)
        have = "?" if free is None else _mb(free)
        super().__init__(errno.ENOSPC, f"no space left on {device} while writing {path} "
                                       f"({need} MB needed, {have} MB free)")

    def __str__(self) -> str:
        return str(self.strerror)

    def __reduce__(self) -> tuple:  # survives the trip back from a worker process
        return (type(self), (self.device, self.path, self.needed, self.free))


def _existing(path: Path) -> Path:
    p = Path(os.path.abspath(path))
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def free_bytes(path: str | Path) -> int:
    """Bytes free to this user on the file system that holds `path` (or its nearest parent)."""
    return int(shutil.disk_usage(_existing(Path(path))).free)


def device_of(path: str | Path) -> str:
    """The file system holding `path`, as "SOURCE (MOUNT POINT)" where /proc/self/mounts says."""
    p = _existing(Path(path))
    mount = p if p.is_dir() else p.parent
    while not os.path.ismount(mount) and mount != mount.parent:
        mount = mount.parent
    try:
        with open("/proc/self/mounts", encoding="utf-8", errors="replace") as f:
            for line in f:
                parts = line.split()
                if len(parts) >= 2 and parts[1] == str(mount):
                    return f"{parts[0]} ({mount})"
    except OSError:
        pass
    return str(mount)


def ensure_free(path: str | Path, needed: int, *, reserve: int = RESERVE_BYTES) -> None:
    """Raise DiskFullError unless `needed` + `reserve` bytes are free where `path` will be written."""
    free = free_bytes(path)
    if needed + reserve > free:
        raise DiskFullError(device_of(path), str(path), needed + reserve, free)


def is_enospc(err: BaseException) -> bool:
    """True for an OSError with ENOSPC, and for HDF5/h5py errors that only say so in the text."""
    if isinstance(err, OSError) and err.errno in (errno.ENOSPC, errno.EDQUOT):
        return True
    text = str(err)
    return "No space left on device" in text or "errno = 28" in text or "Disk quota exceeded" in text


@contextmanager
def translate_enospc(path: str | Path, needed: int | None = None) -> Iterator[None]:
    """Re-raise a disk-full failure inside the block as DiskFullError naming `path`."""
    try:
        yield
    except DiskFullError:
        raise
    except (OSError, RuntimeError) as err:
        if not is_enospc(err):
            raise
        raise DiskFullError(device_of(path), str(path), needed, free_bytes(path)) from err
