"""Selective Search baseline (Uijlings et al. 2013) via OpenCV's ``ximgproc.segmentation``.

The gray frame is replicated to 3 channels and given to
``cv2.ximgproc.segmentation.createSelectiveSearchSegmentation`` in Fast or Quality mode. OpenCV returns the
boxes of every strategy's hierarchy sorted by its own rank (hierarchy level times a random number, as in
Uijlings et al.), which we keep as the ranking: box ``i`` of ``N`` gets score ``1 - i / N``. That rank
draws on C's ``rand()``; ``propose`` seeds it with ``seed`` through libc's ``srand`` (via ctypes)
so that a frame always gives the same order; where that is not possible the order may vary between calls.
C's ``rand()`` is one stream per process, so seeding and ``process()`` run under a lock: two threads
running Selective Search at once would otherwise interleave their draws. Other libraries loaded in the
same process may draw from that stream too (seen with torch and onnxruntime loaded: 2-3 of 40 calls
ranked the same boxes differently), so the ranking is repeatable only where nothing else uses
``rand()``; the set of boxes is always the same.
``scale`` (default 1.0 for both modes: 320 x 480 takes ~0.6 s Fast and ~2 s Quality on one thread) shrinks
the frame before segmenting, boxes are mapped back by ``1 / scale``.
"""

from __future__ import annotations

import ctypes
import threading

import numpy as np

from .common import as_gray, empty, finish, import_cv2


def _libc():
    """The process's own symbols (dlopen(NULL)): the ``srand`` there is the one OpenCV's ``rand`` uses."""
    try:
        return ctypes.CDLL(None)
    except OSError:  # pragma: no cover - platforms without dlopen(NULL)
        return None


_LIBC = _libc()
# C's rand() is one stream for the whole process: seeding and OpenCV's draws must not interleave with
# another thread's Selective Search, so both happen under this lock.
_RAND_LOCK = threading.Lock()


def seed_c_rand(seed: int) -> bool:
    """Seed C's ``rand()`` (used by OpenCV's Selective Search ranking); False where it cannot be done."""
    srand = getattr(_LIBC, "srand", None)
    if srand is None:  # pragma: no cover - non-glibc platforms
        return False
    srand(ctypes.c_uint(int(seed) & 0xFFFFFFFF))
    return True


class SelectiveSearch:
    def __init__(
        self, mode: str = "fast", scale: float = 1.0, max_boxes: int | None = None, seed: int | None = 0
    ) -> None:
        if mode not in ("fast", "quality"):
            raise ValueError(f"Selective Search mode must be 'fast' or 'quality', got {mode!r}")
        if not 0 < scale <= 4:
            raise ValueError(f"scale must be in (0, 4], got {scale}")
        self._cv2 = import_cv2(1)
        self.mode, self.scale, self.max_boxes, self.seed = mode, float(scale), max_boxes, seed
        self.name = f"ss-{mode}"

    def propose(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cv2 = self._cv2
        gray = as_gray(image)
        height, width = gray.shape
        small = gray
        if self.scale != 1.0:
            size = (max(1, round(width * self.scale)), max(1, round(height * self.scale)))
            interp = cv2.INTER_AREA if self.scale < 1 else cv2.INTER_LINEAR
            small = cv2.resize(gray, size, interpolation=interp)
        if min(small.shape) < 2:
            return empty()
        ss = cv2.ximgproc.segmentation.createSelectiveSearchSegmentation()
        ss.setBaseImage(cv2.cvtColor(small, cv2.COLOR_GRAY2BGR))
        if self.mode == "fast":
            ss.switchToSelectiveSearchFast()
        else:
            ss.switchToSelectiveSearchQuality()
        with _RAND_LOCK:
            if self.seed is not None:
                seed_c_rand(self.seed)
            rects = np.asarray(ss.process(), np.float32).reshape(-1, 4)
        n = rects.shape[0]
        if n == 0:
            return empty()
        fx, fy = small.shape[1] / width, small.shape[0] / height
        boxes = np.concatenate([rects[:, :2], rects[:, :2] + rects[:, 2:]], axis=1)  # xywh -> xyxy
        boxes /= np.array([fx, fy, fx, fy], np.float32)
        scores = 1.0 - np.arange(n, dtype=np.float32) / np.float32(n)
        return finish(boxes, scores, height, width, self.max_boxes)
