"""One progress display for long jobs (`generate`, `ablate`'s shard sets, `export`): a tqdm bar on a
terminal, plain lines every few seconds otherwise (CI logs); `DTOFSIM_PROGRESS_INTERVAL` sets
the interval in seconds."""

from __future__ import annotations

import os
import sys
import time
from typing import Any

__all__ = ["Progress"]


class Progress:
    """A tqdm bar on a terminal; plain lines every `interval_s` otherwise (CI logs)."""

    def __init__(self, total: int, initial: int = 0, *, enabled: bool = True, interval_s: float | None = None,
                 stream: Any = None, desc: str = "generate", unit: str = "frame") -> None:
        from tqdm import tqdm

        self.stream = stream or sys.stderr
        self.total, self.n = total, initial
        self.enabled = enabled
        self.tty = enabled and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.interval_s = float(os.environ.get("DTOFSIM_PROGRESS_INTERVAL", 5.0)) if interval_s is None else interval_s
        self._format = tqdm.format_meter
        self._start = self._last = time.monotonic()
        self._start_n = initial
        self.desc, self.unit = desc, unit
        self._bar = tqdm(total=total, initial=initial, unit=unit, file=self.stream, mininterval=0.5,
                         dynamic_ncols=True, desc=desc) if self.tty else None

    def update(self, n: int = 1) -> None:
        self.n += n
        if self._bar is not None:
            self._bar.update(n)
            return
        now = time.monotonic()
        if self.enabled and (now - self._last >= self.interval_s or self.n >= self.total):
            self._last = now
            self._line(now)

    def _line(self, now: float) -> None:
        elapsed = now - self._start
        rate = (self.n - self._start_n) / elapsed if elapsed > 0 else None
        text = self._format(self.n, self.total, elapsed, prefix=self.desc, unit=self.unit, rate=rate, ascii=True,
                            ncols=0)
        print(text, file=self.stream, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
        elif self.enabled and self.n < self.total:
            self._line(time.monotonic())
