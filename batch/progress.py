"""The progress bar on stderr: frames done of all, frames per second of this run, the time left.

On a terminal one line redrawn (at most 5 times a second); elsewhere (a log file, a batch job's
output) one line every :data:`LOG_INTERVAL_S` and a last one at the end.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

LOG_INTERVAL_S = 30.0
BAR = 24


def _duration(seconds: float) -> str:
    s = int(seconds + 0.5)
    h, rem = divmod(s, 3600)
    return f"{h}:{rem // 60:02d}:{rem % 60:02d}"


class Progress:
    def __init__(self, total: int, done: int = 0, stream: TextIO | None = None) -> None:
        self.total, self.done, self.start_done = total, done, done
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self.t0 = self._last = time.monotonic()

    def line(self) -> str:
        elapsed = max(time.monotonic() - self.t0, 1e-9)
        rate = (self.done - self.start_done) / elapsed
        frac = self.done / self.total if self.total else 1.0
        bar = "#" * int(frac * BAR + 1e-9)
        eta = _duration((self.total - self.done) / rate) if rate > 0 else "?"
        return f"[{bar:<{BAR}}] {self.done}/{self.total} frames {frac:6.1%}  {rate:.1f} frames/s  ETA {eta}"

    def add(self, frames: int) -> None:
        self.done += frames
        now = time.monotonic()
        if now - self._last >= (0.2 if self.tty else LOG_INTERVAL_S):
            self._last = now
            self._show()

    def _show(self) -> None:
        if self.tty:
            self.stream.write("\r" + self.line())
        else:
            self.stream.write(f"sonar-batch: {self.line()}\n")
        self.stream.flush()

    def close(self) -> None:
        self._show()
        if self.tty:
            self.stream.write("\n")
        self.stream.flush()
