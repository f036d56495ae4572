"""One process owns a shard directory at a time: `DIR/.dtofsim.lock`.

`generate` (and `--resume`), `detect` and adding a prior take the lock for their whole run. The
lock is an exclusive `flock` on the file, which the kernel drops when its process dies, so a lock
left by a killed run is never mistaken for a live one; the file's text records the owner (pid,
host, command, start time) for the refusal message. A lock file whose owner is gone is taken over
with a message on stderr. Where `flock` is not available (some network file systems), the pid
and host in the file decide: a pid on this host that no longer runs is stale; an owner on
another host is trusted to be alive.

Re-entrant within a process (a `detect` run holds the lock while `update_shard` asks for it),
unless asked not to be (`reentrant=False`: `dtofsim ablate` refuses a second run on its folder
even from the same process).
"""

from __future__ import annotations

import errno
import json
import os
import socket
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

__all__ = ["LOCK_NAME", "DirectoryLocked", "directory_lock", "lock_holder", "refuse_if_locked"]

LOCK_NAME = ".dtofsim.lock"

try:
    import fcntl

    _HAVE_FCNTL = True
except ImportError:  # pragma: no cover  (not POSIX)
    _HAVE_FCNTL = False

_HELD: dict[str, tuple[int, int]] = {}  # resolved directory -> (fd, depth), this process


class DirectoryLocked(ValueError):
    """Another live process writes this directory."""


def _owner_text(command: str) -> str:
    return json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "command": command,
                       "since": time.strftime("%Y-%m-%dT%H:%M:%S%z")}) + "\n"


def _describe(info: dict[str, Any]) -> str:
    return (f"pid {info.get('pid', '?')} on {info.get('host', '?')} since {info.get('since', '?')}"
            + (f" ({info['command']})" if info.get("command") else ""))


def _read_owner(fd: int) -> dict[str, Any]:
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        raw = os.read(fd, 65536).decode("utf-8", errors="replace")
        info = json.loads(raw) if raw.strip() else {}
        return info if isinstance(info, dict) else {}
    except (OSError, ValueError):
        return {"unreadable": True}


def _pid_alive(pid: Any) -> bool:
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _acquire_fd(path: Path) -> tuple[int, dict[str, Any]]:
    """Open and exclusively lock `path`; returns the fd and the previous owner's record."""
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            if _HAVE_FCNTL:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except OSError as err:
                    if err.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                        raise DirectoryLocked(f"{path.parent}: another process is writing this directory: "
                                              f"{_describe(_read_owner(fd))}; wait for it to finish, or "
                                              "choose another directory") from None
                    if err.errno not in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS):
                        raise
                    _check_by_pid(path, _read_owner(fd))  # no flock here: trust the pid
            else:  # pragma: no cover
                _check_by_pid(path, _read_owner(fd))
            # The file we locked must still be the one at `path` (a releasing owner unlinks it).
            try:
                same = os.stat(path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                return fd, _read_owner(fd)
        except BaseException:
            os.close(fd)
            raise
        os.close(fd)


def _check_by_pid(path: Path, info: dict[str, Any]) -> None:
    if not info or info.get("unreadable"):
        return
    if info.get("pid") == os.getpid() and info.get("host") == socket.gethostname():
        return
    if info.get("host") != socket.gethostname() or _pid_alive(info.get("pid")):
        raise DirectoryLocked(f"{path.parent}: another process is writing this directory: {_describe(info)}; "
                              f"wait for it to finish, or remove {path} if that process is gone")


@contextmanager
def directory_lock(directory: str | Path, command: str = "", *, reentrant: bool = True) -> Iterator[Path]:
    """Hold DIR/.dtofsim.lock for the block; DirectoryLocked when a live process holds it (or,
    with `reentrant=False`, when this process already does).

    The directory must exist. An OSError (e.g. a read-only directory) propagates for the caller
    to report.
    """
    d = Path(directory)
    key = os.path.realpath(d)
    path = d / LOCK_NAME
    held = _HELD.get(key)
    if held is not None and not reentrant:
        raise DirectoryLocked(f"{d}: this process is already writing this directory")
    if held is not None:
        _HELD[key] = (held[0], held[1] + 1)
        try:
            yield path
        finally:
            fd, depth = _HELD[key]
            _HELD[key] = (fd, depth - 1)
        return
    fd, previous = _acquire_fd(path)
    if previous and previous.get("pid") is not None:
        print(f"dtofsim: taking over the stale lock {path} of {_describe(previous)}: that process "
              "no longer runs", file=sys.stderr)
    try:
        os.ftruncate(fd, 0)
        os.lseek(fd, 0, os.SEEK_SET)
        os.write(fd, _owner_text(command).encode("utf-8"))
    except OSError as err:  # a full disk: leave no lock behind, and say which file could not be written
        from ..atomic import write_error

        path.unlink(missing_ok=True)
        os.close(fd)
        raise write_error(err, path) from err
    _HELD[key] = (fd, 1)
    try:
        yield path
    finally:
        _HELD.pop(key, None)
        try:
            path.unlink(missing_ok=True)  # while still locked: nobody can lock the old inode after
        finally:
            os.close(fd)


def lock_holder(directory: str | Path) -> str | None:
    """Who holds DIR's lock, as the refusal message describes the owner, or None when nobody alive
    does (or this process does). Takes nothing and writes nothing: for readers that must not run
    beside a writer (`dtofsim detect --no-write` on a folder `generate` is still filling)."""
    d = Path(directory)
    if _HELD.get(os.path.realpath(d)) is not None:
        return None
    path = d / LOCK_NAME
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return None  # no lock file: nobody writes here
    try:
        info = _read_owner(fd)
        if _HAVE_FCNTL:
            try:
                fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
            except OSError as err:
                if err.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    return _describe(info)
                if err.errno not in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS):
                    raise
            else:
                return None
        alive = info.get("host") != socket.gethostname() or _pid_alive(info.get("pid"))
        return _describe(info) if info and not info.get("unreadable") and alive else None
    finally:
        os.close(fd)


def refuse_if_locked(directory: str | Path) -> None:
    """DirectoryLocked naming the owner when a live process holds DIR's lock."""
    owner = lock_holder(directory)
    if owner is not None:
        raise DirectoryLocked(f"{directory}: another process is writing this directory: {owner}; wait for it "
                              "to finish, or choose another directory")
