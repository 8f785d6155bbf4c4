"""Scoring and tables of ``sonar-leave-out`` (trainer/eval/leaveout.py).

Each fold's two models rank every val box once (:func:`rank_boxes`: Engine.propose at the model's
own settings with top-k 300, then metrics.first_hit at IoU 0.5 and 0.7); the ranks go to the fold's
``ranks.csv``. Recall follows from them by metrics.recall_at_k: *withheld* pools the withheld classes'
boxes under the fold's model, *reference* the same boxes under the reference model, *seen* the other
classes' boxes (Wall included) under the fold's model, *reference seen* those under the reference.
The mean over folds is the plain mean of the folds' recalls.
"""

from __future__ import annotations

import csv
import io
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from ..errors import DataError
from .metrics import NEVER, first_hit, recall_at_k

IOUS = (0.5, 0.7)
KS = (10, 50, 100, 300)
TOP_K = 300  # proposals per frame scored (at the model's own NMS, pre-NMS and rescore settings)
GROUPS = ("withheld", "reference", "seen", "reference seen")
_RANK_COLS = [f"{m}_iou{round(t * 100)}" for m in ("model", "reference") for t in IOUS]


@dataclass(frozen=True)
class FoldRanks:
    """Per val box: its frame, class and first-hit rank under each model at each IoU."""

    frames: tuple[str, ...]
    labels: tuple[str, ...]
    model: dict  # IoU -> (B,) int64 ranks (NEVER: not found)
    reference: dict


def rank_boxes(engine, samples, top_k: int = TOP_K) -> dict[float, np.ndarray]:
    """First-hit ranks (B,) of every box of ``samples`` at each IoU, proposals from Engine.propose at
    the model's defaults with ``top_k``."""
    cfg = engine.default_config(top_k=top_k)
    ranks: dict[float, list] = {t: [] for t in IOUS}
    for s in samples:
        boxes = engine.propose(s.image, cfg).boxes
        for t in IOUS:
            ranks[t].append(first_hit(s.boxes, boxes, t))
    return {t: np.concatenate(r) if r else np.zeros(0, np.int64) for t, r in ranks.items()}


def fold_ranks(samples, model: dict, reference: dict) -> FoldRanks:
    frames = tuple(s.name for s in samples for _ in s.labels)
    labels = tuple(lab for s in samples for lab in s.labels)
    return FoldRanks(frames, labels, model, reference)


def _tmp(path: Path) -> Path:
    return path.with_name(f"{path.name}.{os.getpid()}.tmp")  # one per process: folds may run at once


def write_atomic(path: Path, text: str) -> None:
    tmp = _tmp(path)
    tmp.write_text(text)
    tmp.replace(path)


def write_ranks(path: Path, r: FoldRanks) -> None:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["frame", "class", *_RANK_COLS])
    cols = [r.model[t] for t in IOUS] + [r.reference[t] for t in IOUS]
    for i, (f, lab) in enumerate(zip(r.frames, r.labels)):
        w.writerow([f, lab, *(int(c[i]) if c[i] != NEVER else -1 for c in cols)])
    write_atomic(path, buf.getvalue())


def read_ranks(path: Path) -> FoldRanks:
    try:
        rows = list(csv.DictReader(io.StringIO(path.read_text())))
        if rows and set(rows[0]) != {"frame", "class", *_RANK_COLS}:
            raise KeyError("columns")
        arr = {c: np.array([int(x[c]) for x in rows], np.int64) for c in _RANK_COLS}
    except (KeyError, ValueError):
        raise DataError(f"{path}: not a sonar-leave-out ranks file") from None
    arr = {c: np.where(a < 0, NEVER, a) for c, a in arr.items()}
    pick = lambda m: {t: arr[f"{m}_iou{round(t * 100)}"] for t in IOUS}  # noqa: E731
    return FoldRanks(
        tuple(x["frame"] for x in rows), tuple(x["class"] for x in rows), pick("model"), pick("reference")
    )


def group_recall(r: FoldRanks, withheld) -> dict[tuple[str, float], tuple[int, np.ndarray]]:
    """(group, IoU) -> (boxes, recall at KS) for the four groups."""
    held = np.array([lab in set(withheld) for lab in r.labels], bool)
    out = {}
    for t in IOUS:
        for g, ranks, sel in (
            ("withheld", r.model[t], held),
            ("reference", r.reference[t], held),
            ("seen", r.model[t], ~held),
            ("reference seen", r.reference[t], ~held),
        ):
            out[(g, t)] = (int(sel.sum()), recall_at_k(ranks[sel], KS))
    return out


def class_recall(r: FoldRanks) -> dict[str, dict[float, tuple[int, np.ndarray, np.ndarray]]]:
    """class -> IoU -> (boxes, model recall at KS, reference recall at KS)."""
    labels = np.array(r.labels, dtype=object)
    out = {}
    for c in sorted(set(r.labels)):
        sel = labels == c
        out[c] = {
            t: (int(sel.sum()), recall_at_k(r.model[t][sel], KS), recall_at_k(r.reference[t][sel], KS))
            for t in IOUS
        }
    return out


def _f(x: float) -> str:
    return "-" if math.isnan(x) else f"{x:.3f}"


def mean_recall(folds: list[dict]) -> dict[tuple[str, float], tuple[int, np.ndarray]]:
    """The plain mean over folds of each group's recall (boxes: their sum)."""
    keys = folds[0]["groups"].keys()
    return {
        k: (sum(f["groups"][k][0] for f in folds), np.mean([f["groups"][k][1] for f in folds], axis=0))
        for k in keys
    }


def summary_csv(folds: list[dict]) -> str:
    """One row per fold, group and IoU, then the mean rows (fold "mean")."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["fold", "withheld", "train_frames", "group", "iou", "boxes", *(f"recall@{k}" for k in KS)])
    rows = [(f["fold"], " ".join(f["withheld"]), f["frames"], f["groups"]) for f in folds]
    if folds:
        rows.append(("mean", "", "", mean_recall(folds)))
    for fold, held, frames, groups in rows:
        for (g, t), (n, rec) in groups.items():
            w.writerow([fold, held, frames, g, t, n, *(f"{x:.5f}" for x in rec)])
    return buf.getvalue()


def class_csv(folds: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(
        ["fold", "class", "withheld", "iou", "boxes"] + [f"{m}@{k}" for m in ("model", "ref") for k in KS]
    )
    for f in folds:
        for c, by_iou in f["classes"].items():
            for t, (n, m, ref) in by_iou.items():
                w.writerow([f["fold"], c, int(c in f["withheld"]), t, n, *(f"{x:.5f}" for x in (*m, *ref))])
    return buf.getvalue()


def markdown(folds: list[dict]) -> str:
    """The protocol's tables: per IoU, withheld / reference / seen recall per fold and their mean; then
    each object class under the fold that withholds it, against that fold's reference."""
    ks = " ".join(f"@{k}" for k in KS)
    lines = [f"Recall on the val boxes, {TOP_K} proposals per frame (each model's own settings), {ks}."]
    rows = [(str(f["fold"]), ", ".join(f["withheld"]), str(f["frames"]), f["groups"]) for f in folds]
    if folds:
        rows.append(("mean", "", "", mean_recall(folds)))
    for t in IOUS:
        lines += ["", f"IoU {t}:", "", "| fold | withheld | train frames | " + " | ".join(GROUPS) + " |"]
        lines.append("|---" * (3 + len(GROUPS)) + "|")
        for fold, held, frames, groups in rows:
            cells = [f"{' / '.join(_f(x) for x in groups[(g, t)][1])} ({groups[(g, t)][0]})" for g in GROUPS]
            lines.append(f"| {fold} | {held} | {frames} | " + " | ".join(cells) + " |")
    lines += ["", "Per withheld class (boxes; withheld model / reference), IoU 0.5 and 0.7:", ""]
    lines.append("| class | fold | boxes | " + " | ".join(f"@{k} (0.5)" for k in KS) + " | @50 (0.7) |")
    lines.append("|---" * (4 + len(KS)) + "|")
    for f in folds:
        for c in f["withheld"]:
            if c not in f["classes"]:
                continue
            n, m, ref = f["classes"][c][0.5]
            _, m7, ref7 = f["classes"][c][0.7]
            cells = [f"{_f(a)} / {_f(b)}" for a, b in zip(m, ref)] + [f"{_f(m7[1])} / {_f(ref7[1])}"]
            lines.append(f"| {c} | {f['fold']} | {n} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot(folds: list[dict], path: Path) -> None:
    """Bars per fold and mean: withheld, reference and seen recall @50 at IoU 0.5."""
    rows = [(str(f["fold"]), f["groups"]) for f in folds] + ([("mean", mean_recall(folds))] if folds else [])
    fig = Figure(figsize=(6, 3.2))
    ax = fig.subplots()
    x = np.arange(len(rows))
    for j, g in enumerate(("withheld", "reference", "seen")):
        ax.bar(x + (j - 1) * 0.27, [gr[(g, 0.5)][1][KS.index(50)] for _, gr in rows], 0.27, label=g)
    ax.set_xticks(x, [f"fold {n}" if n != "mean" else n for n, _ in rows])
    ax.set_ylim(0, 1)
    ax.set_ylabel("recall @50, IoU 0.5")
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    tmp = _tmp(path)
    fig.savefig(tmp, format="png", dpi=110)
    tmp.replace(path)


def _paste_words(settings: dict) -> str:
    """How a fold's recipe pasted objects (trainer/copypaste.py), or nothing."""
    n = settings.get("paste", 0)
    if not n:
        return ""
    return (
        f" with 0-{n} made objects (generic ellipses and bars with a shadow, trainer/copypaste.py) pasted "
        "into every training frame of both stages"
    )


def _rescorer_words(settings: dict) -> str:
    """How the fold's rescorer differs from fast-hard-v2's (nothing when its settings do not say)."""
    words = []
    if settings.get("rescorer_recipe") == "fast":
        words.append("of the bundled `fast`'s size (8,16,16 channels, hidden 64, 8 jittered boxes)")
    if settings.get("size_cue") is False:
        words.append("without the size cue")
    return (", its rescorer " + " and ".join(words)) if words else ""


def card(fold: dict, info: dict, commands: list[str]) -> str:
    """A fold folder's README.md: what was withheld, what each model saw, how it was made and scored."""
    held = ", ".join(fold["withheld"])
    lines = [
        f"# Leave-classes-out fold {fold['fold']}: {held} withheld",
        "",
        f"- `{info['model']}` (model id `{info['model_id']}`): the from-scratch recipe of `fast-hard-v2`, "
        "both stages (step 1 of the bundled `fast`'s recipe, runtime/models/MODEL_CARD.md)"
        + _paste_words(info.get("settings", {}))
        + _rescorer_words(info.get("settings", {}))
        + ", on the "
        f"{fold['frames']} frames of `splits/train.txt` that contain "
        f"none of {held} ({info['removed']} frames removed; the last {info['hold']} held out for "
        "validation). It never saw these classes, not even as background.",
        f"- `{info['reference']}` (model id `{info['reference_id']}`): the same recipe on {fold['frames']} "
        f"frames drawn at random (seed {info['seed']}) from all of `splits/train.txt`, withheld classes "
        "included: the gap measures classes, not frame count.",
        f"- Each loads its rescorer (the `.rescore.onnx` beside it). Score them on your own frames: "
        f"`sonar-detect --images DIR --model {info['model']}` (and `--model {info['reference']}`); "
        "`fold.json` names the files.",
    ]
    if "groups" in fold:
        lines += ["", markdown([fold]).rstrip()]
    lines += ["", "Made with:", "", "```bash", *commands, "```"]
    return "\n".join(lines) + "\n"
