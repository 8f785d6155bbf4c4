"""Log formatters, log_event and the rate limiter of the service (runtime/service/logs.py)."""

from __future__ import annotations

import json
import logging
import threading

import pytest
from sonar_proposals.runtime.service.logs import JsonFormatter, KindLimiter, TextFormatter, log_event


class _Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_kind_limiter_lets_a_burst_per_kind_per_window_and_counts_the_rest():
    clock = _Clock()
    lim = KindLimiter(3, 10.0, clock)
    assert [lim.allow("a") for _ in range(5)] == [True, True, True, False, False]
    assert [lim.allow("b") for _ in range(4)] == [True, True, True, False]  # kinds are independent
    assert lim.take_held() == {"a": 2, "b": 1} and lim.take_held() == {}
    clock.t = 109.9  # same window: still limited, though the held counts were taken
    assert lim.allow("a") is False and lim.take_held() == {"a": 1}
    clock.t = 110.0  # a new window for "a"
    assert [lim.allow("a") for _ in range(4)] == [True, True, True, False]
    assert KindLimiter(0, 1.0).allow("x") is False
    with pytest.raises(ValueError):
        KindLimiter(-1, 1.0)
    with pytest.raises(ValueError):
        KindLimiter(1, 0.0)


def test_kind_limiter_counts_every_call_across_threads():
    lim = KindLimiter(10, 3600.0)
    passed: list[bool] = []
    threads = [
        threading.Thread(target=lambda: passed.extend(lim.allow("k") for _ in range(100))) for _ in range(4)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert passed.count(True) == 10 and lim.take_held() == {"k": 390}


def _record(event: str, message: str, **fields) -> logging.LogRecord:
    logger = logging.getLogger("svc-test-logs")
    records: list[logging.LogRecord] = []
    handler = logging.Handler()
    handler.emit = records.append  # type: ignore[method-assign]
    logger.addHandler(handler)
    logger.setLevel(logging.DEBUG)
    try:
        log_event(logger, logging.WARNING, event, message, **fields)
    finally:
        logger.removeHandler(handler)
    return records[0]


def test_json_and_text_lines():
    rec = _record(
        "rejected", "bad frame x: NaN", sonar="fls1", seq=3, error="bad frame x: NaN", ms=float("nan")
    )
    rec.created, rec.msecs = 0.0, 7.0
    line = json.loads(JsonFormatter().format(rec))
    assert line == {
        "time": "1970-01-01T00:00:00.007Z",
        "level": "WARNING",
        "logger": "svc-test-logs",
        "event": "rejected",
        "message": "bad frame x: NaN",
        "sonar": "fls1",
        "seq": 3,
        "error": "bad frame x: NaN",
        "ms": None,  # strict JSON: NaN becomes null
    }
    # text: the error field repeats the message, so it is left out
    assert (
        TextFormatter().format(rec)
        == "1970-01-01T00:00:00.007Z WARNING rejected bad frame x: NaN sonar=fls1 seq=3 ms=nan"
    )
    assert "n" not in json.loads(JsonFormatter().format(_record("e", "m", n=None)))  # None fields are dropped


def test_text_lines_escape_control_characters():
    """A peer's key with a newline or ESC cannot start a forged line nor move the cursor."""
    key = "sonar/a\n2026-01-01T00:00:00.000Z INFO start forged\x1b[2J/frame"
    rec = _record("rejected", f"malformed frame on {key}: junk", key=key)
    line = TextFormatter().format(rec)
    assert "\n" not in line and "\x1b" not in line
    assert "sonar/a\\x0a2026-01-01T00:00:00.000Z INFO start forged\\x1b[2J/frame" in line
