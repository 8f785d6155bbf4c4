"""What every proposal baseline shares: the interface and the output contract.

A baseline takes one grayscale frame, uint8 ``(H, W)``, and returns ``(boxes, scores)``: float32
``(N, 4)`` xyxy pixels inside the frame (see runtime/boxes.py) and float32 ``(N,)`` scores, ranked best
first (scores non-increasing). A 3-channel frame is accepted and converted to gray. Nothing here imports
OpenCV at import time; each method imports it in its constructor and runs OpenCV on one thread.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from ....runtime.errors import ImageError


@runtime_checkable
class ProposalMethod(Protocol):
    name: str

    def propose(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(boxes (N, 4) float32 xyxy, scores (N,) float32)``, ranked best first."""
        ...


def import_cv2(threads: int = 1):
    """OpenCV, imported on first use, with its thread pool set to ``threads`` (1: single-threaded)."""
    try:
        import cv2
    except ImportError as exc:  # pragma: no cover - the eval/train extras install it
        raise ImportError("the baselines need OpenCV: pip install 'sonar-proposals-tools[eval]'") from exc
    cv2.setNumThreads(int(threads))
    return cv2


def as_gray(image: np.ndarray) -> np.ndarray:
    """A C-contiguous uint8 ``(H, W)`` view of ``image`` (gray, or 3-channel averaged); ImageError otherwise."""
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] in (1, 3):
        img = img[..., 0] if img.shape[2] == 1 else img.mean(axis=2)
    if img.ndim != 2 or img.shape[0] < 1 or img.shape[1] < 1:
        raise ImageError(f"a baseline needs a grayscale (H, W) frame, got shape {img.shape}")
    if img.dtype != np.uint8:
        if not np.issubdtype(img.dtype, np.number):
            raise ImageError(f"a baseline needs a numeric frame, got dtype {img.dtype}")
        img = np.clip(np.nan_to_num(img.astype(np.float64)), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(img)


def empty() -> tuple[np.ndarray, np.ndarray]:
    return np.zeros((0, 4), np.float32), np.zeros(0, np.float32)


def finish(boxes, scores, height: int, width: int, max_boxes: int | None = None):
    """Clip to the frame, drop empty boxes and non-finite scores, rank by score (stable), truncate."""
    b = np.asarray(boxes, np.float32).reshape(-1, 4)
    s = np.asarray(scores, np.float32).reshape(-1)
    if b.shape[0] != s.shape[0]:
        raise ValueError(f"{b.shape[0]} boxes but {s.shape[0]} scores")
    b = np.clip(b, 0, np.array([width, height, width, height], np.float32)).astype(np.float32)
    ok = (b[:, 2] > b[:, 0]) & (b[:, 3] > b[:, 1]) & np.isfinite(s) & np.isfinite(b).all(axis=1)
    b, s = b[ok], s[ok]
    order = np.argsort(-s, kind="stable")
    if max_boxes is not None:
        order = order[: max(0, int(max_boxes))]
    return np.ascontiguousarray(b[order]), np.ascontiguousarray(s[order])
