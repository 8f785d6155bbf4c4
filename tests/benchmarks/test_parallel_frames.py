"""benchmarks/parallel_frames.py on four frames, one run per case: its four cases, finite frames/s."""

from __future__ import annotations

import pytest

CASES = (
    "one engine",
    "two engines, two threads",
    r"EnginePool, 2 workers \(--threads 2\)",
    "two engines, two processes",
)


def test_help_names_what_it_measures(bench):
    out = bench("parallel_frames", "--help").out
    assert "Frames per second of one engine against two engines" in out
    for flag in ("--model", "--frames", "--repeats", "--synthetic", "--data"):
        assert flag in out


def check_cases(r):
    for case in CASES:
        fps, ratio = r.figures(rf"^  {case}: {{N}} frames/s \({{N}}x\)$")
        assert fps > 0 and ratio > 0
    assert r.figures(rf"^  {CASES[0]}: {{N}} frames/s \({{N}}x\)$")[1] == 1.0


def test_synthetic_frames(bench):
    r = bench("parallel_frames", "--synthetic", "--frames", "4", "--repeats", "1")
    assert r.out.startswith("fast: 4 synthetic frames 320x480, one onnxruntime thread per engine, best of 1")
    check_cases(r)


@pytest.mark.data
def test_real_frames(bench, data_root):
    r = bench("parallel_frames", "--data", str(data_root), "--frames", "4", "--repeats", "1")
    assert r.out.startswith("fast: 4 val frames 320x480")
    check_cases(r)
