"""Copy-paste augmentation with the shared masks: objects of the training frames pasted into other
training frames at new places, scales and orientations (issue 16: objects the model never saw).

:func:`object_bank` cuts every labelled object of the training frames out of its frame: the pixels of
its box where the frame's mask (``masks/NAME.png``: 0 background, 1-11 the classes) holds the box's
class, dilated by one pixel so the object's rim comes along. :func:`paste` then puts 0..``count``
random objects into a frame: each scaled by exp(U(-0.4, 0.4)), mirrored half the time and, with
``turn``, turned by a random multiple of 90 degrees (so a tall bottle also appears lying, a wide wall
standing: shapes no class has, but with highlight and shadow on the wrong sides), placed where the whole box lies inside the sonar fan (pixels > 0) and off the frame's
own boxes (IoU <= 0.1), and blended by the maximum of the two intensities under the mask (a sonar
return adds to what is there; the background's speckle stays). Each pasted object's box is the
bounding box of its pasted mask. Nothing is pasted into validation frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..runtime.boxes import box_iou
from ..runtime.png import read_png
from .data import CLASSES, read_boxes, read_split, resolve_root

MIN_SIDE = 6  # pasted objects smaller than this (pixels, either side) are skipped
MAX_TRIES = 20  # placements tried per object before it is skipped
LOG_SCALE = 0.4


@dataclass(frozen=True)
class Cutout:
    pixels: np.ndarray  # (h, w) uint8, the object's box
    mask: np.ndarray  # (h, w) bool, the object's pixels


def _dilate(m: np.ndarray) -> np.ndarray:
    out = m.copy()
    out[1:] |= m[:-1]
    out[:-1] |= m[1:]
    out[:, 1:] |= m[:, :-1]
    out[:, :-1] |= m[:, 1:]
    return out


def object_bank(data, split: str, exclude_classes: tuple[str, ...] = ()) -> list[Cutout]:
    """Every object of ``split`` (a split name or list file) whose class is not excluded and whose
    mask has pixels in its box. Frames holding an excluded class contribute nothing."""
    root = resolve_root(data)
    drop = set(exclude_classes)
    bank = []
    for name in read_split(root, split):
        boxes, labels = read_boxes(root / "boxes" / f"{name}.xml")
        if drop & set(labels):
            continue
        image = read_png(root / "images" / f"{name}.png")
        mask = read_png(root / "masks" / f"{name}.png")
        for (x1, y1, x2, y2), lab in zip(boxes, labels):
            a, b = int(np.floor(y1)), int(np.ceil(y2))
            c, d = int(np.floor(x1)), int(np.ceil(x2))
            m = mask[a:b, c:d] == CLASSES.index(lab) + 1
            if m.sum() >= MIN_SIDE * 2 and min(m.shape) >= MIN_SIDE:
                bank.append(Cutout(np.ascontiguousarray(image[a:b, c:d]), _dilate(m)))
    return bank


def _resize(a: np.ndarray, h: int, w: int) -> np.ndarray:
    """Nearest-neighbour resize of a 2-D array to (h, w)."""
    ys = np.minimum((np.arange(h) + 0.5) * a.shape[0] / h, a.shape[0] - 1).astype(int)
    xs = np.minimum((np.arange(w) + 0.5) * a.shape[1] / w, a.shape[1] - 1).astype(int)
    return a[ys][:, xs]


def paste(image: np.ndarray, boxes: np.ndarray, bank: list[Cutout], count: int, rng, turn: bool = False):
    """``image`` (H, W) float32 and ``boxes`` (N, 4) with 0..``count`` objects of ``bank`` pasted
    (module docstring); returns new arrays, the inputs are not changed."""
    n = int(rng.integers(0, count + 1)) if bank and count > 0 else 0
    if n == 0:
        return image, boxes
    img, out = image.copy(), [boxes]
    fan = image > 0
    hh, ww = image.shape
    for _ in range(n):
        cut = bank[int(rng.integers(len(bank)))]
        pix, m = cut.pixels, cut.mask
        if turn:
            k = int(rng.integers(4))
            pix, m = np.rot90(pix, k), np.rot90(m, k)
        if rng.random() < 0.5:
            pix, m = pix[:, ::-1], m[:, ::-1]
        s = float(np.exp(rng.uniform(-LOG_SCALE, LOG_SCALE)))
        h, w = max(int(round(pix.shape[0] * s)), 1), max(int(round(pix.shape[1] * s)), 1)
        if min(h, w) < MIN_SIDE or h >= hh or w >= ww:
            continue
        pix, m = _resize(pix, h, w).astype(np.float32), _resize(m, h, w)
        have = np.concatenate(out)
        for _ in range(MAX_TRIES):
            y, x = int(rng.integers(0, hh - h + 1)), int(rng.integers(0, ww - w + 1))
            corners = fan[y, x] and fan[y, x + w - 1] and fan[y + h - 1, x] and fan[y + h - 1, x + w - 1]
            box = np.array([[x, y, x + w, y + h]], np.float32)
            if corners and (len(have) == 0 or box_iou(box, have).max() <= 0.1):
                region = img[y : y + h, x : x + w]
                region[m] = np.maximum(region[m], pix[m])
                ys, xs = np.nonzero(m)
                out.append(
                    np.array([[x + xs.min(), y + ys.min(), x + xs.max() + 1, y + ys.max() + 1]], np.float32)
                )
                break
    return img, np.concatenate(out).astype(np.float32)
