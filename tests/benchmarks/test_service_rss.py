"""benchmarks/service_rss.py for twenty frames: VmRSS at start, every ten frames and at the end."""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.zenoh


def test_help_names_what_it_measures(bench):
    out = bench("service_rss", "--help").out
    assert "Resident memory of sonar-proposald" in out
    for flag in ("--frames", "--rate", "--size", "--every"):
        assert flag in out


def test_rss_rows(bench):
    r = bench("service_rss", "--frames", "20", "--rate", "20", "--every", "10")
    assert r.out.startswith("20 frames 192x192 uint8 at 20 Hz")
    (start,) = r.figures(r"^start \(model loaded, session open\): VmRSS +{N} MiB$")
    assert start > 0
    for n in (10, 20):
        rss, processed, dropped, _ = r.figures(
            rf"^ +{n} frames sent: VmRSS +{{N}} MiB  \(processed {{N}}, dropped {{N}}, {{N}} s\)$"
        )
        assert rss > 0 and processed + dropped <= n
    end, growth, frames_in, processed, dropped, rejected, _ = r.figures(
        r"^end, idle: VmRSS +{N} MiB \(\+?{N} MiB\); frames in {N}, processed {N}, dropped {N}, rejected {N}; p50 {N} ms$"
    )
    assert end > 0 and frames_in == 20 and processed + dropped == 20 and rejected == 0
    assert abs(end - start - growth) < 0.15
