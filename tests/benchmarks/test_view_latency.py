"""benchmarks/view_latency.py runs end to end on a few seconds (figures printed, none asserted)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "view_latency.py"


def test_help():
    out = subprocess.run([sys.executable, str(SCRIPT), "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "--soak-seconds" in out.stdout


@pytest.mark.zenoh
def test_smoke():
    pytest.importorskip("foxglove", reason="the view extra is not installed")
    argv = [sys.executable, str(SCRIPT), "--seconds", "1", "--soak-seconds", "2", "--cpu", "-1"]
    out = subprocess.run(argv, capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stderr[-3000:]
    for part in ("sonars: 4 x 15 Hz", "service: frames offered"):
        assert part in out.stdout, out.stdout
    assert "latency: " in out.stdout or "no chromium" in out.stdout
