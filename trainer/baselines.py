"""Proposal baselines the objectness CNN is compared with, behind one interface.

Every baseline has a ``name`` and ``propose(image) -> (boxes, scores)``: float32 ``(N, 4)`` xyxy pixels
inside the frame and float32 ``(N,)`` scores, ranked best first (see baselines_common.py). OpenCV is
imported in the constructors, never at import time, and runs on one thread (``cv2.setNumThreads(1)``).

- ``template``: template matching, max normalised cross-correlation with T = 100 training patches
  (baselines_template.py);
- ``edgeboxes``: EdgeBoxes on a Sobel edge map standing in for Structured Edges (baselines_edgeboxes.py);
- ``ss-fast`` / ``ss-quality``: OpenCV's Selective Search (below).

Selective Search: the gray frame is replicated to 3 channels and given to
``cv2.ximgproc.segmentation.createSelectiveSearchSegmentation`` in Fast or Quality mode. OpenCV returns the
boxes of every strategy's hierarchy sorted by its own rank (hierarchy level times a random number, as in
Uijlings et al.), which we keep as the ranking: box ``i`` of ``N`` gets score ``1 - i / N``. That rank
draws on C's ``rand()``; ``propose`` seeds it with ``seed`` through libc's ``srand`` (glibc, via ctypes)
so that a frame always gives the same order; where that is not possible the order may vary between calls.
``scale`` (default 1.0 for both modes: 320 x 480 takes ~0.6 s Fast and ~2 s Quality on one thread) shrinks
the frame before segmenting, boxes are mapped back by ``1 / scale``.
"""

from __future__ import annotations

import ctypes
import ctypes.util

import numpy as np

from .baselines_common import ProposalMethod, as_gray, empty, finish, import_cv2
from .baselines_edgeboxes import EdgeBoxes
from .baselines_template import TemplateMatching, grid_shapes

__all__ = [
    "BASELINES",
    "EdgeBoxes",
    "ProposalMethod",
    "SelectiveSearch",
    "TemplateMatching",
    "grid_shapes",
    "make_baseline",
]

BASELINES = ("template", "edgeboxes", "ss-fast", "ss-quality")


def _seed_c_rand(seed: int) -> bool:
    """Seed C's ``rand()`` (used by OpenCV's Selective Search ranking); False where it cannot be done."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None)
        libc.srand(ctypes.c_uint(int(seed) & 0xFFFFFFFF))
        return True
    except (OSError, AttributeError):  # pragma: no cover - non-glibc platforms
        return False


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
        if self.seed is not None:
            _seed_c_rand(self.seed)
        rects = np.asarray(ss.process(), np.float32).reshape(-1, 4)
        n = rects.shape[0]
        if n == 0:
            return empty()
        fx, fy = small.shape[1] / width, small.shape[0] / height
        boxes = np.concatenate([rects[:, :2], rects[:, :2] + rects[:, 2:]], axis=1)  # xywh -> xyxy
        boxes /= np.array([fx, fy, fx, fy], np.float32)
        scores = 1.0 - np.arange(n, dtype=np.float32) / np.float32(n)
        return finish(boxes, scores, height, width, self.max_boxes)


def make_baseline(name: str, train_samples=None, **kw) -> ProposalMethod:
    """Build a baseline by name (one of ``BASELINES``).

    ``template`` needs ``train_samples`` (a list of trainer.data.Sample) unless ``templates=`` is given;
    ``count`` (default 100) and ``seed`` (default 0) go to ``TemplateMatching.fit``, every other keyword
    to the constructor.
    """
    if name == "template":
        count, seed = kw.pop("count", 100), kw.pop("seed", 0)
        method = TemplateMatching(**kw)
        if "templates" not in kw:
            if not train_samples:
                raise ValueError("the template baseline needs train_samples (or templates=)")
            method.fit(train_samples, count=count, seed=seed)
        return method
    if name == "edgeboxes":
        return EdgeBoxes(**kw)
    if name in ("ss-fast", "ss-quality"):
        return SelectiveSearch(mode=name[3:], **kw)
    raise ValueError(f"unknown baseline {name!r}; choose from {', '.join(BASELINES)}")
