"""The proposal engine: objectness maps, windows, ranking or thresholding, NMS. numpy + onnxruntime only.

One ``Engine`` holds one onnxruntime session (CPUExecutionProvider, 1 intra-op thread by default) and
caches the window table per frame size, so the per-frame work is: validate, one ``session.run``, a
top-k or threshold selection over the flattened maps, then NMS over the survivors.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from .boxes import nms
from .errors import ImageError
from .model import ModelInfo, open_session

MAX_SIDE = 8192
DEFAULT_NMS = 0.8  # the paper's T_s
DEFAULT_TOP_K = 100


@dataclass(frozen=True)
class ProposalConfig:
    top_k: int | None = DEFAULT_TOP_K  # rank and keep this many (None: no limit)
    threshold: float | None = None  # keep windows with objectness >= T_o (before NMS)
    nms_iou: float = DEFAULT_NMS  # suppress windows overlapping a better one by more than this
    pre_nms: int = 6000  # candidates (best first) that enter NMS when ranking

    def __post_init__(self) -> None:
        if self.top_k is not None and self.top_k < 1:
            raise ValueError(f"top_k must be >= 1, got {self.top_k}")
        if self.threshold is not None and not 0.0 <= self.threshold <= 1.0:
            raise ValueError(f"threshold must be in [0, 1], got {self.threshold}")
        if not 0.0 <= self.nms_iou <= 1.0:
            raise ValueError(f"nms_iou must be in [0, 1], got {self.nms_iou}")
        if self.pre_nms < 1:
            raise ValueError(f"pre_nms must be >= 1, got {self.pre_nms}")


@dataclass(frozen=True)
class Proposals:
    boxes: np.ndarray  # (N, 4) float32 xyxy frame pixels, best first
    scores: np.ndarray  # (N,) float32 objectness

    def __len__(self) -> int:
        return int(self.scores.shape[0])


@dataclass
class _SizeCache:
    windows: np.ndarray  # (N, 4) all windows of a (padded) frame, clipped to the real frame
    valid: np.ndarray | None  # (N,) bool: window overlaps the real frame (None: all)
    pad_to: tuple[int, int]


def check_image(image) -> np.ndarray:
    """Validate a frame: 2-D, uint8/uint16/float32 (or float64), finite, 1..MAX_SIDE per side."""
    if not isinstance(image, np.ndarray):
        raise ImageError(f"frame must be a numpy array, got {type(image).__name__}")
    if image.ndim != 2:
        raise ImageError(f"frame must be 2-D (H, W), got shape {image.shape}")
    h, w = image.shape
    if not (0 < h <= MAX_SIDE and 0 < w <= MAX_SIDE):
        raise ImageError(f"frame size {w}x{h} outside 1..{MAX_SIDE}")
    if image.dtype not in (np.uint8, np.uint16, np.float32, np.float64):
        raise ImageError(f"frame dtype {image.dtype} not supported (uint8, uint16, float32)")
    if image.dtype.kind == "f" and not np.isfinite(image).all():
        raise ImageError("frame contains NaN or infinite pixels")
    return image


class Engine:
    def __init__(self, model_path: str | os.PathLike | None = None, threads: int = 1):
        self.session, self.info = open_session(model_path, threads)
        self._cache: dict[tuple[int, int], _SizeCache] = {}

    @property
    def model_id(self) -> str:
        return self.info.model_id

    @property
    def model(self) -> ModelInfo:
        return self.info

    def min_size(self) -> tuple[int, int]:
        """Smallest frame (H, W) for which every pyramid level holds at least one window."""
        w = self.info.windows
        side = max(round(1 / s) * max(w.receptive - 2 * w.padding, 1) for s in w.scales)
        return side, side

    def _size(self, h: int, w: int) -> _SizeCache:
        c = self._cache.get((h, w))
        if c is None:
            mh, mw = self.min_size()
            ph, pw = max(h, mh), max(w, mw)
            win = self.info.windows.all_windows(ph, pw)  # (N, 4), clipped to the padded frame
            valid = None
            if (ph, pw) != (h, w):  # tiny frame: computed on a zero-padded canvas, clipped back
                np.clip(win[:, 0::2], 0, w, out=win[:, 0::2])
                np.clip(win[:, 1::2], 0, h, out=win[:, 1::2])
                valid = (win[:, 2] - win[:, 0] >= 1) & (win[:, 3] - win[:, 1] >= 1)
            if len(self._cache) > 16:
                self._cache.clear()
            c = self._cache[(h, w)] = _SizeCache(win, valid, (ph, pw))
        return c

    def maps(self, image: np.ndarray) -> list[np.ndarray]:
        """Objectness maps per pyramid level, each float32 (K, rows, cols)."""
        img = check_image(image)
        h, w = img.shape
        c = self._size(h, w)
        x = img.astype(np.float32, copy=False)
        if c.pad_to != (h, w):
            canvas = np.zeros(c.pad_to, np.float32)
            canvas[:h, :w] = x
            x = canvas
        outs = self.session.run(list(self.info.output_names), {self.info.input_name: x[None, None]})
        return [o[0] for o in outs]  # (1, K, rows, cols) -> (K, rows, cols)

    def scored_windows(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every window of the frame with its objectness: ((N, 4) boxes, (N,) scores)."""
        maps = self.maps(image)
        c = self._size(*image.shape)
        scores = np.concatenate([m.reshape(-1) for m in maps])  # (N,) in all_windows order
        if c.valid is not None:
            return c.windows[c.valid], scores[c.valid]
        return c.windows, scores

    def propose(self, image: np.ndarray, config: ProposalConfig | None = None) -> Proposals:
        cfg = config or ProposalConfig()
        boxes, scores = self.scored_windows(image)
        return select(boxes, scores, cfg)

    def objectness_map(self, image: np.ndarray) -> np.ndarray:
        """Per-pixel objectness for display: each level's best shape, upsampled bilinearly to the frame
        (cell centres at their window centres), then the maximum over levels. float32 (H, W)."""
        h, w = check_image(image).shape
        w_cfg = self.info.windows
        out = np.zeros((h, w), np.float32)
        for lv, m in enumerate(self.maps(image)):
            best = m.max(axis=0)  # (rows, cols)
            if best.size == 0:
                continue
            ys = w_cfg.centres(best.shape[0], lv)
            xs = w_cfg.centres(best.shape[1], lv)
            out = np.maximum(out, _bilinear(best, ys, xs, h, w))
        return out


def select(boxes: np.ndarray, scores: np.ndarray, cfg: ProposalConfig) -> Proposals:
    """Ranking (top k of the best ``pre_nms``) or thresholding (objectness >= T_o), then NMS."""
    if cfg.threshold is not None:
        idx = np.flatnonzero(scores >= cfg.threshold)
    else:
        n = min(cfg.pre_nms, scores.shape[0])
        idx = np.argpartition(-scores, n - 1)[:n] if 0 < n < scores.shape[0] else np.arange(scores.shape[0])
    b, s = boxes[idx], scores[idx]
    keep = nms(b, s, cfg.nms_iou, max_output=cfg.top_k)
    return Proposals(np.ascontiguousarray(b[keep]), np.ascontiguousarray(s[keep]))


def _bilinear(grid: np.ndarray, ys: np.ndarray, xs: np.ndarray, h: int, w: int) -> np.ndarray:
    """Sample ``grid`` (defined at pixel coordinates ys x xs) at every pixel centre of an (h, w) frame."""
    py = np.arange(h, dtype=np.float32) + 0.5
    px = np.arange(w, dtype=np.float32) + 0.5
    fy = np.clip(np.interp(py, ys, np.arange(len(ys), dtype=np.float32)), 0, len(ys) - 1)
    fx = np.clip(np.interp(px, xs, np.arange(len(xs), dtype=np.float32)), 0, len(xs) - 1)
    y0, x0 = np.floor(fy).astype(int), np.floor(fx).astype(int)
    y1, x1 = np.minimum(y0 + 1, len(ys) - 1), np.minimum(x0 + 1, len(xs) - 1)
    wy, wx = (fy - y0)[:, None], (fx - x0)[None, :]
    top = grid[y0][:, x0] * (1 - wx) + grid[y0][:, x1] * wx  # (h, w)
    bot = grid[y1][:, x0] * (1 - wx) + grid[y1][:, x1] * wx
    return (top * (1 - wy) + bot * wy).astype(np.float32)
