"""benchmarks/robustness.py on two frames and two strengths a change: every row with finite figures, the CSV
and the plot written, and fan_only's rows never centred outside the fan."""

from __future__ import annotations

import csv
import re

import numpy as np
import pytest

pytest.importorskip("matplotlib")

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
