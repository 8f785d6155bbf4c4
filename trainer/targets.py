"""Training targets, as in the paper: objectness from IoU, positives and negatives per frame.

Target objectness of a window with best IoU ``u`` against the ground truth (eps = 0.2)::

    1        if u >= 1 - eps
    u        if eps < u < 1 - eps
    0        if u <= eps

A *cell* (one network input patch) scores ``K`` windows, one per shape, so its target is a K-vector.
Positives: for each ground-truth box the cell holding its best-IoU window, and every cell holding a
window with IoU >= 0.5. Negatives: ``num_negatives`` random cells whose windows all have IoU <= eps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..runtime.boxes import box_iou
from ..runtime.windows import WindowConfig

EPS = 0.2


def objectness(iou, eps: float = EPS) -> np.ndarray:
    """Map IoU to target objectness (the paper's eq. 2)."""
    if not 0.0 <= eps < 0.5:
        raise ValueError(f"eps must be in [0, 0.5), got {eps}")
    u = np.asarray(iou, dtype=np.float32)
    out = np.where(u >= 1.0 - eps, 1.0, u)
    return np.where(u <= eps, 0.0, out).astype(np.float32)


@dataclass(frozen=True)
class Cells:
    """Sampled cells of one frame: where they are and what the network should answer."""

    level: np.ndarray  # (M,) int64 pyramid level
    row: np.ndarray  # (M,) int64 map row
    col: np.ndarray  # (M,) int64 map column
    target: np.ndarray  # (M, K) float32 objectness per window shape
    positive: np.ndarray  # (M,) bool


def frame_ious(boxes: np.ndarray, height: int, width: int, cfg: WindowConfig) -> list[np.ndarray]:
    """Per level, the IoU of each window with each box: float32 ``(K, rows, cols, G)``."""
    out = []
    for level in range(len(cfg.scales)):
        rows, cols = cfg.map_size(height, width, level)
        win = cfg.level_windows(rows, cols, level, clip_to=(height, width))  # (K, rows, cols, 4)
        if boxes.shape[0] == 0 or rows * cols == 0:
            out.append(np.zeros((cfg.num_shapes, rows, cols, boxes.shape[0]), np.float32))
            continue
        iou = box_iou(win.reshape(-1, 4), boxes)  # (K*rows*cols, G)
        out.append(iou.reshape(cfg.num_shapes, rows, cols, -1))  # (K, rows, cols, G)
    return out


def sample_cells(
    boxes: np.ndarray,
    height: int,
    width: int,
    cfg: WindowConfig,
    rng: np.random.Generator,
    num_negatives: int = 10,
    max_positives: int | None = None,
    eps: float = EPS,
    pos_iou: float = 0.5,
    per_level: list[np.ndarray] | None = None,
) -> Cells:
    """Positive and negative cells of one frame by the paper's rules.

    ``max_positives`` caps the cells drawn from the IoU >= ``pos_iou`` pool (the best cell of every
    box is always kept); None keeps them all. ``per_level``: the frame's :func:`frame_ious`, if already
    computed.
    """
    if per_level is None:
        per_level = frame_ious(boxes, height, width, cfg)
    levels, rows_, cols_, targets, positive = [], [], [], [], []
    best_keys = set()
    if boxes.shape[0]:
        # The best window of each box over all levels, shapes and cells.
        best_val = np.full(boxes.shape[0], -1.0)
        best_at = [None] * boxes.shape[0]
        for lv, iou in enumerate(per_level):
            if iou.shape[1] * iou.shape[2] == 0:
                continue
            flat = iou.reshape(-1, iou.shape[-1])  # (K*rows*cols, G)
            arg = flat.argmax(0)
            for g in range(boxes.shape[0]):
                if flat[arg[g], g] > best_val[g]:
                    _, r, c = np.unravel_index(arg[g], iou.shape[:3])
                    best_val[g], best_at[g] = flat[arg[g], g], (lv, int(r), int(c))
        best_keys = {b for b in best_at if b is not None}
    pool, neg_pool = [], []
    for lv, iou in enumerate(per_level):
        if iou.shape[1] * iou.shape[2] == 0:
            continue
        cell_max = (
            iou.max(axis=(0, 3)) if iou.shape[3] else np.zeros(iou.shape[1:3], np.float32)
        )  # (rows, cols)
        for r, c in zip(*np.nonzero(cell_max >= pos_iou)):
            if (lv, int(r), int(c)) not in best_keys:
                pool.append((lv, int(r), int(c)))
        nr, nc = np.nonzero(cell_max <= eps)
        neg_pool.append(np.stack([np.full(nr.shape, lv), nr, nc], 1))
    if max_positives is not None and len(pool) > max_positives:
        pick = rng.choice(len(pool), size=max_positives, replace=False)
        pool = [pool[i] for i in sorted(pick)]
    pos = sorted(best_keys) + pool
    negs = np.concatenate(neg_pool) if neg_pool else np.zeros((0, 3), np.int64)
    if negs.shape[0]:
        take = rng.choice(negs.shape[0], size=min(num_negatives, negs.shape[0]), replace=False)
        negs = negs[np.sort(take)]
    for keys, is_pos in ((pos, True), ([tuple(map(int, n)) for n in negs], False)):
        for lv, r, c in keys:
            iou = per_level[lv]
            best = iou[:, r, c].max(-1) if iou.shape[3] else np.zeros(iou.shape[0], np.float32)  # (K,)
            levels.append(lv)
            rows_.append(r)
            cols_.append(c)
            targets.append(objectness(best, eps))
            positive.append(is_pos)
    k = cfg.num_shapes
    return Cells(
        level=np.asarray(levels, np.int64),
        row=np.asarray(rows_, np.int64),
        col=np.asarray(cols_, np.int64),
        target=np.asarray(targets, np.float32).reshape(-1, k),
        positive=np.asarray(positive, bool),
    )
