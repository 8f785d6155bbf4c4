"""Where a leave-classes-out fold model loses its withheld classes' val boxes, and what several
rescorers together do (issue 16; a diagnostic on val, not a choice).

    python benchmarks/research/leaveout_losses.py --fold 3 [--model models/leave-out/fold-3/model.onnx]
        [--rescorer A.rescore.onnx --rescorer B.rescore.onnx ...]

For every withheld box (models/leave-out/fold-N/fold.json) missed in the best 50 (IoU 0.5), the stage
that lost it: the first stage's best 100 had no box at IoU >= 0.3 with it; or the final best 100 have
one at 0.3-0.5 only (a loose box the rescorer did not make tight); or a hit ranked 50-99 (scoring).
Per class: recall @50 at IoU 0.5 and 0.3 (found, however loosely boxed) and the first stage's
best-100 recall at IoU 0.5 and 0.3; how the best box of the final 50 misses each box (its mean IoU,
the mean log of its width and height over the box's, and of their absolute values: a box that is too
small has a negative log); the same for the boxes across the fan's edge (more than 5 % of their
pixels outside the fan, where the frame is 0: an object the edge cuts, boxed whole) and the boxes
inside it. With ``--rescorer`` (two or more rescorer files trained on the same first stage): recall
@10 / @50 / @100 / @300 of each alone and of their mean (scores and refined boxes averaged, then the
engine's re-ranking).
"""

import argparse
import json
from collections import Counter, defaultdict
from dataclasses import replace
from pathlib import Path

import numpy as np
from sonar_proposals.runtime.boxes import box_iou
from sonar_proposals.runtime.engine import Engine
from sonar_proposals.runtime.png import read_png
from sonar_proposals.runtime.rescore import Rescorer, rerank
from sonar_proposals.trainer.data import read_boxes, read_split, resolve_root
from sonar_proposals.trainer.eval.metrics import first_hit, recall_at_k

KS = (10, 50, 100, 300)
ACROSS = 0.05  # a box with more of its pixels outside the fan than this lies across the fan's edge


def outside(image: np.ndarray, box) -> float:
    """The share of ``box``'s pixels (xyxy, rounded) outside the sonar fan (pixels equal to 0)."""
    x0, y0, x1, y1 = (int(round(float(v))) for v in box)
    region = image[max(y0, 0) : max(y1, 0), max(x0, 0) : max(x1, 0)]
    return float((region == 0).mean()) if region.size else 0.0


def extent(box: np.ndarray, finals: np.ndarray, iou: np.ndarray) -> tuple[float, float, float]:
    """How the best-IoU box of ``finals`` (K, 4) misses ``box``: (its IoU, log of its width over the
    box's, log of its height over the box's); the logs nan where no box overlaps it or a side is 0."""
    best = float(iou.max(initial=0))
    if best == 0:
        return 0.0, float("nan"), float("nan")
    b = finals[int(iou.argmax())]
    sides = np.array([b[2] - b[0], b[3] - b[1], box[2] - box[0], box[3] - box[1]], np.float64)
    if (sides <= 0).any():
        return best, float("nan"), float("nan")
    return best, float(np.log(sides[0] / sides[2])), float(np.log(sides[1] / sides[3]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fold", type=int, required=True)
    ap.add_argument("--model", help="default: models/leave-out/fold-N/model.onnx")
    ap.add_argument("--rescorer", action="append", default=[], help="rescorer ONNX file (repeatable)")
    ap.add_argument("--data", default=None, help="watertank folder (default: $SONAR_DATA or ../shared/data)")
    a = ap.parse_args()
    folder = Path(f"models/leave-out/fold-{a.fold}")
    withheld = set(json.loads((folder / "fold.json").read_text())["withheld"])
    engine = Engine(a.model or folder / "model.onnx", precision="fp32")
    cfg = engine.default_config(top_k=max(KS))
    members = [Rescorer(Path(p)) for p in a.rescorer]
    root = resolve_root(a.data)
    lost, per_class, per_place = Counter(), defaultdict(list), defaultdict(list)
    heads, gts = [], []  # per frame: (first-stage proposals, [(scores, refined boxes)] per rescorer), boxes
    for name in read_split(root, "val"):
        boxes, labels = read_boxes(root / "boxes" / f"{name}.xml")
        keep = [i for i, lab in enumerate(labels) if lab in withheld]
        g = np.asarray([boxes[i] for i in keep], np.float32).reshape(-1, 4)
        if not keep:
            continue
        image = read_png(root / "images" / f"{name}.png")
        x, f = engine.working(image, cfg)
        assert f == 1, "val frames are not downscaled"
        kept = engine.propose(
            image, replace(cfg, rescore=0)
        )  # the first stage's list, as the rescorer gets it
        final = engine.propose(image, cfg).boxes
        first = box_iou(g, kept.boxes[:100]).max(1)
        iou = box_iou(g, final)
        for j, i in enumerate(keep):
            hit = np.nonzero(iou[j] >= 0.5)[0]
            rank = int(hit[0]) if len(hit) else 10**6
            found = (rank < 50, bool(iou[j][:50].max(initial=0) >= 0.3), first[j] >= 0.5, first[j] >= 0.3)
            found += extent(g[j], final[:50], iou[j][:50])
            per_class[labels[i]].append(found)
            per_place[
                "across the fan's edge" if outside(image, boxes[i]) > ACROSS else "inside the fan"
            ].append(found)
            if rank < 50:
                continue
            if first[j] < 0.3:
                lost["first stage: no box at IoU >= 0.3 in its best 100"] += 1
            elif rank < 100:
                lost["scoring: found at rank 50-99"] += 1
            elif iou[j][:100].max() >= 0.3:
                lost["box: the best 100 hold it at IoU 0.3-0.5 only"] += 1
            else:
                lost["rescorer: moved or ranked its boxes out of the best 100"] += 1
        if members:
            r = min(cfg.rescore, len(kept))
            heads.append((kept, [m.score(x, kept.boxes[:r], kept.scores[:r]) for m in members]))
            gts.append(g)
    n = sum(len(v) for v in per_class.values())
    print(f"fold {a.fold}: {n} withheld val boxes, {sum(lost.values())} missed @50")
    for why, k in lost.most_common():
        print(f"  {k:3d}  {why}")
    for cls, v in [*sorted(per_class.items()), *sorted(per_place.items())]:
        t = np.array(v, np.float64)  # (boxes, 7)
        r50, f50, s5, s3, best = np.nanmean(t[:, :5], 0)
        lw, lh, aw, ah = (*np.nanmean(t[:, 5:], 0), *np.nanmean(np.abs(t[:, 5:]), 0))
        print(
            f"  {cls:16s} {len(v):3d} boxes: @50 {r50:.3f} (IoU 0.3: {f50:.3f}); first stage best 100 at "
            f"IoU 0.5 {s5:.3f}, 0.3 {s3:.3f}; best of 50: IoU {best:.3f}, log w {lw:+.3f} h {lh:+.3f}, "
            f"|log w| {aw:.3f} |log h| {ah:.3f}"
        )

    def recall(which: list[int]) -> str:
        ranks = []
        for (kept, outs), g in zip(heads, gts):
            new = np.mean([outs[m][0] for m in which], 0).astype(np.float32)
            moved = np.mean([outs[m][1] for m in which], 0).astype(np.float32)
            ranks.append(first_hit(g, rerank(kept.boxes, kept.scores, new, max(KS), moved, cfg.nms_iou)[0]))
        return " / ".join(f"{v:.3f}" for v in recall_at_k(np.concatenate(ranks), KS))

    for i, p in enumerate(a.rescorer):
        print(f"  rescorer {p}: withheld @10/@50/@100/@300 {recall([i])}")
    if len(members) > 1:
        print(f"  mean of all {len(members)}: withheld @10/@50/@100/@300 {recall(list(range(len(members))))}")


if __name__ == "__main__":
    main()
