"""Write sonar-eval's results: CSV files, PNG plots and a Markdown table like the paper's Table I.

Besides recall at the run's IoU (``--iou``), every method gets recall at IoU >= 0.7 and AR@k (mean
recall over IoU 0.50:0.05:0.95, trainer/eval/metrics.py) in table1.md (a second table), the CSV files
(columns ``recall_iou0.7`` and ``AR``; per_class.csv ``recall0.7@k`` and ``AR@k``) and the plot
``tight_vs_k.png``.
"""

from __future__ import annotations

import csv
from collections import defaultdict
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from ..errors import DataError
from .metrics import (
    AR_IOUS,
    TIGHT_IOU,
    average_recall,
    log_ks,
    proposals_needed,
    recall_at_k,
    threshold_curve,
)

REPORT_KS = (10, 50, 100, 300, 1000)
TIGHT_ROW = AR_IOUS.index(TIGHT_IOU)


def _tight(res, n_boxes: int) -> np.ndarray:
    """All first-hit ranks per AR IoU threshold: (len(AR_IOUS), G)."""
    if not res.tight:
        return np.zeros((len(AR_IOUS), n_boxes), np.int64)
    return np.concatenate(res.tight, axis=1)


def _thresholds(res) -> np.ndarray:
    alls = np.concatenate(res.scores) if res.scores else np.zeros(0)
    if alls.size == 0:
        return np.zeros(0)
    return np.unique(np.quantile(alls, np.linspace(0, 1, 60)))


def write_report(results: dict, samples, cfg) -> str:
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    labels = [lab for s in samples for lab, keep in zip(s.labels, _mask(s, cfg)) if keep]
    ks = log_ks(cfg.kmax)
    rows, summary = [], []
    per_class = defaultdict(dict)
    curves, tight_curves, tight_summary = {}, {}, []
    for name, res in results.items():
        ranks = np.concatenate(res.ranks) if res.ranks else np.zeros(0, np.int64)
        tight = _tight(res, ranks.size)
        rec = recall_at_k(ranks, ks)
        r07, ar = recall_at_k(tight[TIGHT_ROW], ks), average_recall(tight, ks)
        curves[name] = rec
        tight_curves[name] = (r07, ar)
        with open(out / f"recall_k_{_slug(name)}.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["k", "meanRecall", f"recall_iou{TIGHT_IOU}", "AR"])
            w.writerows([int(k), f"{r:.5f}", f"{a:.5f}", f"{b:.5f}"] for k, r, a, b in zip(ks, rec, r07, ar))
        rows += [[name, int(k), f"{r:.5f}", f"{a:.5f}", f"{b:.5f}"] for k, r, a, b in zip(ks, rec, r07, ar)]
        tight_summary.append(
            (name, recall_at_k(tight[TIGHT_ROW], REPORT_KS), average_recall(tight, REPORT_KS))
        )
        thr = _thresholds(res)
        hits = np.concatenate(res.hits) if res.hits else np.zeros(0)
        t_rec, t_cnt = threshold_curve(hits, res.scores, thr)
        with open(out / f"recall_threshold_{_slug(name)}.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["threshold", "meanRecall", "meanNumProposals"])
            w.writerows([f"{t:.6g}", f"{r:.5f}", f"{c:.2f}"] for t, r, c in zip(thr, t_rec, t_cnt))
        for cls in sorted(set(labels)):
            idx = np.array([lab == cls for lab in labels])
            per_class[name][cls] = np.concatenate(
                [
                    recall_at_k(ranks[idx], REPORT_KS),
                    recall_at_k(tight[TIGHT_ROW, idx], REPORT_KS),
                    average_recall(tight[:, idx], REPORT_KS),
                ]
            )
        at = recall_at_k(ranks, REPORT_KS)
        summary.append((name, np.nanmax(rec), proposals_needed(ks, rec), float(np.mean(res.seconds)), at))
    with open(out / "recall_k.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["method", "k", "meanRecall", f"recall_iou{TIGHT_IOU}", "AR"])
        w.writerows(rows)
    with open(out / "per_class.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            ["method", "class"]
            + [f"recall@{k}" for k in REPORT_KS]
            + [f"recall{TIGHT_IOU}@{k}" for k in REPORT_KS]
            + [f"AR@{k}" for k in REPORT_KS]
        )
        for name, d in per_class.items():
            for cls, r in d.items():
                w.writerow([name, cls] + [f"{x:.4f}" for x in r])
    _plot(curves, ks, out / "recall_vs_k.png", cfg)
    _plot_tight(tight_curves, ks, out / "tight_vs_k.png", cfg)
    n_boxes = len(labels)
    settings = "; ".join(f"{name}: {res.settings}" for name, res in results.items() if res.settings)
    lines = [
        f"Split `{cfg.split}`: {len(samples)} frames, {n_boxes} boxes, recall at IoU >= {cfg.iou}, "
        f"up to {cfg.kmax} proposals per frame. Settings: {settings or 'none'}.",
        "",
        "| method | best recall | proposals needed | s / frame (1 thread) | "
        + " | ".join(f"@{k}" for k in REPORT_KS)
        + " |",
        "|---|---|---|---|" + "---|" * len(REPORT_KS),
    ]
    for name, best, need, secs, at in summary:
        lines.append(
            f"| {name} | {best:.3f} | {need} | {secs:.3f} | " + " | ".join(f"{x:.3f}" for x in at) + " |"
        )
    lines += [
        "",
        f"Tight boxes: recall at IoU >= {TIGHT_IOU} and AR (mean recall over IoU 0.50:0.05:0.95) at k.",
        "",
        "| method | "
        + " | ".join(f"R{TIGHT_IOU}@{k}" for k in REPORT_KS)
        + " | "
        + " | ".join(f"AR@{k}" for k in REPORT_KS)
        + " |",
        "|---|" + "---|" * (2 * len(REPORT_KS)),
    ]
    for name, r07, ar in tight_summary:
        lines.append(f"| {name} | " + " | ".join(f"{x:.3f}" for x in [*r07, *ar]) + " |")
    table = "\n".join(lines) + "\n"
    (out / "table1.md").write_text(table)
    return table


def _mask(sample, cfg):
    return [not cfg.classes or lab in cfg.classes for lab in sample.labels]


def _slug(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in name)


def _plot(curves: dict, ks: np.ndarray, path: Path, cfg) -> None:
    fig = Figure(figsize=(6.4, 4.4), dpi=120)  # no pyplot: no global figure state, no GUI backend
    ax = fig.subplots()
    for name, rec in curves.items():
        ax.plot(ks, rec, label=name, lw=1.6)
    ax.set_xscale("log")
    ax.set_xlabel("proposals per frame")
    ax.set_ylabel(f"recall (IoU >= {cfg.iou})")
    ax.set_ylim(0, 1.0)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title(f"Recall vs proposals, split {cfg.split}")
    fig.tight_layout()
    fig.savefig(path)


def _plot_tight(curves: dict, ks: np.ndarray, path: Path, cfg) -> None:
    fig = Figure(figsize=(6.4, 4.4), dpi=120)
    ax = fig.subplots()
    for i, (name, (r07, ar)) in enumerate(curves.items()):
        color = f"C{i % 10}"
        ax.plot(ks, ar, label=f"{name} AR", lw=1.6, color=color)
        ax.plot(ks, r07, label=f"{name} recall@{TIGHT_IOU}", lw=1.2, ls="--", color=color)
    ax.set_xscale("log")
    ax.set_xlabel("proposals per frame")
    ax.set_ylabel(f"AR (IoU 0.50:0.95), recall (IoU >= {TIGHT_IOU})")
    ax.set_ylim(0, 1.0)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title(f"Tight boxes vs proposals, split {cfg.split}")
    fig.tight_layout()
    fig.savefig(path)


def combine(dirs: list[str], out: str, labels_prefix: bool = False) -> str:
    """Merge earlier sonar-eval outputs: one recall-vs-k plot of every method and their tables."""
    curves, ks, tables = {}, None, []
    for d in dirs:
        path = Path(d) / "recall_k.csv"
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
        try:
            for name in dict.fromkeys(r["method"] for r in rows):
                sel = [r for r in rows if r["method"] == name]
                ks = np.array([int(r["k"]) for r in sel])
                key = name if name not in curves and not labels_prefix else f"{name} ({Path(d).name})"
                curves[key] = np.array([float(r["meanRecall"]) for r in sel])
        except (KeyError, TypeError, ValueError) as exc:
            raise DataError(f"{path}: not a sonar-eval recall_k.csv ({exc!r})") from None
        tables.append(f"From `{d}`:\n\n" + (Path(d) / "table1.md").read_text())
    outp = Path(out)
    outp.mkdir(parents=True, exist_ok=True)

    class _Cfg:  # what _plot reads
        iou, split = 0.5, "val"

    _plot(curves, ks, outp / "recall_vs_k.png", _Cfg)
    text = "\n".join(tables)
    (outp / "tables.md").write_text(text)
    return text
