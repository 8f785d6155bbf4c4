"""Log formatters, log_event and the burst limiter of the service (runtime/service/logs.py)."""

from __future__ import annotations

import json
import logging
import threading

import pytest
from sonar_proposals.runtime.service.logs import BurstLimiter, JsonFormatter, TextFormatter, log_event


def test_burst_limiter_lets_a_burst_through_per_period():
    lim = BurstLimiter(3)
    assert [lim.allow() for _ in range(5)] == [True, True, True, False, False]
    assert lim.reset() == 2 and lim.reset() == 0
    assert [lim.allow() for _ in range(4)] == [True, True, True, False]
    assert BurstLimiter(0).allow() is False
    with pytest.raises(ValueError):
        BurstLimiter(-1)


def test_burst_limiter_counts_every_call_across_threads():
    lim = BurstLimiter(10)
    passed: list[bool] = []
    threads = [
        threading.Thread(target=lambda: passed.extend(lim.allow() for _ in range(100))) for _ in range(4)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert passed.count(True) == 10 and lim.reset() == 390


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
