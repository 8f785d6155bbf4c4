"""benchmarks/footprint.py runs end to end on a second of frames (a smoke test: no figure is checked)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))

import footprint  # noqa: E402


def test_core_peaks_are_lanes_times_pipes_times_clock():
    pi4, orin = footprint.CORES
    assert pi4.peak == 1.5e9 * 4 * 2 and orin.peak == 1.5e9 * 4 * 2


@pytest.mark.zenoh
def test_footprint_prints_its_figures(capsys):
    footprint.main(["--model", "fast", "--seconds", "0.4", "--idle", "0.1", "--status-period", "0.1"])
    out = capsys.readouterr().out
    assert "fast: start to first ProposalSet" in out and "VmRSS idle" in out
    assert out.count("of one core") == 2 and "VmHWM" in out
    assert "Raspberry Pi 4" in out and ("15 Hz (66.7 ms)" in out or "MACs not counted" in out)
