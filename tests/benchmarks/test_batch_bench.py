"""benchmarks/batch.py runs end to end on tiny archives and prints its figures (no timing asserts)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SAMPLE = ROOT.parent / "shared" / "ref" / "aris" / "sample.aris"


def test_batch_benchmark_smoke(tmp_path):
    if not SAMPLE.is_file():
        pytest.skip(f"ARIS reference recording not found: {SAMPLE}")
    cmd = [sys.executable, "benchmarks/batch.py", "--frames", "8", "--chunk", "4", "--unit", "4"]
    cmd += ["--big", "8", "--work", str(tmp_path / "work"), "--scaling-runs", "1"]
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    text = out.stdout
    for what in (
        "1 worker(s):",
        "2 worker(s):",
        "engine alone",
        "overhead",
        "page faults per frame",
        "peak RSS per worker",
        "resume",
    ):
        assert what in text, text
    help_out = subprocess.run(
        [sys.executable, "benchmarks/batch.py", "--help"], cwd=ROOT, capture_output=True
    )
    assert help_out.returncode == 0 and b"--big" in help_out.stdout
