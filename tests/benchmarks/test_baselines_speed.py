"""benchmarks/baselines_speed.py on one frame: one row per baseline asked for, finite figures."""

from __future__ import annotations

import pytest


def test_help_names_what_it_measures(bench):
    out = bench("baselines_speed", "--help").out
    assert "Seconds per frame of each proposal baseline" in out
    for flag in ("--frames", "--count", "--methods", "--synthetic", "--data"):
        assert flag in out


def test_synthetic_frame_a_row_per_baseline(bench):
    pytest.importorskip("cv2")
    r = bench(
        "baselines_speed", "--synthetic", "--frames", "1", "--count", "10", "--methods", "template,edgeboxes"
    )
    assert r.out.startswith("frames: 1 from synthetic, 320x480 px")
    for name in ("template", "edgeboxes"):
        mean, least, boxes, setup = r.figures(rf"^{name} +{{N}} +{{N}} +{{N}}  {{N}} s$")
        assert mean == least > 0 and boxes >= 1 and setup >= 0  # one frame: mean and least are its time
    assert "ss-fast" not in r.out


def test_unknown_method_one_line(bench):
    r = bench("baselines_speed", "--synthetic", "--methods", "template,nope", rc=2)
    assert r.err.strip() == "error: --methods: unknown nope (known: template, edgeboxes, ss-fast, ss-quality)"
    assert r.out == ""
