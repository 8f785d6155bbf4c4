"""benchmarks/soak_service.py for three seconds with one large frame: the four summary lines, finite."""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.zenoh


def test_help_names_what_it_measures(bench):
    out = bench("soak_service", "--help").out
    assert "Soak sonar-proposald" in out
    for flag in ("--seconds", "--rate", "--warmup", "--large", "--large-size"):
        assert flag in out


def test_summary(bench):
    r = bench("soak_service", "--seconds", "3", "--warmup", "1", "--large", "1", "--large-size", "512x512")
    assert r.out.startswith("3 s of 192x192 frames at 10 Hz, 1 float32 512x512 frames")
    small, large, frames_in, processed, dropped, rejected, rc, crashes = r.figures(
        r"^sent {N} small \+ {N} large; Status: in {N}, processed {N}, dropped {N}, rejected {N}; "
        r"daemon exit status {N}, crashes {N}$"
    )
    assert large == 1 and small >= 20 and frames_in == small + large and rejected == 0
    assert processed >= 2 and processed + dropped <= frames_in and rc == 0 and crashes == 0
    warm, before, growth, _ = r.figures(
        r"^VmRSS after warm-up {N} MiB, before the first large frame {N} MiB: growth \+?{N} MiB over {N} s$"
    )
    assert warm > 0 and before > 0 and abs(before - warm - growth) < 0.15
    hwm, hwm_small, end = r.figures(
        r"^largest VmHWM {N} MiB \(before the large frames {N}\); VmRSS at the end {N} MiB$"
    )
    assert hwm >= hwm_small > 0 and end > 0
    answered, sent, p50, top, wait, after = r.figures(
        r"^small frames answered {N}/{N}: latency p50 {N} ms, max {N} ms; longest wait behind each large "
        r"frame {N} ms; large frames answered after {N} ms$"
    )
    assert 1 <= answered <= sent == small and 0 < p50 <= top and wait > 0 and after > 0
