"""The box convention, stated once.

Internally every box is float32 ``(N, 4)`` ``[x1, y1, x2, y2]`` in pixels of the frame, x to the right,
y down; a box covers ``x1 <= x < x2``. External JSON results use COCO ``[x, y, w, h]`` (see
:func:`xyxy_to_xywh`). Functions here accept empty inputs and return empty outputs of the right shape.
"""

from __future__ import annotations

import numpy as np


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


def nms(boxes, scores, iou: float, max_output: int | None = None) -> np.ndarray:
    """Greedy non-maximum suppression.

    Returns int64 indices of the kept boxes, sorted by decreasing score (ties: lower index first). A box
    is suppressed when its IoU with an already kept, higher-scoring box is strictly greater than ``iou``.
    ``max_output`` stops after that many boxes are kept (same result as truncating the full output).
    """
    b = as_boxes(boxes)
    s = np.asarray(scores, dtype=np.float32).reshape(-1)
    if s.shape[0] != b.shape[0]:
        raise ValueError(f"{b.shape[0]} boxes but {s.shape[0]} scores")
    if not 0.0 <= iou <= 1.0:
        raise ValueError(f"NMS IoU threshold must be in [0, 1], got {iou}")
    limit = b.shape[0] if max_output is None else int(max_output)
    if b.shape[0] == 0 or limit <= 0:
        return np.zeros(0, np.int64)
    order = np.argsort(-s, kind="stable")
    x1, y1, x2, y2 = (np.ascontiguousarray(b[order, k]) for k in range(4))
    area = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    alive = np.ones(order.shape[0], bool)
    keep = []
    i = 0
    n = order.shape[0]
    while i < n and len(keep) < limit:
        keep.append(i)
        rest = slice(i + 1, n)
        iw = np.minimum(x2[i], x2[rest]) - np.maximum(x1[i], x1[rest])
        ih = np.minimum(y2[i], y2[rest]) - np.maximum(y1[i], y1[rest])
        inter = np.clip(iw, 0, None) * np.clip(ih, 0, None)
        union = area[i] + area[rest] - inter
        with np.errstate(divide="ignore", invalid="ignore"):
            over = np.where(union > 0, inter / union, 0.0) > iou
        alive[rest] &= ~over
        nxt = np.flatnonzero(alive[i + 1 :])
        if nxt.size == 0:
            break
        i = i + 1 + int(nxt[0])
    return order[np.asarray(keep, np.int64)].astype(np.int64)


def xyxy_to_xywh(boxes) -> np.ndarray:
    b = as_boxes(boxes).copy()
    b[:, 2:] -= b[:, :2]
    return b


def xywh_to_xyxy(boxes) -> np.ndarray:
    b = as_boxes(boxes).copy()
    b[:, 2:] += b[:, :2]
    return b
