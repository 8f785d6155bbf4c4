"""The product's first stage: the exported proposal network, and the frame check every entry point
makes. numpy + onnxruntime only.

:class:`NetworkStage` is one onnxruntime session (CPUExecutionProvider, 1 intra-op thread by default;
fp32, or the model's int8 variant, with onnxruntime's blocked or plain kernels, whichever a trial at
load finds faster on this CPU: ``precision`` and ``layout``, runtime/loader.py) and the window table
cached per working-frame size, so a frame's work is one ``session.run``. Frames smaller than the
model's minimum are zero-padded and their windows clipped back. Window tables are kept up to
:data:`WINDOW_CACHE_BYTES` in all, least recently used first out.
"""

from __future__ import annotations

import math
import os
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from ..protocol.messages import MAX_HEIGHT, MAX_PIXELS, MAX_WIDTH
from .errors import ImageError
from .loader import load_model

__all__ = ["WINDOW_CACHE_BYTES", "NetworkStage", "check_image"]

WINDOW_CACHE_BYTES = 64 << 20  # window tables kept (a 768 x 768 frame's: ~14 MB with 21 shapes)


@dataclass
class _SizeCache:
    windows: np.ndarray  # (N, 4) all windows of a (padded) frame, clipped to the real frame
    valid: np.ndarray | None  # (N,) bool: window overlaps the real frame (None: all)
    pad_to: tuple[int, int]

    @property
    def nbytes(self) -> int:
        return self.windows.nbytes + (0 if self.valid is None else self.valid.nbytes)


def check_image(image) -> np.ndarray:
    """Validate a frame: 2-D, uint8/uint16/float32 (or float64), finite, within the protocol's frame
    limits (MAX_WIDTH x MAX_HEIGHT, MAX_PIXELS)."""
    if not isinstance(image, np.ndarray):
        raise ImageError(f"frame must be a numpy array, got {type(image).__name__}")
    if image.ndim != 2:
        raise ImageError(f"frame must be 2-D (H, W), got shape {image.shape}")
    h, w = image.shape
    if not (0 < h <= MAX_HEIGHT and 0 < w <= MAX_WIDTH) or h * w > MAX_PIXELS:
        raise ImageError(
            f"frame size {w}x{h} outside 1..{MAX_WIDTH} x 1..{MAX_HEIGHT} (at most {MAX_PIXELS} pixels)"
        )
    if image.dtype not in (np.uint8, np.uint16, np.float32, np.float64):
        raise ImageError(f"frame dtype {image.dtype} not supported (uint8, uint16, float32)")
    # min and max propagate NaN and reach any infinity: no frame-sized temporary
    if image.dtype.kind == "f" and not (math.isfinite(image.min()) and math.isfinite(image.max())):
        raise ImageError("frame contains NaN or infinite pixels")
    return image


class NetworkStage:
    """The first stage: the exported proposal network (one ONNX file, runtime/loader.py)."""

    def __init__(
        self,
        model_path: str | os.PathLike | None = None,
        threads: int = 1,
        precision: str = "auto",
        layout: str = "auto",
    ):
        self.session, self.info = load_model(model_path, threads, precision, layout)
        self._cache: OrderedDict[tuple[int, int], _SizeCache] = OrderedDict()

    @property
    def model_id(self) -> str:
        return self.info.model_id

    def min_size(self) -> tuple[int, int]:
        """Smallest frame (H, W) for which every pyramid level holds at least one window."""
        w = self.info.windows
        side = max(round(1 / s) * max(w.receptive - 2 * w.padding, 1) for s in w.scales)
        return side, side

    def cache_bytes(self) -> int:
        """Bytes held by the cached window tables (at most :data:`WINDOW_CACHE_BYTES`)."""
        return sum(c.nbytes for c in self._cache.values())

    def _size(self, h: int, w: int) -> _SizeCache:
        c = self._cache.get((h, w))
        if c is not None:
            self._cache.move_to_end((h, w))
            return c
        mh, mw = self.min_size()
        ph, pw = max(h, mh), max(w, mw)
        win = self.info.windows.all_windows(ph, pw)  # (N, 4), clipped to the padded frame
        valid = None
        if (ph, pw) != (h, w):  # tiny frame: computed on a zero-padded canvas, clipped back
            np.clip(win[:, 0::2], 0, w, out=win[:, 0::2])
            np.clip(win[:, 1::2], 0, h, out=win[:, 1::2])
            valid = (win[:, 2] - win[:, 0] >= 1) & (win[:, 3] - win[:, 1] >= 1)
            win = np.ascontiguousarray(win[valid])
        c = _SizeCache(win, valid, (ph, pw))
        if c.nbytes <= WINDOW_CACHE_BYTES:  # a larger table is rebuilt per frame, never kept
            total = self.cache_bytes() + c.nbytes
            while total > WINDOW_CACHE_BYTES:
                total -= self._cache.popitem(last=False)[1].nbytes  # least recently used
            self._cache[(h, w)] = c
        return c

    def _run(self, frame: np.ndarray) -> tuple[_SizeCache, list[np.ndarray]]:
        """One session.run on a working frame (float32, model units): the size cache and the
        per-level objectness maps (1, K, rows, cols)."""
        h, w = frame.shape
        c = self._size(h, w)
        x = frame.astype(np.float32, copy=False)
        if c.pad_to != (h, w):
            canvas = np.zeros(c.pad_to, np.float32)
            canvas[:h, :w] = x
            x = canvas
        return c, self.session.run(list(self.info.output_names), {self.info.input_name: x[None, None]})

    def maps(self, frame: np.ndarray) -> list[np.ndarray]:
        """Objectness maps per pyramid level of a working frame, each float32 (K, rows, cols)."""
        _, outs = self._run(check_image(frame))
        return [o[0] for o in outs]  # (1, K, rows, cols) -> (K, rows, cols)

    def scored_windows(self, frame: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every window of a working frame with its objectness: ((N, 4) boxes, (N,) scores). The
        boxes are the cached window table: do not write to them."""
        c, outs = self._run(frame)
        scores = np.concatenate([o.reshape(-1) for o in outs])  # (N,) in all_windows order
        if c.valid is not None:
            scores = scores[c.valid]
        return c.windows, scores
