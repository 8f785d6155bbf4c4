"""The proposal engine: objectness maps, windows, ranking or thresholding, NMS. numpy + onnxruntime only.

One ``Engine`` holds one onnxruntime session (CPUExecutionProvider, 1 intra-op thread by default) and
caches the window table per frame size, so the per-frame work is: validate, one ``session.run``, a
top-k or threshold selection over the flattened maps, then NMS over the survivors. A model with box
deltas (``ModelInfo.delta_names``) refines the selected windows before NMS (:func:`decode_deltas`).
A model that names a rescorer (``ModelInfo.rescorer``, runtime/rescore.py) then has its best
``ProposalConfig.rescore`` proposals cropped, rescored (and refined and suppressed again, if the
rescorer predicts box deltas) by a second small network, and re-ranked ahead of the rest.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace

import numpy as np

from .boxes import nms
from .errors import ImageError
from .model import ModelInfo, open_session
from .rescore import Rescorer, rerank

MAX_SIDE = 8192
DEFAULT_NMS = 0.8  # the paper's T_s
DEFAULT_TOP_K = 100


@dataclass(frozen=True)
class ProposalConfig:
    top_k: int | None = DEFAULT_TOP_K  # rank and keep this many (None: no limit)
    threshold: float | None = None  # keep windows with objectness >= T_o (before NMS)
    nms_iou: float = DEFAULT_NMS  # suppress windows overlapping a better one by more than this
    pre_nms: int = 6000  # candidates (best first) that enter NMS when ranking
    rescore: int = 0  # re-rank this many of the best proposals with the model's rescorer (0: off)

    def __post_init__(self) -> None:
        if self.top_k is not None and self.top_k < 1:
            raise ValueError(f"top_k must be >= 1, got {self.top_k}")
        if self.threshold is not None and not 0.0 <= self.threshold <= 1.0:
            raise ValueError(f"threshold must be in [0, 1], got {self.threshold}")
        if not 0.0 <= self.nms_iou <= 1.0:
            raise ValueError(f"nms_iou must be in [0, 1], got {self.nms_iou}")
        if self.pre_nms < 1:
            raise ValueError(f"pre_nms must be >= 1, got {self.pre_nms}")
        if self.rescore < 0:
            raise ValueError(f"rescore must be >= 0, got {self.rescore}")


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
    anchors: np.ndarray | None = None  # (4, N) unclipped windows as cx, cy, w, h (models with deltas)
    frame: tuple[int, int] = (0, 0)  # (H, W) of the real frame: refined boxes are clipped to it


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
        self.rescorer = Rescorer(self.info.rescorer, threads) if self.info.rescorer else None
        self._cache: dict[tuple[int, int], _SizeCache] = {}

    @property
    def model_id(self) -> str:
        """The model's id, joined by ``+`` with its rescorer's id when one is loaded."""
        if self.rescorer is not None and self.rescorer.info.model_id:
            return f"{self.info.model_id}+{self.rescorer.info.model_id}"
        return self.info.model_id

    @property
    def model(self) -> ModelInfo:
        return self.info

    def default_config(self, **overrides) -> ProposalConfig:
        """ProposalConfig from the model's recommended settings (its metadata), then ``overrides``
        (None values are ignored, except ``threshold``, which switches to thresholding)."""
        kw = dict(self.info.defaults)
        kw.update({k: v for k, v in overrides.items() if v is not None})
        if overrides.get("threshold") is not None and overrides.get("top_k") is None:
            kw["top_k"] = None
        return ProposalConfig(**kw)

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
            anchors = window_anchors(self.info.windows, ph, pw) if self.info.delta_names else None
            if valid is not None:
                win = np.ascontiguousarray(win[valid])
                anchors = None if anchors is None else np.ascontiguousarray(anchors[:, valid])
            if len(self._cache) > 16:
                self._cache.clear()
            c = self._cache[(h, w)] = _SizeCache(win, valid, (ph, pw), anchors, (h, w))
        return c

    def _run(self, image: np.ndarray):
        """One session.run: the size cache, the per-level outputs (1, ., rows, cols) of objectness then
        deltas."""
        img = check_image(image)
        h, w = img.shape
        c = self._size(h, w)
        x = img.astype(np.float32, copy=False)
        if c.pad_to != (h, w):
            canvas = np.zeros(c.pad_to, np.float32)
            canvas[:h, :w] = x
            x = canvas
        names = list(self.info.output_names) + list(self.info.delta_names)
        return c, self.session.run(names, {self.info.input_name: x[None, None]})

    def _flat(self, image: np.ndarray):
        """(cache, scores (N,), deltas (4, N) or None) over the windows of ``cache.windows``."""
        c, outs = self._run(image)
        n = len(self.info.output_names)
        scores = np.concatenate([o.reshape(-1) for o in outs[:n]])  # (N,) in all_windows order
        deltas = None
        if self.info.delta_names:  # (1, 4K, rows, cols), channel j*K + k -> (4, K*rows*cols)
            deltas = _Deltas([o.reshape(4, -1) for o in outs[n:]])
        if c.valid is not None:
            scores = scores[c.valid]
            deltas = None if deltas is None else _Deltas([deltas.take(None)[:, c.valid]])
        return c, scores, deltas

    def _boxes(self, c: _SizeCache, deltas: _Deltas | None, idx: np.ndarray | None) -> np.ndarray:
        """Boxes of windows ``idx`` (None: all): the windows, or refined by the deltas."""
        if deltas is None:
            return c.windows if idx is None else c.windows[idx]
        if idx is None:
            return decode_deltas(c.anchors, deltas.take(None), self.info.delta_scale, c.frame, c.windows)
        return decode_deltas(
            c.anchors[:, idx], deltas.take(idx), self.info.delta_scale, c.frame, c.windows[idx]
        )

    def maps(self, image: np.ndarray) -> list[np.ndarray]:
        """Objectness maps per pyramid level, each float32 (K, rows, cols)."""
        _, outs = self._run(image)
        return [o[0] for o in outs[: len(self.info.output_names)]]  # (1, K, rows, cols) -> (K, rows, cols)

    def scored_windows(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every window of the frame with its objectness: ((N, 4) boxes, (N,) scores); with box deltas
        the boxes are the refined windows."""
        c, scores, deltas = self._flat(image)
        return self._boxes(c, deltas, None), scores

    def propose(self, image: np.ndarray, config: ProposalConfig | None = None) -> Proposals:
        cfg = config or self.default_config()
        c, scores, deltas = self._flat(image)
        idx = candidates(scores, cfg)  # refine only the windows that enter NMS
        r = cfg.rescore if self.rescorer is not None else 0
        if r == 0:
            return _suppress(self._boxes(c, deltas, idx), scores[idx], cfg)
        # Keep at least the best r for the rescorer, re-rank them by its score, then cut to top_k.
        kept = _suppress(self._boxes(c, deltas, idx), scores[idx], replace(cfg, top_k=_widen(cfg.top_k, r)))
        head = min(r, len(kept))
        new, boxes = self.rescorer.score(image, kept.boxes[:head], kept.scores[:head])
        refined = self.rescorer.info.box_deltas
        return Proposals(*rerank(kept.boxes, kept.scores, new, cfg.top_k, boxes if refined else None,
                                 cfg.nms_iou if refined else None))  # fmt: skip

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


def _widen(top_k: int | None, r: int) -> int | None:
    return None if top_k is None else max(top_k, r)


def candidates(scores: np.ndarray, cfg: ProposalConfig) -> np.ndarray:
    """Indices of the windows that enter NMS: the best ``pre_nms`` (ranking) or objectness >= T_o."""
    if cfg.threshold is not None:
        return np.flatnonzero(scores >= cfg.threshold)
    total = scores.shape[0]
    n = min(cfg.pre_nms, total)
    return np.argpartition(scores, total - n)[total - n :] if 0 < n < total else np.arange(total)


def _suppress(b: np.ndarray, s: np.ndarray, cfg: ProposalConfig) -> Proposals:
    keep = nms(b, s, cfg.nms_iou, max_output=cfg.top_k)
    return Proposals(np.ascontiguousarray(b[keep]), np.ascontiguousarray(s[keep]))


def select(boxes: np.ndarray, scores: np.ndarray, cfg: ProposalConfig) -> Proposals:
    """Ranking (top k of the best ``pre_nms``) or thresholding (objectness >= T_o), then NMS."""
    idx = candidates(scores, cfg)
    return _suppress(boxes[idx], scores[idx], cfg)


MAX_LOG_SCALE = 2.0  # a refined side is at most e^2 (7.4x) or at least e^-2 of its window's


def window_anchors(windows, height: int, width: int) -> np.ndarray:
    """Every window of a frame, unclipped, in all_windows order: float32 (4, N) rows cx, cy, w, h."""
    parts = []
    for level in range(len(windows.scales)):
        rows, cols = windows.map_size(height, width, level)
        if rows and cols:
            parts.append(windows.level_windows(rows, cols, level).reshape(-1, 4))  # (K*rows*cols, 4)
    b = np.concatenate(parts) if parts else np.zeros((0, 4), np.float32)
    return np.stack([(b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2, b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]])


def encode_deltas(anchors: np.ndarray, boxes: np.ndarray, scale=(0.1, 0.1, 0.2, 0.2)) -> np.ndarray:
    """Inverse of :func:`decode_deltas` (without clipping): the network targets for ``boxes`` (M, 4)
    xyxy relative to ``anchors`` (4, M) cx, cy, w, h: float32 (4, M)."""
    b = np.asarray(boxes, np.float32).reshape(-1, 4)
    bw, bh = b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]
    bx, by = b[:, 0] + bw / 2, b[:, 1] + bh / 2
    cx, cy, w, h = anchors
    sc = np.asarray(scale, np.float32)[:, None]
    d = np.stack([(bx - cx) / w, (by - cy) / h, np.log(bw / w), np.log(bh / h)])
    return (d / sc).astype(np.float32)


def decode_deltas(anchors: np.ndarray, deltas: np.ndarray, scale, frame: tuple[int, int],
                  fallback: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
    """Refined boxes: float32 (M, 4) xyxy clipped to ``frame = (H, W)``, from ``anchors`` (4, M) cx, cy,
    w, h and network ``deltas`` (4, M): ``cx' = cx + dx*sx*w``, ``w' = w * exp(dw*sw)`` (log-scale
    clamped to +-MAX_LOG_SCALE), likewise y and h. A refined box that is empty after clipping is replaced
    by its row of ``fallback`` (the clipped window) when given."""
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


class _Deltas:
    """Per-level (4, n_l) delta arrays seen as one (4, N) array without copying all of it."""

    def __init__(self, parts: list[np.ndarray]):
        self.parts = parts
        self.starts = np.cumsum([0] + [p.shape[1] for p in parts])

    def take(self, idx: np.ndarray | None) -> np.ndarray:
        """Columns ``idx`` (None: all) as float32 (4, len(idx))."""
        if idx is None:
            return self.parts[0] if len(self.parts) == 1 else np.concatenate(self.parts, axis=1)
        out = np.empty((4, idx.shape[0]), np.float32)
        level = np.searchsorted(self.starts, idx, side="right") - 1
        for lv, part in enumerate(self.parts):
            sel = np.flatnonzero(level == lv)
            if sel.size:
                out[:, sel] = part[:, idx[sel] - self.starts[lv]]
        return out
