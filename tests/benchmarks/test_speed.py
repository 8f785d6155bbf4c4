"""benchmarks/speed.py on two frames, one pass: every case it promises is printed with finite figures."""

from __future__ import annotations

import os

import pytest

MULTI_CORE = len(os.sched_getaffinity(0)) > 1 if hasattr(os, "sched_getaffinity") else False


def test_help_names_what_it_measures(bench):
    out = bench("speed", "--help").out
    assert "Milliseconds per frame of the whole proposal pipeline" in out
    for flag in ("--model", "--frames", "--repeats", "--threads", "--synthetic", "--data", "--no-edgeboxes"):
        assert flag in out


def test_synthetic_frames_every_case(bench):
    pytest.importorskip("cv2")  # EdgeBoxes
    r = bench("speed", "--synthetic", "--frames", "2", "--repeats", "1", "--top-k-alt", "50", "--numpy-nms")
    assert r.out.startswith("2 frames 320x480 from synthetic")
    (gmac,) = r.figures(r"^fast: .*working frame 320x480, top_k=100 .* {N} GMAC per frame \(network\)")
    assert gmac > 0
    ms, fps, net, rest = r.figures(r"^  fp32: {N} ms/frame, {N} frames/s; network {N} ms, rest {N} ms")
    assert ms > 0 and fps > 0 and net > 0 and abs(net + rest - ms) < 0.2  # rest is the difference
    for case in ("fp32 top-50", "fp32 numpy-nms"):
        ms, fps = r.figures(rf"^  {case}: {{N}} ms/frame, {{N}} frames/s; {{N}}x EdgeBoxes")[:2]
        assert ms > 0 and fps > 0
    r.figures(r"^  top-50 takes {N}x the top-100 time")
    if MULTI_CORE:
        r.figures(r"^  fp32 2 threads: {N} ms/frame, {N} frames/s")
        r.figures(r"^  fp32 1 engine 2 intra-op threads: {N} ms/frame, {N} frames/s; network {N} ms")
        r.figures(r"2 threads \(2 engines\) {N}x the frames/s of 1")
    (eb,) = r.figures(r"^edgeboxes: {N} ms/frame")
    assert eb > 0


@pytest.mark.data
def test_real_frames(bench, data_root):
    r = bench(
        "speed",
        "--data",
        str(data_root),
        "--frames",
        "2",
        "--repeats",
        "1",
        "--threads",
        "0",
        "--no-edgeboxes",
    )
    assert r.out.startswith(f"2 frames 320x480 from {data_root} (val)")
    r.figures(r"^  fp32: {N} ms/frame, {N} frames/s; network {N} ms, rest {N} ms")
    assert "threads:" not in r.out and "edgeboxes" not in r.out


def test_bad_data_folder_one_line(bench, tmp_path):
    r = bench("speed", "--data", str(tmp_path), rc=2)
    assert r.err.strip() == f"error: {tmp_path}: not a data folder (needs images/ and boxes/)"


def test_missing_model_one_line(bench, tmp_path):
    r = bench("speed", "--synthetic", "--model", str(tmp_path / "none.onnx"), "--no-edgeboxes", rc=2)
    assert r.err.strip() == f"error: {tmp_path / 'none.onnx'}: model file not found"
