"""EdgeBoxes baseline (Zitnick & Dollar 2014) via ``cv2.ximgproc.createEdgeBoxes``, on a gradient edge map.

Substitution: EdgeBoxes normally runs on the Structured Edge Detection (random forest) output, whose model
file (``model.yml.gz``) is not available offline. We compute instead, on the grayscale frame:

1. edge magnitude: Gaussian blur (``sigma``, default 2 px, to tame the speckle), 3x3 Sobel ``gx, gy``
   (float32), ``E = sqrt(gx**2 + gy**2)`` divided by its maximum, so ``E`` lies in [0, 1] (a constant
   frame gives ``E = 0`` and no boxes);
2. orientation: the dominant gradient (edge-normal) direction of the structure tensor,
   ``O = 0.5 * atan2(2 Jxy, Jxx - Jyy) mod pi`` in [0, pi), with ``J = blur(g g^T)`` (Gaussian, ``sigma_o``,
   default 3 px). This is the convention of OpenCV's ``computeOrientation`` (normal direction, 0 for a
   vertical edge), which needs the forest model;
3. non-maximum suppression along ``O``, re-implemented from ``StructuredEdgeDetection.edgesNms``
   (also tied to the model object) with its defaults ``r = 2, s = 0, m = 1``: a pixel survives when
   ``m * E`` is not below ``E`` bilinearly sampled at ``d = +-1 .. +-r`` pixels along the normal.

Then ``getBoundingBoxes(E, O)``; OpenCV's defaults except ``maxBoxes`` (default 1000, configurable) and
``minBoxArea`` (default 100 px instead of 1000: the watertank boxes go down to ~10 px a side). Boxes come
ranked by EdgeBoxes' own score. OpenCV's EdgeBoxes object keeps state between calls (the same frame twice
gives different boxes), so a fresh one is made per frame. About 0.1 s per 320 x 480 frame on one thread.
"""

from __future__ import annotations

import numpy as np

from .common import as_gray, empty, finish, import_cv2


class EdgeBoxes:
    name = "edgeboxes"

    def __init__(
        self,
        max_boxes: int = 1000,
        sigma: float = 2.0,
        sigma_o: float = 3.0,
        nms_radius: int = 2,
        min_box_area: float = 100.0,
        alpha: float = 0.65,
        beta: float = 0.75,
        min_score: float = 0.01,
        **edge_boxes_kw,
    ) -> None:
        self._cv2 = cv2 = import_cv2(1)
        if max_boxes < 1:
            raise ValueError(f"max_boxes must be >= 1, got {max_boxes}")
        self.max_boxes = int(max_boxes)
        self.sigma, self.sigma_o, self.nms_radius = float(sigma), float(sigma_o), int(nms_radius)
        self.params = dict(
            alpha=alpha, beta=beta, minScore=min_score, maxBoxes=self.max_boxes, minBoxArea=min_box_area
        )
        self.params.update(edge_boxes_kw)  # any other createEdgeBoxes keyword: eta, edgeMinMag, gamma, ...
        cv2.ximgproc.createEdgeBoxes(**self.params)  # fail early on a bad keyword

    def edges(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The substitute edge map ``E`` (float32 in [0, 1], thinned) and orientation ``O`` (float32, [0, pi))."""
        cv2 = self._cv2
        img = as_gray(image).astype(np.float32)
        if self.sigma > 0:
            img = cv2.GaussianBlur(img, (0, 0), self.sigma)
        gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3)
        gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3)
        mag = cv2.magnitude(gx, gy)
        peak = float(mag.max())
        if not np.isfinite(peak) or peak <= 1e-6:
            zero = np.zeros(img.shape, np.float32)
            return zero, zero.copy()
        mag /= peak
        jxx, jyy, jxy = gx * gx, gy * gy, gx * gy
        if self.sigma_o > 0:
            jxx, jyy, jxy = (cv2.GaussianBlur(j, (0, 0), self.sigma_o) for j in (jxx, jyy, jxy))
        orient = np.mod(0.5 * np.arctan2(2.0 * jxy, jxx - jyy), np.pi).astype(np.float32)
        orient[orient >= np.float32(np.pi)] = 0.0  # float rounding can land exactly on pi
        return self._nms(mag, orient), orient

    def _nms(self, mag: np.ndarray, orient: np.ndarray) -> np.ndarray:
        cv2 = self._cv2
        h, w = mag.shape
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        co, si = np.cos(orient), np.sin(orient)
        keep = np.ones(mag.shape, bool)
        for d in range(1, self.nms_radius + 1):
            for sign in (1.0, -1.0):
                mx, my = xx + sign * d * co, yy + sign * d * si
                other = cv2.remap(mag, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
                keep &= mag >= other
        return np.where(keep, mag, 0.0).astype(np.float32)

    def propose(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        gray = as_gray(image)
        height, width = gray.shape
        edge, orient = self.edges(gray)
        if not edge.any() or min(height, width) < 4:
            return empty()
        # A fresh object per frame: OpenCV's EdgeBoxes keeps state between calls (a second call on the
        # same frame gives different boxes), which would make results depend on the frame order.
        eb = self._cv2.ximgproc.createEdgeBoxes(**self.params)
        rects, scores = eb.getBoundingBoxes(edge, orient)
        rects = np.asarray(rects, np.float32).reshape(-1, 4)
        if rects.shape[0] == 0:
            return empty()
        boxes = rects.copy()
        boxes[:, 2:] += boxes[:, :2]
        return finish(boxes, np.asarray(scores, np.float32).reshape(-1), height, width, self.max_boxes)
