"""Evaluation arithmetic: recall at IoU >= t against the number of proposals or a score threshold.

A ground-truth box is *recalled* by a ranked proposal list when some proposal overlaps it with
IoU >= ``iou``. ``first_hit`` gives, per box, the rank of the first such proposal, from which recall
at every k follows in one pass. Recall is pooled over all ground-truth boxes of the split (the
``meanRecall`` column); per-class recall pools the boxes of one class.

Tightness: :data:`AR_IOUS` are the COCO thresholds 0.50:0.05:0.95; :func:`first_hits` gives the first-hit
ranks at each, and :func:`average_recall` is their mean recall at k (AR@k, Hosang et al., "What makes
for effective detection proposals?", 2016, as in the COCO evaluation).
"""

from __future__ import annotations

import numpy as np

from ...runtime.boxes import box_iou

NEVER = np.iinfo(np.int64).max
AR_IOUS = tuple(round(0.5 + 0.05 * i, 2) for i in range(10))  # 0.50, 0.55, ..., 0.95
TIGHT_IOU = 0.7  # the second recall column of sonar-eval's tables


def first_hit(gt: np.ndarray, proposals: np.ndarray, iou: float = 0.5) -> np.ndarray:
    """Rank (0-based) of the first proposal with IoU >= ``iou`` for each gt box; NEVER if none. (G,)"""
    g = np.asarray(gt, np.float32).reshape(-1, 4)
    if g.shape[0] == 0:
        return np.zeros(0, np.int64)
    p = np.asarray(proposals, np.float32).reshape(-1, 4)
    if p.shape[0] == 0:
        return np.full(g.shape[0], NEVER, np.int64)
    hit = box_iou(g, p) >= iou  # (G, P)
    return np.where(hit.any(axis=1), hit.argmax(axis=1), NEVER).astype(np.int64)


def first_hits(gt: np.ndarray, proposals: np.ndarray, ious=AR_IOUS) -> np.ndarray:
    """:func:`first_hit` at each IoU threshold of ``ious``, from one IoU matrix: int64 (len(ious), G)."""
    g = np.asarray(gt, np.float32).reshape(-1, 4)
    p = np.asarray(proposals, np.float32).reshape(-1, 4)
    out = np.full((len(ious), g.shape[0]), NEVER, np.int64)
    if g.shape[0] == 0 or p.shape[0] == 0:
        return out
    iou = box_iou(g, p)  # (G, P)
    for i, t in enumerate(ious):
        hit = iou >= t
        out[i] = np.where(hit.any(axis=1), hit.argmax(axis=1), NEVER)
    return out


def average_recall(ranks: np.ndarray, ks) -> np.ndarray:
    """Mean over the IoU thresholds (rows of ``ranks``, from :func:`first_hits`) of the recall at each
    k: AR@k. (len(ks),); NaN without boxes."""
    r = np.asarray(ranks, np.int64)
    if r.ndim != 2 or r.shape[1] == 0:
        return np.full(len(ks), np.nan)
    return np.mean([recall_at_k(row, ks) for row in r], axis=0)


def recall_at_k(ranks: np.ndarray, ks) -> np.ndarray:
    """Fraction of boxes whose first hit is within the first k proposals, for each k. (len(ks),)"""
    r = np.asarray(ranks, np.int64)
    if r.size == 0:
        return np.full(len(ks), np.nan)
    return np.array([(r < k).mean() for k in ks], np.float64)


def hit_scores(gt: np.ndarray, boxes: np.ndarray, scores: np.ndarray, iou: float = 0.5) -> np.ndarray:
    """Per gt box the best score among proposals with IoU >= ``iou`` (-inf if none): a box is recalled
    at threshold T exactly when this is >= T. (G,)"""
    g = np.asarray(gt, np.float32).reshape(-1, 4)
    if g.shape[0] == 0:
        return np.zeros(0, np.float64)
    if len(scores) == 0:
        return np.full(g.shape[0], -np.inf)
    hit = box_iou(g, boxes) >= iou  # (G, P)
    s = np.where(hit, np.asarray(scores, np.float64)[None, :], -np.inf)
    return s.max(axis=1)


def threshold_curve(
    hits: np.ndarray, frame_scores: list[np.ndarray], thresholds
) -> tuple[np.ndarray, np.ndarray]:
    """Recall and mean proposals per frame when keeping proposals with score >= T, for each T."""
    h = np.asarray(hits, np.float64)
    recall = np.array([(h >= t).mean() if h.size else np.nan for t in thresholds])
    counts = np.array(
        [np.mean([(s >= t).sum() for s in frame_scores]) if frame_scores else 0.0 for t in thresholds]
    )
    return recall, counts


def log_ks(kmax: int = 1000, n: int = 40) -> np.ndarray:
    """Log-spaced proposal counts 1..kmax (unique integers)."""
    return np.unique(np.round(np.logspace(0, np.log10(kmax), n)).astype(np.int64))


def proposals_needed(ks: np.ndarray, recall: np.ndarray, frac: float = 1.0) -> int:
    """Smallest k reaching ``frac`` of the best recall over ``ks``."""
    best = np.nanmax(recall)
    return int(ks[np.argmax(recall >= frac * best - 1e-12)])
