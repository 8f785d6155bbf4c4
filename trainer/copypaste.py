"""Copy-paste augmentation: made generic objects (trainer/made.py) pasted into the training frames at
new places, scales and orientations, so that both stages see objects of no class at all.

:func:`paste` puts 0..``count`` made objects into a frame: each scaled by exp(U(-0.4, 0.4)) and mirrored
half the time, placed where its whole box lies inside the sonar fan (pixels > 0) and off the frame's own
boxes (IoU <= 0.1). The range axis runs up these fan images (the apex lies below the bottom edge), so an
object's acoustic shadow is the band above it: the band above each of the object's columns is darkened
by its shadow's factor, then the object is blended in by the maximum of the two intensities under its
mask (a sonar return adds to what is there; the background's speckle stays). Each pasted object's box
is the bounding box of its pasted mask. Nothing is pasted into validation frames.
"""

from __future__ import annotations

import numpy as np

from ..runtime.boxes import box_iou
from ..runtime.errors import ConfigError
from .made import made_object

MIN_SIDE = 6  # pasted objects smaller than this (pixels, either side) are skipped
MAX_TRIES = 20  # placements tried per object before it is skipped
LOG_SCALE = 0.4
# The share of pasted objects that were made, not cut out of the training frames, under its two
# earlier names: checkpoints' training configs and folds' run.json record it. Made objects are the only
# ones since the cut-out bank went (its code is at commit 648cba9), so the share is 1 wherever anything
# is pasted; current_settings is the one place that reads the old keys.
MADE_SHARE_KEYS = ("paste_synthetic", "paste_made")
CUTOUT_COMMIT = "648cba9"


def current_settings(settings: dict, source) -> dict:
    """``settings`` (a checkpoint's ``training["config"]``, a fold's run.json settings, read from file
    ``source``) without the old made-share keys (:data:`MADE_SHARE_KEYS`); ConfigError naming ``source``
    where one records cut-out objects (a share other than 1 with ``paste`` > 0)."""
    paste = settings.get("paste") or 0
    for key in MADE_SHARE_KEYS:
        if paste and key in settings and settings[key] != 1:
            raise ConfigError(
                f"{source}: {key} {settings[key]} with paste {paste}: made by cut-out objects, which no "
                f"longer exist (their code is at commit {CUTOUT_COMMIT})"
            )
    return {k: v for k, v in settings.items() if k not in MADE_SHARE_KEYS}


def check_paste(count: int) -> None:
    """ConfigError unless ``count`` (made objects pasted per frame, at most) is >= 0."""
    if count < 0:
        raise ConfigError(f"--paste {count}: a count >= 0")


def add_paste_arguments(p, count: int, where: str = "") -> None:
    """``--paste`` on parser ``p`` (default ``count``; ``where``: e.g. "both stages: " before its help)."""
    p.add_argument(
        "--paste",
        type=int,
        default=count,
        help=f"{where}paste 0..N made objects into each training frame (frames input, watertank data)",
    )


def _cast_shadow(img: np.ndarray, m: np.ndarray, y: int, x: int, factor: float, length: float) -> None:
    """Darken, in place, the ``length`` object heights above each column of mask ``m`` placed at (y, x)."""
    if factor >= 1.0 or length <= 0:
        return
    n = int(round(length * m.shape[0]))
    for c in np.nonzero(m.any(axis=0))[0]:
        top = y + int(np.argmax(m[:, c]))
        img[max(top - n, 0) : top, x + c] *= np.float32(factor)


def _resize(a: np.ndarray, h: int, w: int) -> np.ndarray:
    """Nearest-neighbour resize of a 2-D array to (h, w)."""
    ys = np.minimum((np.arange(h) + 0.5) * a.shape[0] / h, a.shape[0] - 1).astype(int)
    xs = np.minimum((np.arange(w) + 0.5) * a.shape[1] / w, a.shape[1] - 1).astype(int)
    return a[ys][:, xs]


def paste(image: np.ndarray, boxes: np.ndarray, count: int, rng):
    """``image`` (H, W) float32 and ``boxes`` (N, 4) with 0..``count`` made objects pasted (module
    docstring, :func:`~.made.made_object`); returns new arrays, the inputs are not changed."""
    n = int(rng.integers(0, count + 1)) if count > 0 else 0
    if n == 0:
        return image, boxes
    img, out = image.copy(), [boxes]
    fan = image > 0
    hh, ww = image.shape
    for _ in range(n):
        obj = made_object(rng)
        pix, m = obj.pixels, obj.mask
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
            # wholly inside the fan: the box's four corners in it
            inside = fan[y, x] and fan[y, x + w - 1] and fan[y + h - 1, x] and fan[y + h - 1, x + w - 1]
            box = np.array([[x, y, x + w, y + h]], np.float32)
            if inside and (len(have) == 0 or box_iou(box, have).max() <= 0.1):
                region = img[y : y + h, x : x + w]
                pix = np.clip(pix * np.float32(np.median(region[region > 0])), 0, 255)
                _cast_shadow(img, m, y, x, obj.shadow, obj.shadow_len)  # outside the fan 0 stays 0
                region[m] = np.maximum(region[m], pix[m])
                ys, xs = np.nonzero(m)
                out.append(
                    np.array([[x + xs.min(), y + ys.min(), x + xs.max() + 1, y + ys.max() + 1]], np.float32)
                )
                break
    return img, np.concatenate(out).astype(np.float32)
