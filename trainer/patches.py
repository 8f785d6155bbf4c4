"""Turn labelled frames into network inputs: sampled cells cropped from the padded pyramid."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..runtime.windows import WindowConfig, padded_levels
from .targets import sample_cells


@dataclass(frozen=True)
class PatchSet:
    patches: np.ndarray  # (M, S, S) float16 raw pixel units, S = receptive
    targets: np.ndarray  # (M, K) float32
    positive: np.ndarray  # (M,) bool

    def __len__(self) -> int:
        return self.patches.shape[0]


def flip_lr(image: np.ndarray, boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    w = image.shape[1]
    out = boxes.copy()
    out[:, 0], out[:, 2] = w - boxes[:, 2], w - boxes[:, 0]
    return image[:, ::-1], out


def augment(image, boxes, rng, flip: bool, gain: float):
    """Sonar-safe augmentation: a left-right mirror of half the frames and a random overall gain."""
    img = image.astype(np.float32)
    if flip and rng.random() < 0.5:
        img, boxes = flip_lr(img, boxes)
    if gain > 0:
        img = np.clip(img * np.float32(np.exp(rng.uniform(-gain, gain))), 0, 255)
    return np.ascontiguousarray(img), boxes


def frame_patches(image, boxes, cfg: WindowConfig, rng, num_negatives=10, max_positives=None):
    """Cells of one frame by the paper's rules, each cropped as a ``receptive``-square patch."""
    cells = sample_cells(boxes, image.shape[0], image.shape[1], cfg, rng, num_negatives, max_positives)
    levels = padded_levels(image, cfg)
    s, st = cfg.receptive, cfg.stride
    out = np.empty((len(cells.level), s, s), np.float16)
    for m, (lv, r, c) in enumerate(zip(cells.level, cells.row, cells.col)):
        out[m] = levels[lv][st * r : st * r + s, st * c : st * c + s]
    return out, cells.target, cells.positive


def build_patches(
    frames,
    cfg: WindowConfig,
    rng: np.random.Generator,
    num_negatives=10,
    max_positives=None,
    flip=False,
    gain=0.0,
    progress=None,
) -> PatchSet:
    """``frames``: iterable of (image uint8 (H, W), boxes (N, 4)). ``flip`` mirrors half the frames,
    ``gain`` scales each frame's intensity by exp(U(-gain, gain))."""
    ps, ts, pos = [], [], []
    for image, boxes in frames:
        img, boxes = augment(image, boxes, rng, flip, gain)
        p, t, q = frame_patches(img, boxes, cfg, rng, num_negatives, max_positives)
        ps.append(p)
        ts.append(t)
        pos.append(q)
        if progress is not None:
            progress.update(1)
    k = cfg.num_shapes
    if not ps:
        return PatchSet(
            np.zeros((0, cfg.receptive, cfg.receptive), np.float16), np.zeros((0, k)), np.zeros(0, bool)
        )
    return PatchSet(np.concatenate(ps), np.concatenate(ts).astype(np.float32), np.concatenate(pos))
