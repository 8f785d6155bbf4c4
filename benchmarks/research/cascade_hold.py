"""Cascade refinement and wider rescoring on held-out TRAINING frames (issue 15; never val).

    python benchmarks/research/cascade_hold.py

Needs runs/hold: symlinks images, boxes, masks to the watertank folder and splits/hold.txt =
``tail -n 100 splits/train.txt`` (docs/EXPERIMENTS.md, issue 15). Prints recall at IoU 0.5 / 0.7 and AR
of the bundled ``fast`` model's second stage as today, refined twice or three times, and re-ranking 300.
"""

from dataclasses import replace
from pathlib import Path

import numpy as np
from sonar_proposals.runtime.engine import Engine, check_image
from sonar_proposals.runtime.rescore import rerank
from sonar_proposals.trainer.data import load_sample, read_split
from sonar_proposals.trainer.eval.metrics import AR_IOUS, average_recall, first_hits, recall_at_k

root = Path("runs/hold")
names = read_split(root, "hold")
e = Engine("fast", precision="fp32")
sec = e.second
KS = (10, 50, 100, 300)
res = {}


def add(name, boxes, gt):
    res.setdefault(name, []).append(first_hits(gt, boxes))


for n in names:
    s = load_sample(root, n)
    for R in (100, 300):
        cfg = e.default_config(top_k=300, rescore=R)
        x, f = e.working(check_image(s.image), cfg)
        assert f == 1
        kept = e.propose(s.image, replace(cfg, rescore=0))  # the first stage's list, the second's input
        hb, hs = kept.boxes[:R], kept.scores[:R]
        new1, b1 = sec.score(x, hb, hs)
        bb, _ = rerank(kept.boxes, kept.scores, new1, 300, b1, cfg.nms_iou)
        add(f"today R{R}", bb, s.boxes)
        if R == 100:
            add("first stage only", kept.boxes[:300], s.boxes)
        new2, b2 = sec.score(x, b1, hs)
        for lab, sc2 in (
            ("cascade boxes, score1", new1),
            ("cascade boxes, score2", new2),
            ("cascade boxes, mean score", (new1 + new2) / 2),
        ):
            bb, _ = rerank(kept.boxes, kept.scores, sc2.astype(np.float32), 300, b2, cfg.nms_iou)
            add(f"{lab} R{R}", bb, s.boxes)
        new3, b3 = sec.score(x, b2, hs)
        bb, _ = rerank(kept.boxes, kept.scores, new2, 300, b3, cfg.nms_iou)
        add(f"cascade x3 boxes, score2 R{R}", bb, s.boxes)
print(
    f"{len(names)} held-out training frames (tail -n 100 train.txt), {sum(r.shape[1] for r in res['today R100'])} boxes; top 300, NMS 0.5, pre-NMS 20000"
)
print("| variant | R0.5 @10/@50/@100/@300 | R0.7 @10/@50/@100/@300 | AR@100 | AR@300 |")
print("|---|---|---|---|---|")
i7 = AR_IOUS.index(0.7)
for k, v in res.items():
    r = np.concatenate(v, axis=1)
    r5, r7 = recall_at_k(r[0], KS), recall_at_k(r[i7], KS)
    ar = average_recall(r, (100, 300))
    print(
        f"| {k} | "
        + " / ".join(f"{x:.3f}" for x in r5)
        + " | "
        + " / ".join(f"{x:.3f}" for x in r7)
        + f" | {ar[0]:.3f} | {ar[1]:.3f} |"
    )
