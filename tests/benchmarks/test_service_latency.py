"""benchmarks/service_latency.py for a few frames and a one-second flood, peer to peer and through a
router: the daemon answers, and every figure it promises is printed and finite."""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.zenoh

LATENCY = r"^  end-to-end latency  p50 +{N} ms  p90 +{N} ms  p99 +{N} ms  max +{N} ms$"


def test_help_names_what_it_measures(bench):
    out = bench("service_latency", "--help").out
    assert "End-to-end latency and throughput of sonar-proposald" in out
    for flag in (
        "--frames",
        "--rate",
        "--size",
        "--threads",
        "--flood-seconds",
        "--flood-rate",
        "--via-router",
    ):
        assert flag in out


def check_paced(r, frames: int, rate: str) -> None:
    answered, dropped = r.figures(rf"^{frames} frames at {rate} Hz: answered {{N}}, dropped {{N}}$")
    assert answered >= 1 and answered + dropped <= frames
    p50, p90, p99, top = r.figures(LATENCY)
    assert 0 < p50 <= p90 <= p99 <= top


def test_peer_to_peer_with_flood(bench):
    r = bench("service_latency", "--frames", "5", "--rate", "10", "--flood-seconds", "1", "--size", "192x192")
    assert r.out.startswith("frames 192x192 uint8, daemon --threads 1, peer to peer")
    check_paced(r, 5, "10")
    r.figures(r"^  service latency \(Status, receipt -> publication\)  p50 {N}  p99 {N} ms$")
    sent, processed, dropped = r.figures(r"^flood 1 s: {N} frames in, {N} processed, {N} dropped$")
    assert processed >= 1 and processed + dropped <= sent
    (fps,) = r.figures(r"^  throughput \(1 worker\(s\), one engine each\): {N} frames/s$")
    assert fps == processed  # over one second
    r.figures(r"^5 frames at {N} Hz \(90 % of it\): dropped {N}$")
    assert len([line for line in r.out.splitlines() if line.startswith("  end-to-end latency")]) == 2


def test_via_router(bench):
    r = bench(
        "service_latency",
        "--via-router",
        "--frames",
        "3",
        "--rate",
        "10",
        "--flood-seconds",
        "0",
        "--size",
        "192x192",
    )
    assert r.out.startswith("frames 192x192 uint8, daemon --threads 1, via a router")
    check_paced(r, 3, "10")
    assert "flood" not in r.out
