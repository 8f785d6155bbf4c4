"""Fixed-size crops of boxes, in numpy: what the rescoring stage sees of each proposal
(its other inputs: runtime/contract.py :func:`~.contract.rescore_extras`).

A crop is the box grown by ``context`` about its centre (so the network sees the object's edges and
some of what surrounds it), resampled to ``size x size`` by averaging a 2x2 grid of nearest pixels
per output pixel. Pixels outside the frame read as 0, like the pyramid's zero padding.
"""

from __future__ import annotations

import numpy as np


def crop_boxes(image: np.ndarray, boxes: np.ndarray, size: int = 24, context: float = 1.5) -> np.ndarray:
    """``image`` (H, W), ``boxes`` (N, 4) xyxy pixels -> float32 (N, size, size) in raw pixel units."""
    return crop_canvas(padded_canvas(image), boxes, size, context)


def padded_canvas(image: np.ndarray) -> np.ndarray:
    """The frame as float32 with one zero row and column past its end, where out-of-frame samples
    point: (H + 1, W + 1). Build it once per frame for several :func:`crop_canvas` calls."""
    if image.ndim != 2:
        raise ValueError(f"image must be 2-D (H, W), got shape {image.shape}")
    h, w = image.shape
    canvas = np.zeros((h + 1, w + 1), np.float32)
    canvas[:h, :w] = image
    return canvas


def crop_canvas(canvas: np.ndarray, boxes: np.ndarray, size: int = 24, context: float = 1.5) -> np.ndarray:
    """:func:`crop_boxes` from a :func:`padded_canvas`: float32 (N, size, size)."""
    if size < 1 or context <= 0:
        raise ValueError(f"size must be >= 1 and context > 0, got {size} and {context}")
    b = np.asarray(boxes, np.float32).reshape(-1, 4)
    if b.shape[0] == 0:
        return np.zeros((0, size, size), np.float32)
    h, w = canvas.shape[0] - 1, canvas.shape[1] - 1
    cx, cy = (b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2
    bw = np.maximum(b[:, 2] - b[:, 0], 1.0) * context
    bh = np.maximum(b[:, 3] - b[:, 1], 1.0) * context
    t = (np.arange(2 * size, dtype=np.float32) + 0.5) / (2 * size)  # (2S,) sample positions in [0, 1)
    xs = np.floor(cx[:, None] - bw[:, None] / 2 + t[None] * bw[:, None]).astype(np.int64)  # (N, 2S)
    ys = np.floor(cy[:, None] - bh[:, None] / 2 + t[None] * bh[:, None]).astype(np.int64)  # (N, 2S)
    xs = np.where((xs < 0) | (xs >= w), w, xs)
    ys = np.where((ys < 0) | (ys >= h), h, ys)
    flat = (ys * (w + 1))[:, :, None] + xs[:, None, :]  # (N, 2S, 2S) indices into the canvas
    fine = np.take(canvas.ravel(), flat)  # (N, 2S, 2S)
    # 2x2 means by strided sums (far faster than a reshape-mean over two axes)
    return (fine[:, 0::2, 0::2] + fine[:, 1::2, 0::2] + fine[:, 0::2, 1::2] + fine[:, 1::2, 1::2]) * 0.25
