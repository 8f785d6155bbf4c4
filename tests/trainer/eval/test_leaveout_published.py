"""The published leave-classes-out folds (models/leave-out/fold-N/) against the figures the bundled
model's card states for them: each fold's model and reference scored on splits/val.txt with the
project's metric code (trainer/eval/metrics.py), only the boxes of the fold's withheld classes, 300
proposals at each model's own settings, at IoU 0.5 and at IoU 0.3 (found, however loosely boxed); the
card's figures are the plain mean over the folds."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from sonar_proposals.runtime.engine import Engine
from sonar_proposals.runtime.png import read_png
from sonar_proposals.trainer.data import read_boxes, read_split
from sonar_proposals.trainer.eval.metrics import first_hit, recall_at_k

pytestmark = pytest.mark.data

REPO = Path(__file__).resolve().parents[3]
FOLDS = sorted((REPO / "models" / "leave-out").glob("fold-*"))
CARD = REPO / "runtime" / "models" / "MODEL_CARD.md"
KS = (10, 50, 100, 300)
IOUS = (0.5, 0.3)
ROWS = {0.5: "| classes never seen in training", 0.3: "| the same, found (IoU 0.3"}


def card_row(start: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The card's row that starts with ``start``: its first four figures (withheld) and the four after
    "against"."""
    row = next((ln for ln in CARD.read_text().splitlines() if ln.startswith(start)), None)
    assert row is not None, f"{CARD}: no row starting {start!r}"
    cell = row.strip("|").split("|")[1]
    withheld, rest = cell.split("against", 1)
    figures = [tuple(float(x) for x in re.findall(r"\d\.\d{3}", part)[:4]) for part in (withheld, rest)]
    return figures[0], figures[1]


def withheld_recall(engine: Engine, frames, gts, withheld: set[str]) -> dict[float, np.ndarray]:
    """IoU -> recall at KS of the withheld boxes."""
    cfg = engine.default_config(top_k=max(KS))
    ranks: dict[float, list] = {t: [] for t in IOUS}
    for frame, (boxes, labels) in zip(frames, gts):
        g = np.asarray([b for b, lab in zip(boxes, labels) if lab in withheld], np.float32).reshape(-1, 4)
        if len(g):
            props = engine.propose(frame, cfg).boxes
            for t in IOUS:
                ranks[t].append(first_hit(g, props, t))
    return {t: recall_at_k(np.concatenate(r), KS) for t, r in ranks.items()}


def test_published_folds_match_the_card(data_root):
    assert len(FOLDS) == 3
    names = read_split(data_root, "val")
    frames = [read_png(data_root / "images" / f"{n}.png") for n in names]
    gts = [read_boxes(data_root / "boxes" / f"{n}.xml") for n in names]
    got = {"model": [], "reference": []}
    for fd in FOLDS:
        fold = json.loads((fd / "fold.json").read_text())
        for kind in got:
            engine = Engine(fd / fold[kind], threads=1)
            got[kind].append(withheld_recall(engine, frames, gts, set(fold["withheld"])))
    for t in IOUS:
        mean = {
            k: tuple(round(float(x), 3) for x in np.mean([r[t] for r in v], axis=0)) for k, v in got.items()
        }
        assert (mean["model"], mean["reference"]) == card_row(ROWS[t]), f"IoU {t}"
