"""Changes of sonar and setting applied to a frame and its boxes: for robustness measurements
(benchmarks/robustness.py) and, later, training augmentation. numpy only.

Each change takes a uint8 (H, W) fan image, its object boxes (float32 (N, 4) xyxy) and its valid
region (bool (H, W), runtime/valid.py; the fan) and returns a :class:`Changed` frame: the new image
(uint8), the boxes that are still to be found, and the new valid region. Intensity changes act on
the valid pixels only (the black outside the fan stays black) and saturate at 0 and 255 as an 8-bit
sensor does:

- :func:`offset_db`: a gain offset in dB of ARIS's log samples (0-80 dB in 255 levels: 3.19 levels
  a dB), ``x + 255 / 80 * db``;
- :func:`scale`: a factor on the values (another dB-per-level scale; a linear-amplitude sonar's
  gain), ``a * x``;
- :func:`gamma`: another display curve, ``255 * (x / 255) ** g``;
- :func:`speckle`: multiplicative noise of mean 1 and relative std ``s``, Rayleigh-shaped
  (``1 + (R - 1) * s / 0.5227`` with ``R`` Rayleigh of mean 1, whose relative std is 0.5227:
  fully developed speckle at ``s = 0.5227``), one factor a pixel or, with ``grain`` g, one a g x g
  cell of the frame (a sonar's speckle spans its resolution cell, several pixels of a fan image);
- :func:`resolution`: the frame resampled by a factor (bilinear), boxes scaled with it;
- :func:`range_down`: range drawn downward (flipped top to bottom);
- :func:`aperture`: a fan of another aperture: below the frame's own, the frame cut to a narrower
  fan about the same apex (boxes centred outside it dropped, the others cut to their part inside
  it, the bounding box of their pixels in the new fan: all a sonar of that aperture sees of the
  object); above it, the frame placed in a black canvas as wide as a fan of that aperture and range
  would be (:func:`fan_apex` estimates the apex and the aperture of a frame without geometry from its
  valid region's straight sides).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "Changed",
    "aperture",
    "fan_apex",
    "gamma",
    "offset_db",
    "range_down",
    "resolution",
    "scale",
    "speckle",
]

LEVELS_PER_DB = 255.0 / 80.0  # ARIS samples: 0-80 dB in 255 levels
RAYLEIGH_REL_STD = math.sqrt((4.0 - math.pi) / math.pi)  # 0.5227: std / mean of a Rayleigh variable


@dataclass(frozen=True, eq=False)
class Changed:
    image: np.ndarray  # uint8 (H, W)
    boxes: np.ndarray  # float32 (N, 4) xyxy: the objects still in the frame
    valid: np.ndarray  # bool (H, W): the fan


def _values(image: np.ndarray, valid: np.ndarray, values: np.ndarray) -> np.ndarray:
    out = np.zeros(image.shape, np.uint8)
    out[valid] = np.clip(np.rint(values), 0, 255).astype(np.uint8)
    return out


def offset_db(image: np.ndarray, boxes: np.ndarray, valid: np.ndarray, db: float) -> Changed:
    v = image[valid].astype(np.float32) + np.float32(LEVELS_PER_DB * db)
    return Changed(_values(image, valid, v), boxes, valid)


def scale(image: np.ndarray, boxes: np.ndarray, valid: np.ndarray, factor: float) -> Changed:
    v = image[valid].astype(np.float32) * np.float32(factor)
    return Changed(_values(image, valid, v), boxes, valid)


def gamma(image: np.ndarray, boxes: np.ndarray, valid: np.ndarray, g: float) -> Changed:
    v = 255.0 * (image[valid].astype(np.float32) / 255.0) ** np.float32(g)
    return Changed(_values(image, valid, v), boxes, valid)


def speckle(
    image: np.ndarray, boxes: np.ndarray, valid: np.ndarray, rel_std: float, seed: int = 0, grain: int = 1
) -> Changed:
    if type(grain) is not int or grain < 1:
        raise ValueError(f"speckle grain must be a whole number of pixels >= 1, got {grain!r}")
    rng = np.random.default_rng(seed)
    if grain == 1:
        r = rng.rayleigh(1.0 / math.sqrt(math.pi / 2.0), int(valid.sum()))  # mean 1
    else:  # one factor a grain x grain cell, the cells' factors repeated over their pixels
        h, w = image.shape
        cells = rng.rayleigh(1.0 / math.sqrt(math.pi / 2.0), (-(-h // grain), -(-w // grain)))
        r = np.repeat(np.repeat(cells, grain, axis=0), grain, axis=1)[:h, :w][valid]
    noise = np.maximum(1.0 + (r - 1.0) * (rel_std / RAYLEIGH_REL_STD), 0.0)
    return Changed(_values(image, valid, image[valid] * noise), boxes, valid)


def _axis(n_in: int, n_out: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    pos = np.clip((np.arange(n_out) + 0.5) * (n_in / n_out) - 0.5, 0, n_in - 1)
    lo = np.floor(pos).astype(np.int64)
    return lo, np.minimum(lo + 1, n_in - 1), (pos - lo).astype(np.float32)


def resolution(image: np.ndarray, boxes: np.ndarray, valid: np.ndarray, factor: float) -> Changed:
    """Bilinear resampling to ``round(H * factor) x round(W * factor)``; the valid region resampled the
    same way (a pixel is valid where the resampled mask is >= 0.5)."""
    h, w = image.shape
    oh, ow = max(1, round(h * factor)), max(1, round(w * factor))
    y0, y1, fy = _axis(h, oh)
    x0, x1, fx = _axis(w, ow)

    def resample(a: np.ndarray) -> np.ndarray:
        a = a.astype(np.float32)
        rows = a[y0] * (1 - fy)[:, None] + a[y1] * fy[:, None]
        return rows[:, x0] * (1 - fx)[None, :] + rows[:, x1] * fx[None, :]

    mask = resample(valid) >= 0.5
    img = np.where(mask, np.clip(np.rint(resample(image)), 0, 255), 0).astype(np.uint8)
    b = np.asarray(boxes, np.float32) * np.array([ow / w, oh / h, ow / w, oh / h], np.float32)
    return Changed(img, b, mask)


def range_down(image: np.ndarray, boxes: np.ndarray, valid: np.ndarray) -> Changed:
    h = image.shape[0]
    b = np.array(boxes, np.float32, copy=True).reshape(-1, 4)
    b[:, 1], b[:, 3] = h - boxes[:, 3], h - boxes[:, 1]
    return Changed(np.ascontiguousarray(image[::-1]), b, np.ascontiguousarray(valid[::-1]))


def fan_apex(valid: np.ndarray) -> tuple[float, float, float]:
    """(apex_x, apex_y, aperture_deg) of an upward fan from its valid region: straight lines fitted to
    the left and right ends of the middle half of its rows, meeting at the apex."""
    rows = np.flatnonzero(valid.any(axis=1))
    if rows.size < 8:
        raise ValueError("valid region too small to find the fan's apex")
    mid = rows[rows.size // 4 : 3 * rows.size // 4]
    left = valid[mid].argmax(axis=1) + 0.0
    right = valid.shape[1] - valid[mid, ::-1].argmax(axis=1) + 0.0
    y = mid + 0.5
    sl, il = np.polyfit(y, left, 1)  # x = s * y + i
    sr, ir = np.polyfit(y, right, 1)
    if not sl > 0 > sr:  # y grows downward: the left side moves right towards the apex, the right side left
        raise ValueError("valid region is not an upward fan (its sides do not widen upward)")
    apex_y = (ir - il) / (sl - sr)
    apex_x = sl * apex_y + il
    half = (math.degrees(math.atan(sl)) + math.degrees(math.atan(-sr))) / 2.0
    return float(apex_x), float(apex_y), 2.0 * half


def _cut(boxes: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Each box cut to the bounding box of its pixels inside ``valid`` (a narrower fan shows only that
    part of an object); a box with none of them is dropped."""
    h, w = valid.shape
    out = []
    for x0, y0, x1, y1 in boxes.tolist():
        c0, r0 = max(0, math.floor(x0)), max(0, math.floor(y0))
        c1, r1 = min(w, math.ceil(x1)), min(h, math.ceil(y1))
        part = valid[r0:r1, c0:c1] if c1 > c0 and r1 > r0 else np.zeros((0, 0), bool)
        cols = np.flatnonzero(part.any(axis=0))
        if len(cols) == 0:
            continue
        rows = np.flatnonzero(part.any(axis=1))
        out.append(
            (
                max(x0, c0 + cols[0]),
                max(y0, r0 + rows[0]),
                min(x1, c0 + cols[-1] + 1),
                min(y1, r0 + rows[-1] + 1),
            )
        )
    return np.asarray(out, np.float32).reshape(-1, 4)


def aperture(image: np.ndarray, boxes: np.ndarray, valid: np.ndarray, degrees: float) -> Changed:
    """The frame as a fan of ``degrees`` aperture (module docstring)."""
    ax, ay, own = fan_apex(valid)
    h, w = image.shape
    if degrees <= own:
        ys, xs = np.mgrid[0:h, 0:w]
        bearing = np.degrees(np.arctan2(xs + 0.5 - ax, ay - (ys + 0.5)))
        mask = valid & (np.abs(bearing) <= degrees / 2.0)
        b = np.asarray(boxes, np.float32).reshape(-1, 4)
        cx, cy = (b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2
        keep = np.abs(np.degrees(np.arctan2(cx - ax, ay - cy))) <= degrees / 2.0
        return Changed(np.where(mask, image, 0).astype(np.uint8), _cut(b[keep], mask), mask)
    reach = ay  # the fan's far range in pixels (the top row)
    half_w = reach * math.sin(math.radians(min(degrees, 180.0) / 2.0))
    left = max(0, math.ceil(half_w - ax))
    right = max(0, math.ceil(ax + half_w - w))
    pad = ((0, 0), (left, right))
    b = np.asarray(boxes, np.float32).reshape(-1, 4) + np.array([left, 0, left, 0], np.float32)
    return Changed(np.pad(image, pad), b, np.pad(valid, pad))
