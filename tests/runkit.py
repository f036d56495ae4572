"""Kill a running `dtofsim generate` once it has done part of its work (resume tests)."""

from __future__ import annotations

import signal
import subprocess
import time
from collections.abc import Callable


def kill_when_listed(proc: subprocess.Popen, listed: Callable[[], int], at_least: int, timeout_s: float,
                     poll_s: float) -> None:
    """SIGKILL `proc` as soon as `listed()` (shards in its manifest; 0 while unreadable) reaches
    `at_least`, or after `timeout_s`; assert that it was the kill, not the run's end, that stopped it."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        if listed() >= at_least:
            break
        time.sleep(poll_s)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, f"run ended before it could be killed: {proc.stderr.read()[-2000:]!r}"
