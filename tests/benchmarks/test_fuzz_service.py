"""benchmarks/fuzz_service.py, two frames of four classes: a row per class, the malformed ones all
rejected, the oversize one never received, no crash."""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.zenoh


def test_help_names_what_it_measures(bench):
    out = bench("fuzz_service", "--help").out
    assert "Fuzz sonar-proposald over Zenoh" in out
    for flag in ("--count", "--seconds", "--seed", "--classes"):
        assert flag in out


def row(r, name: str) -> list[float]:
    return r.figures(rf"^{name} +{{N}} +{{N}} +{{N}} +{{N}} +{{N}}(?:  |$)")


def test_four_classes(bench):
    r = bench("fuzz_service", "--count", "2", "--classes", "truncated,nan_pixels,valid_float,oversize")
    assert r.out.splitlines()[0].split() == [
        "class",
        "sent",
        "in",
        "answered",
        "dropped",
        "rejected",
        "last",
        "error",
    ]
    assert row(r, "truncated") == [2, 2, 0, 0, 2]
    assert row(r, "nan_pixels") == [2, 2, 0, 0, 2]
    assert "frame contains NaN or inf pixels" in r.out
    sent, frames_in, answered, dropped, rejected = row(r, "valid_float")
    assert sent == frames_in == 1 and answered + dropped == 1 and rejected == 0  # 10 % of --count, at least 1
    assert row(r, "oversize") == [1, 0, 0, 0, 0]
    assert r.figures(r"^sent {N} frames; daemon exit status {N}; crashes {N}$") == [6, 0, 0]
    assert "FAILED" not in r.out
    assert "extended" not in r.out


def test_unknown_class_one_line(bench):
    r = bench("fuzz_service", "--classes", "truncated,nope", rc=2)
    assert r.err.splitlines()[-1].startswith(
        "fuzz_service.py: error: argument --classes: unknown nope (known: truncated,"
    )
