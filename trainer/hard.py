"""Online hard-cell mining for ``--input frames`` (OHEM): besides the paper's sampled cells, train the
cells the current network gets most wrong.

The paper's sampling shows the network the positives and 10 random negatives per frame. Random
negatives are almost all empty water, so the windows that win the ranking at 10 proposals are seldom
trained: bright clutter, walls' neighbours and near misses (IoU 0.2-0.5 beside an object). Here the
backbone's feature map of every level, already computed for the sampled cells, is also run through
the head for *every* cell without gradient; each cell's squared error against its eq.-2 target
vector ranks it, and the ``n`` worst cells not already sampled join the frame's loss with their true
targets. The extra cost is one forward of the head per level, no extra backbone pass.
"""

from __future__ import annotations

import numpy as np
import torch

from .targets import EPS, objectness


def target_maps(per_level_iou: list[np.ndarray], eps: float = EPS) -> list[np.ndarray]:
    """Eq.-2 objectness of every window: per level float32 ``(K, rows, cols)`` from the IoU arrays of
    :func:`trainer.targets.frame_ious` ``(K, rows, cols, G)``."""
    out = []
    for iou in per_level_iou:
        best = iou.max(-1) if iou.shape[-1] else np.zeros(iou.shape[:3], np.float32)  # (K, rows, cols)
        out.append(objectness(best, eps))
    return out


def dense_head_logits(model: torch.nn.Module, z: torch.Tensor) -> torch.Tensor:
    """Logits of every cell from a level's feature map ``z`` (1, C, Hf, Wf): (K, R, C) with R = Hf-23."""
    if hasattr(model, "head_maps"):  # FastObjectness: its head's convolutions, ReLU, Conv(K, 1x1)
        return model.head_maps(z)[0]  # (K, R, C)
    raise ValueError("hard-cell mining needs --arch fast")


def hard_cells(model, feats: dict[int, torch.Tensor], targets: list[np.ndarray], taken, n: int):
    """The ``n`` cells with the largest squared error over all levels, excluding ``taken`` (a set of
    (level, row, col)). ``feats[level]`` is that level's feature map (1, C, Hf, Wf) (gradient is not
    used). Returns (level, row, col) int64 arrays and float32 ``(n, K)`` targets."""
    if n <= 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64), None
    errs, where = [], []
    taken_at = np.asarray(sorted(taken), np.int64).reshape(-1, 3)  # (T, 3)
    with torch.no_grad():
        for lv, z in feats.items():
            t = targets[lv]
            if t.size == 0:  # no cells on this level (a frame smaller than its windows)
                continue
            p = torch.sigmoid(dense_head_logits(model, z.detach())).numpy()  # (K, R, C)
            if p.shape != t.shape:
                raise ValueError(f"level {lv}: head map {p.shape} vs targets {t.shape}")
            e = ((p - t) ** 2).sum(0)  # (R, C)
            if taken_at.size:
                mine = taken_at[taken_at[:, 0] == lv]  # (m, 3) level, row, col
                e[mine[:, 1], mine[:, 2]] = -1.0
            errs.append(e.reshape(-1))  # (R*C,)
            where.append(np.full(e.size, lv, np.int64))
    if not errs:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64), None
    e_all, lv_all = np.concatenate(errs), np.concatenate(where)
    m = min(n, int((e_all >= 0).sum()))
    if m == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64), None
    top = np.argpartition(-e_all, m - 1)[:m]
    lv_sel = lv_all[top]
    offsets = {int(lv): int(np.flatnonzero(lv_all == lv)[0]) for lv in np.unique(lv_all)}
    rows, cols, tg = [], [], []
    for i, lv in zip(top, lv_sel):
        cols_l = targets[lv].shape[2]
        r, c = divmod(int(i) - offsets[int(lv)], cols_l)
        rows.append(r)
        cols.append(c)
        tg.append(targets[lv][:, r, c])
    return lv_sel.astype(np.int64), np.asarray(rows, np.int64), np.asarray(cols, np.int64), np.stack(tg)
