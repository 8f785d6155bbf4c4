"""The box convention, stated once (and the one box-delta encoding, :func:`encode_deltas`).

Internally every box is float32 ``(N, 4)`` ``[x1, y1, x2, y2]`` in pixels of the frame, x to the right,
y down; a box covers ``x1 <= x < x2``. External JSON results use COCO ``[x, y, w, h]`` (see
:func:`xyxy_to_xywh`). Functions here accept empty inputs and return empty outputs of the right shape.
"""

from __future__ import annotations

import numpy as np

from .contract import DELTA_SCALE, MAX_LOG_SCALE


def as_boxes(boxes) -> np.ndarray:
    """Return ``boxes`` as a C-contiguous float32 ``(N, 4)`` array, raising ValueError otherwise."""
    arr = np.asarray(boxes, dtype=np.float32)
    if arr.size == 0:
        return np.zeros((0, 4), np.float32)
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise ValueError(f"boxes must have shape (N, 4), got {arr.shape}")
    return np.ascontiguousarray(arr)


def box_area(boxes) -> np.ndarray:
    b = as_boxes(boxes)
    return np.clip(b[:, 2] - b[:, 0], 0, None) * np.clip(b[:, 3] - b[:, 1], 0, None)


def box_iou(a, b) -> np.ndarray:
    """Intersection over union of every box in ``a`` with every box in ``b``: float32 ``(N, M)``."""
    a = as_boxes(a)
    b = as_boxes(b)
    ix1 = np.maximum(a[:, None, 0], b[None, :, 0])
    iy1 = np.maximum(a[:, None, 1], b[None, :, 1])
    ix2 = np.minimum(a[:, None, 2], b[None, :, 2])
    iy2 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(ix2 - ix1, 0, None) * np.clip(iy2 - iy1, 0, None)  # (N, M)
    union = box_area(a)[:, None] + box_area(b)[None, :] - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        iou = np.where(union > 0, inter / union, 0.0)
    return iou.astype(np.float32)


def nms(boxes, scores, iou: float, max_output: int | None = None, block: int = 256) -> np.ndarray:
    """Greedy non-maximum suppression.

    Returns int64 indices of the kept boxes, sorted by decreasing score (ties: lower index first). A box
    is suppressed when its IoU with an already kept, higher-scoring box is strictly greater than ``iou``.
    ``max_output`` stops after that many boxes are kept (same result as truncating the full output).

    Vectorised by blocks of ``block`` boxes in score order: a block is first cut by every box kept so
    far, then greedy NMS inside the block is solved exactly by the Cluster-NMS fixed point (keep_j =
    no kept i < j suppresses j; iterated from "all kept", it reaches the greedy answer), so the Python
    work is per block, not per box, and stops as soon as ``max_output`` boxes are kept.
    """
    b, s, limit = nms_inputs(boxes, scores, iou, max_output)
    if b.shape[0] == 0 or limit <= 0:
        return np.zeros(0, np.int64)
    kept: list[np.ndarray] = []
    kb, ka, n_kept = np.zeros((0, 4), np.float32), np.zeros(0, np.float32), 0
    for order in _sorted_chunks(s, max(4 * block, 2 * limit)):
        sb = b[order]
        area = np.clip(sb[:, 2] - sb[:, 0], 0, None) * np.clip(sb[:, 3] - sb[:, 1], 0, None)
        for start in range(0, sb.shape[0], block):
            bb, ba = sb[start : start + block], area[start : start + block]
            cand = np.arange(bb.shape[0])
            if n_kept:
                cand = cand[~(_iou_matrix(bb, ba, kb, ka) > iou).any(axis=1)]
            if cand.size == 0:
                continue
            cb, ca = bb[cand], ba[cand]
            over = np.triu(_iou_matrix(cb, ca, cb, ca) > iou, 1)  # (c, c): earlier row suppresses later col
            keep: np.ndarray = np.ones(cand.size, bool)
            while True:
                new = np.asarray(~(over & keep[:, None]).any(axis=0))
                if np.array_equal(new, keep):
                    break
                keep = new
            sel = cand[keep][: limit - n_kept]
            kept.append(order[start + sel])
            kb, ka, n_kept = np.concatenate([kb, bb[sel]]), np.concatenate([ka, ba[sel]]), n_kept + sel.size
            if n_kept >= limit:
                return np.concatenate(kept).astype(np.int64)
    return np.concatenate(kept).astype(np.int64) if kept else np.zeros(0, np.int64)


def nms_inputs(boxes, scores, iou: float, max_output: int | None) -> tuple[np.ndarray, np.ndarray, int]:
    """The checked inputs of an NMS: boxes (N, 4) and scores (N,) float32 C-contiguous and the number of
    boxes to keep at most; ValueError for mismatched lengths or an IoU threshold outside [0, 1]."""
    b = as_boxes(boxes)
    s = np.ascontiguousarray(np.asarray(scores, dtype=np.float32).reshape(-1))
    if s.shape[0] != b.shape[0]:
        raise ValueError(f"{b.shape[0]} boxes but {s.shape[0]} scores")
    if not 0.0 <= iou <= 1.0:
        raise ValueError(f"NMS IoU threshold must be in [0, 1], got {iou}")
    return b, s, b.shape[0] if max_output is None else int(max_output)


def _sorted_chunks(scores: np.ndarray, first: int):
    """Indices of all scores in decreasing order (ties: lower index first), as successive chunks of
    about ``first``, 4x ``first``, ... so that NMS stopping early never sorts the whole array."""
    remaining, m = np.arange(scores.shape[0]), first
    while remaining.size:
        sub = scores[remaining]
        if remaining.size <= m:
            yield remaining[np.argsort(-sub, kind="stable")]
            return
        v = np.partition(sub, sub.size - m)[sub.size - m]  # the m-th largest
        take = sub >= v  # every tie of the boundary value is in this chunk
        idx = remaining[take]  # ascending, so the stable sort breaks ties by index
        yield idx[np.argsort(-sub[take], kind="stable")]
        remaining, m = remaining[~take], 4 * m


def _iou_matrix(a: np.ndarray, area_a: np.ndarray, b: np.ndarray, area_b: np.ndarray) -> np.ndarray:
    iw = np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0])
    ih = np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1])
    inter = np.clip(iw, 0, None) * np.clip(ih, 0, None)
    union = area_a[:, None] + area_b[None, :] - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(union > 0, inter / union, 0.0)


def xyxy_to_xywh(boxes) -> np.ndarray:
    b = as_boxes(boxes).copy()
    b[:, 2:] -= b[:, :2]
    return b


def xywh_to_xyxy(boxes) -> np.ndarray:
    b = as_boxes(boxes).copy()
    b[:, 2:] += b[:, :2]
    return b


def box_anchors(boxes) -> np.ndarray:
    """(N, 4) xyxy -> float32 (4, N) rows cx, cy, w, h, sides at least 1 pixel: what deltas refer to."""
    b = as_boxes(boxes)
    w, h = np.maximum(b[:, 2] - b[:, 0], 1.0), np.maximum(b[:, 3] - b[:, 1], 1.0)
    return np.stack([(b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2, w, h])


def encode_deltas(anchors: np.ndarray, boxes, scale=DELTA_SCALE) -> np.ndarray:
    """Inverse of :func:`decode_deltas` (without clipping): the network targets for ``boxes`` (M, 4)
    xyxy relative to ``anchors`` (4, M) cx, cy, w, h: float32 (4, M)."""
    b = np.asarray(boxes, np.float32).reshape(-1, 4)
    bw, bh = b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]
    bx, by = b[:, 0] + bw / 2, b[:, 1] + bh / 2
    cx, cy, w, h = anchors
    sc = np.asarray(scale, np.float32)[:, None]
    d = np.stack([(bx - cx) / w, (by - cy) / h, np.log(bw / w), np.log(bh / h)])
    return (d / sc).astype(np.float32)


def decode_deltas(
    anchors: np.ndarray,
    deltas: np.ndarray,
    scale,
    frame: tuple[int, int],
    fallback: np.ndarray | None = None,
) -> np.ndarray:
    """Refined boxes: float32 (M, 4) xyxy clipped to ``frame = (H, W)``, from ``anchors`` (4, M) cx, cy,
    w, h and network ``deltas`` (4, M): ``cx' = cx + dx*sx*w``, ``w' = w * exp(dw*sw)`` (log-scale
    clamped to +-MAX_LOG_SCALE), likewise y and h. A refined box that is empty after clipping is replaced
    by its row of ``fallback`` (the unrefined box) when given."""
    cx, cy, w, h = anchors
    sx, sy, sw, sh = (np.float32(v) for v in scale)
    lim = np.float32(MAX_LOG_SCALE)
    nx = cx + deltas[0] * sx * w
    ny = cy + deltas[1] * sy * h
    hw = w * np.exp(np.clip(deltas[2] * sw, -lim, lim)) / 2
    hh = h * np.exp(np.clip(deltas[3] * sh, -lim, lim)) / 2
    out = np.empty((cx.shape[0], 4), np.float32)
    out[:, 0] = np.clip(nx - hw, 0, frame[1])
    out[:, 1] = np.clip(ny - hh, 0, frame[0])
    out[:, 2] = np.clip(nx + hw, 0, frame[1])
    out[:, 3] = np.clip(ny + hh, 0, frame[0])
    if fallback is not None:
        bad = (out[:, 2] - out[:, 0] < 1) | (out[:, 3] - out[:, 1] < 1)
        if bad.any():
            out[bad] = fallback[bad]
    return out
