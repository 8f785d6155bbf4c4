"""benchmarks/robustness.py on two frames and two strengths a change: every row with finite figures, the CSV
and the plot written, and fan_only's rows never centred outside the fan."""

from __future__ import annotations

import csv
import re
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("matplotlib")
sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))

from robustness import goal_summary  # noqa: E402

ARGS = (
    "--frames",
    "2",
    "--change",
    "scale=0.5,2",
    "--change",
    "range",
    "--change",
    "aperture_deg=14,130",
    "--fan-only",
)


def test_help_names_what_it_measures(bench):
    out = bench("robustness", "--help").out
    assert "Recall of val frames under other sonars and settings" in out
    for flag in ("--model", "--frames", "--change", "--fan-only", "--out", "--data", "--synthetic"):
        assert flag in out


def _check(r, out):
    rows = list(csv.DictReader(open(out / "robustness.csv")))
    assert (out / "robustness.png").stat().st_size > 1000
    # (as recorded + 2 scales + down and flip-back + 2 apertures) x (fast, fast+fan-only)
    assert len(rows) == 7 * 2
    for row in rows:
        figs = [float(row[k]) for k in ("recall@10", "recall@50", "recall@100", "outside@10", "outside@50")]
        assert all(np.isfinite(figs)) and all(0 <= f <= 1 for f in figs)
        assert float(row["recall@10"]) <= float(row["recall@50"]) <= float(row["recall@100"])
        line = rf"^{re.escape(row['model'])}\s+{row['change']}\s+{re.escape(row['strength'])}\s+"
        assert len(r.figures(line + r"\s+".join(["{N}"] * 5) + "$")) == 5
    for model in (
        "fast",
        "fast+fan-only",
    ):  # 6 rows within the goal's ranges: none, 2 scales, flip-back, 2 apertures
        assert len(r.figures(rf"^{re.escape(model)}: goal .* met in {{N}} of 6 rows within its ranges")) == 1
    same = [r for r in rows if r["change"] == "none" and r["model"] == "fast+fan-only"]
    assert float(same[0]["outside@10"]) == 0.0 and float(same[0]["outside@50"]) == 0.0
    return rows


def test_synthetic_frames(bench, tmp_path):
    r = bench("robustness", "--synthetic", *ARGS, "--out", str(tmp_path))
    assert r.out.startswith("2 frames from synthetic")
    _check(r, tmp_path)


@pytest.mark.data
def test_real_frames(bench, data_root, tmp_path):
    r = bench("robustness", "--data", str(data_root), *ARGS, "--out", str(tmp_path))
    rows = _check(r, tmp_path)
    flip = {
        x["strength"]: float(x["recall@10"]) for x in rows if x["change"] == "range" and x["model"] == "fast"
    }
    none = next(float(x["recall@10"]) for x in rows if x["change"] == "none" and x["model"] == "fast")
    # the engine's flip undoes the change (up to the windows' alignment)
    assert abs(flip["flip-back"] - none) <= 0.26


def test_unknown_change_exits_2(bench):
    r = bench("robustness", "--synthetic", "--change", "colour", rc=2)
    assert "unknown change 'colour'" in r.err


def test_goal_summary_by_hand():
    row = lambda change, strength, r10, r50: {  # noqa: E731
        "model": "m",
        "change": change,
        "strength": strength,
        "recall@10": r10,
        "recall@50": r50,
    }
    rows = [
        row("none", 0, 0.95, 0.97),
        row("scale", 2.0, 0.80, 0.96),  # within the goal's ranges, missed
        row("scale", 4.0, 0.10, 0.20),  # beyond them: reported, not counted
        row("range", "down", 0.10, 0.20),  # given as it is: not counted
        row("range", "flip-back", 0.95, 0.949),  # @50 just below: missed
        row("aperture_deg", 14.0, 0.90, 0.95),  # exactly at the goal: met
    ]
    # mean @10 (0.95 + 0.80 + 0.95 + 0.90) / 4 = 0.900, @50 (0.97 + 0.96 + 0.949 + 0.95) / 4 = 0.957
    assert goal_summary(rows) == [
        "m: goal (@10 >= 0.90, @50 >= 0.95) met in 2 of 4 rows within its ranges, mean @10 / @50 0.900 / "
        "0.957; missed: scale 2.0 (0.800 / 0.960), range flip-back (0.950 / 0.949)"
    ]
