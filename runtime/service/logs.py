"""Log lines of ``sonar-proposald``: JSON or text formatters on stderr, ``log_event``, a rate limiter."""

from __future__ import annotations

import json
import logging
import math
import sys
import threading
import time
from collections.abc import Callable
from typing import Any


def _stamp(record: logging.LogRecord) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created)) + f".{int(record.msecs):03d}Z"


class JsonFormatter(logging.Formatter):
    """One JSON object per line: time, level, logger, event, message, and the record's fields."""

    def format(self, record: logging.LogRecord) -> str:
        out: dict[str, Any] = {
            "time": _stamp(record),
            "level": record.levelname,
            "logger": record.name,
            "event": getattr(record, "event", None) or "log",
            "message": record.getMessage(),
        }
        for k, v in (getattr(record, "fields", None) or {}).items():
            out[k] = None if isinstance(v, float) and not math.isfinite(v) else v  # strict JSON: no NaN
        if record.exc_info:
            out["traceback"] = self.formatException(record.exc_info)
        return json.dumps(out, default=str)


_CONTROL = {c: f"\\x{c:02x}" for c in (*range(0x20), 0x7F)}  # escaped in text lines


def one_line(text: str) -> str:
    """``text`` with control characters (newline, ESC, ...) escaped: a peer's key or id never starts a
    forged log line or moves the terminal's cursor."""
    return text.translate(_CONTROL)


class TextFormatter(logging.Formatter):
    """``2026-01-01T12:00:00.123Z INFO event message k=v ...`` (tracebacks follow on their own lines).
    Control characters in the message and the fields are escaped (:func:`one_line`)."""

    def format(self, record: logging.LogRecord) -> str:
        message = one_line(record.getMessage())
        parts: list[Any] = [_stamp(record), record.levelname, getattr(record, "event", None) or record.name]
        parts.append(message)
        extra = getattr(record, "fields", None) or {}
        parts += [
            f"{k}={one_line(str(v))}"
            for k, v in extra.items()
            if v is not None and not (k == "error" and one_line(str(v)) in message)
        ]
        line = " ".join(str(p) for p in parts)
        if record.exc_info:
            line += "\n" + self.formatException(record.exc_info)
        return line


def setup_logging(log_format: str = "text", level: str = "INFO") -> None:
    """Route the root logger to stderr with the chosen formatter (replacing earlier handlers)."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(JsonFormatter() if log_format == "json" else TextFormatter())
    root = logging.getLogger()
    for h in list(root.handlers):
        root.removeHandler(h)
    root.addHandler(handler)
    root.setLevel(getattr(logging, level.upper(), logging.INFO))


def log_event(
    logger: logging.Logger,
    level: int,
    event: str,
    message: str,
    exc_info: bool | BaseException = False,
    **fields: Any,
) -> None:
    """Log one event line; ``fields`` (sonar, seq, key, n, ms, error, ...) become JSON fields / ``k=v``.
    ``exc_info``: True (the exception being handled) or an exception, whose traceback is logged too."""
    if logger.isEnabledFor(level):
        kept = {k: v for k, v in fields.items() if v is not None}
        logger.log(level, message, exc_info=exc_info, extra={"event": event, "fields": kept})


class KindLimiter:
    """Rate limit for repeated warnings, per kind (thread-safe).

    Each kind (``"rejected"``, ``"dropped"``, ...) may log ``burst`` lines per ``window_s`` seconds;
    further events of that kind are counted, not logged. :meth:`take_held` (called once per status
    period) returns and clears those counts so the caller logs one summary line per kind, without
    opening a new window: a flood costs ``burst`` lines per window plus one summary per period.
    """

    def __init__(self, burst: int, window_s: float, clock: Callable[[], float] = time.monotonic) -> None:
        if burst < 0:
            raise ValueError(f"burst must be >= 0, got {burst}")
        if not window_s > 0:
            raise ValueError(f"window_s must be > 0, got {window_s}")
        self.burst, self.window_s, self._clock = burst, window_s, clock
        self._lock = threading.Lock()
        self._windows: dict[str, tuple[float, int]] = {}  # kind -> (window start, lines passed in it)
        self._held: dict[str, int] = {}

    def allow(self, kind: str) -> bool:
        """True while ``kind`` has logged fewer than ``burst`` lines in its current window, else False."""
        now = self._clock()
        with self._lock:
            start, passed = self._windows.get(kind, (now, 0))
            if now - start >= self.window_s:
                start, passed = now, 0
            if passed < self.burst:
                self._windows[kind] = (start, passed + 1)
                return True
            self._windows[kind] = (start, passed)
            self._held[kind] = self._held.get(kind, 0) + 1
            return False

    def take_held(self) -> dict[str, int]:
        """Kinds with events held back since the last call, and how many (the counts are cleared)."""
        with self._lock:
            held, self._held = self._held, {}
            return held
