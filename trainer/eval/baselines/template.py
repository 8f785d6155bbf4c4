"""Template matching baseline: pseudo-objectness as the best normalised cross-correlation with T templates.

As in the objectness paper's baseline, ``fit`` picks ``count`` (T = 100) positive patches at random (seeded,
uniformly over every ground-truth box of the training frames, any class), crops each box and resizes it to
one fixed ``template_size`` x ``template_size`` template (24 x 24 by default, whatever the box's aspect).
Near-constant crops (std < 1 grey level after resizing) are skipped: they would match blank areas perfectly.

Sliding windows: a fixed set of window shapes ``(w, h)`` in frame pixels (default: sizes 24 .. 272 in steps
of sqrt(2), ``w * h = size**2``, aspects ``w / h`` in 1/4, 1/2, 1, 2, 4: 40 shapes, covering ~99% of the
training boxes at IoU >= 0.5). For each shape the frame is resized by ``(t / w, t / h)`` (area averaging when
shrinking, bilinear when enlarging) so that the window becomes exactly the template size, and
``cv2.matchTemplate(..., TM_CCOEFF_NORMED)`` scores every position against every template at that one
scale. A window's score is the maximum over the templates, in [-1, 1]; windows are kept on a grid of
stride ``max(min_stride, stride_frac * w)`` by ``max(min_stride, stride_frac * h)`` frame pixels (default
1/6 of the window side, at least 2 px). ``propose`` returns every window ranked by score (optionally
thinned by NMS or truncated); the harness then thresholds or takes the top k.

Cost (one thread, 320 x 480 frame, 100 templates, default shapes): see benchmarks/baselines_speed.py;
about 2 s per frame, dominated by the smallest sizes (the frame is enlarged for windows below the template
size, so none are used by default). ``count``, ``template_size``, ``sizes``/``aspects`` or explicit ``shapes``
and the strides trade accuracy for time.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import numpy as np

from ....runtime.boxes import as_boxes, nms
from ...errors import DataError
from .common import as_gray, empty, finish, import_cv2

DEFAULT_SIZES = (24, 34, 48, 68, 96, 136, 192, 272)
DEFAULT_ASPECTS = (0.25, 0.5, 1.0, 2.0, 4.0)


def grid_shapes(sizes: Iterable[float], aspects: Iterable[float]) -> tuple[tuple[float, float], ...]:
    """Window shapes ``(w, h)`` of every size x aspect (``w / h``), with ``w * h = size**2``."""
    return tuple((s * math.sqrt(a), s / math.sqrt(a)) for s in sizes for a in aspects)


class TemplateMatching:
    name = "template"

    def __init__(
        self,
        template_size: int = 24,
        sizes: Sequence[float] = DEFAULT_SIZES,
        aspects: Sequence[float] = DEFAULT_ASPECTS,
        shapes: Sequence[tuple[float, float]] | None = None,
        stride_frac: float = 1 / 6,
        min_stride: float = 2.0,
        nms_iou: float | None = None,
        max_boxes: int | None = None,
        templates: np.ndarray | None = None,
    ) -> None:
        self._cv2 = import_cv2(1)
        if template_size < 4:
            raise ValueError(f"template_size must be >= 4, got {template_size}")
        if stride_frac <= 0 or min_stride <= 0:
            raise ValueError("stride_frac and min_stride must be positive")
        self.template_size = int(template_size)
        shapes = grid_shapes(sizes, aspects) if shapes is None else shapes
        self.shapes = tuple((float(w), float(h)) for w, h in shapes)
        if not self.shapes or any(w <= 0 or h <= 0 for w, h in self.shapes):
            raise ValueError(f"window shapes must be positive and non-empty, got {self.shapes}")
        self.stride_frac = float(stride_frac)
        self.min_stride = float(min_stride)
        self.nms_iou = nms_iou
        self.max_boxes = max_boxes
        self.templates = np.zeros((0, self.template_size, self.template_size), np.uint8)
        if templates is not None:
            self.set_templates(templates)

    # -- templates ------------------------------------------------------------------------------
    def set_templates(self, templates: np.ndarray) -> TemplateMatching:
        t = np.asarray(templates)
        ts = self.template_size
        if t.ndim != 3 or t.shape[1:] != (ts, ts):
            raise ValueError(f"templates must have shape (T, {ts}, {ts}), got {t.shape}")
        self.templates = np.ascontiguousarray(np.clip(t, 0, 255).astype(np.uint8))
        return self

    def patch(self, image: np.ndarray, box) -> np.ndarray | None:
        """The box cropped (integer-aligned, clipped) and resized to the template size; None if degenerate."""
        cv2 = self._cv2
        h, w = image.shape
        x1, y1, x2, y2 = (float(v) for v in box)
        c1, r1 = max(0, int(math.floor(x1))), max(0, int(math.floor(y1)))
        c2, r2 = min(w, int(math.ceil(x2))), min(h, int(math.ceil(y2)))
        if c2 - c1 < 2 or r2 - r1 < 2:
            return None
        crop = image[r1:r2, c1:c2]
        ts = self.template_size
        interp = cv2.INTER_AREA if (c2 - c1 >= ts and r2 - r1 >= ts) else cv2.INTER_LINEAR
        return cv2.resize(crop, (ts, ts), interpolation=interp)

    def fit(self, samples, count: int = 100, seed: int = 0) -> TemplateMatching:
        """Pick ``count`` positive templates at random among the ground-truth boxes of ``samples``."""
        pool = [(i, k) for i, s in enumerate(samples) for k in range(len(s.boxes))]
        order = np.random.default_rng(seed).permutation(len(pool))
        picked = []
        for j in order:
            if len(picked) >= count:
                break
            i, k = pool[j]
            p = self.patch(as_gray(samples[i].image), samples[i].boxes[k])
            if p is not None and float(p.std()) >= 1.0:
                picked.append(p)
        if not picked:
            raise DataError(
                "no usable ground-truth box to make a template from (every box is too small or blank)"
            )
        return self.set_templates(np.stack(picked))

    # -- scoring --------------------------------------------------------------------------------
    def _check(self) -> None:
        if self.templates.shape[0] == 0:
            raise RuntimeError("TemplateMatching has no templates: call fit(samples) or pass templates=")

    def score_boxes(self, image: np.ndarray, boxes) -> np.ndarray:
        """Pseudo-objectness of arbitrary windows: max normalised cross-correlation, float32 ``(N,)``."""
        self._check()
        gray = as_gray(image)
        b = as_boxes(boxes)
        t = self.templates.reshape(len(self.templates), -1).astype(np.float32)
        t -= t.mean(axis=1, keepdims=True)
        t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-6)
        out = np.zeros(b.shape[0], np.float32)
        for n, box in enumerate(b):
            p = self.patch(gray, box)
            if p is None:
                continue
            v = p.reshape(-1).astype(np.float32)
            v -= v.mean()
            norm = float(np.linalg.norm(v))
            out[n] = float((t @ v).max()) / norm if norm > 1e-3 else 0.0
        return out

    def propose(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self._check()
        cv2 = self._cv2
        gray = as_gray(image)
        height, width = gray.shape
        ts = self.template_size
        all_boxes, all_scores = [], []
        for w, h in self.shapes:
            fx, fy = ts / w, ts / h
            rw, rh = int(round(width * fx)), int(round(height * fy))
            if rw < ts or rh < ts:
                continue  # the window does not fit in the frame
            interp = cv2.INTER_AREA if max(fx, fy) <= 1.0 else cv2.INTER_LINEAR
            frame = cv2.resize(gray, (rw, rh), interpolation=interp)
            best = None
            for tpl in self.templates:
                m = cv2.matchTemplate(frame, tpl, cv2.TM_CCOEFF_NORMED)
                best = m if best is None else np.maximum(best, m, out=best)
            step_x = max(1, int(round(max(self.min_stride, self.stride_frac * w) * fx)))
            step_y = max(1, int(round(max(self.min_stride, self.stride_frac * h) * fy)))
            cols = np.arange(0, best.shape[1], step_x, dtype=np.float32)
            rows = np.arange(0, best.shape[0], step_y, dtype=np.float32)
            yy, xx = np.meshgrid(rows, cols, indexing="ij")
            x1, y1 = (xx / fx).ravel(), (yy / fy).ravel()
            all_boxes.append(np.stack([x1, y1, x1 + w, y1 + h], axis=1))
            all_scores.append(best[::step_y, ::step_x].ravel())
        if not all_boxes:
            return empty()
        scores = np.nan_to_num(np.concatenate(all_scores), nan=-1.0).clip(-1.0, 1.0)
        boxes, scores = finish(np.concatenate(all_boxes), scores, height, width)
        if self.nms_iou is not None:
            keep = nms(boxes, scores, self.nms_iou, self.max_boxes)
            return boxes[keep], scores[keep]
        if self.max_boxes is not None:
            return boxes[: self.max_boxes], scores[: self.max_boxes]
        return boxes, scores
