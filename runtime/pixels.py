"""What a frame's pixels mean, and the working frame the network sees. numpy only.

Pixel meaning (protocol/PROTOCOL.md section 4, "Pixel types"): a pixel is a fraction of its type's
full scale, :data:`FULL_SCALE`: uint8 255, uint16 65535, float32 (and float64, API only) 1.0. Float
values outside 0.0..1.0 are legal and clipped to it (as an integer sensor saturates). The network
takes its own units, ``full_scale`` of them at full scale (the model's metadata, ``input`` ->
``full_scale``; runtime/contract.py :data:`~.contract.MODEL_FULL_SCALE` when absent: 255, raw 8-bit
values). The mapping is exact for the scenes that are the same in every type: uint8 ``v``, uint16
``257 * v`` and float32 ``float32(v / 255)`` all become ``v`` bit for bit for a 255-unit model.

Working size: a frame whose longer side exceeds ``max_side`` is box-averaged by the smallest integer
factor ``f`` that brings that side within it (:func:`working_factor`), like the pyramid's own
AveragePool: the network sees ``(H // f, W // f)`` (trailing rows and columns that do not fill a
block are dropped) and boxes come back multiplied by ``f``, exactly, in the frame's own pixels. The
frame is converted and averaged in strips of rows, so no full-size float copy is made when ``f > 1``.
A frame whose longer side is below ``min_side`` (a coarser sonar, or a frame decimated by its driver)
is upsampled by the smallest whole ``u`` that brings it to ``min_side`` or above, never past
``max_side``: each pixel repeated ``u`` x ``u`` times (nearest neighbour: on half-resolution held-out
training frames it finds more than bilinear, docs/EXPERIMENTS.md), the factor is ``1 / u`` and the
boxes come back divided by ``u``. The factor is thus always frame pixels per working pixel.
"""

from __future__ import annotations

import math

import numpy as np

FULL_SCALE = {
    np.dtype(np.uint8): 255.0,
    np.dtype(np.uint16): 65535.0,
    np.dtype(np.float32): 1.0,
    np.dtype(np.float64): 1.0,
}
STRIP_PIXELS = 1 << 20  # frame pixels converted at a time when downscaling (a 4 MiB float32 strip)


def working_factor(
    height: int,
    width: int,
    max_side: int | None,
    min_side: int | None = None,
    max_pixels: int | None = None,
) -> float:
    """Frame pixels per working pixel. Downscaling: the smallest integer ``f`` with
    ``max(height, width) / f <= max_side``, never more than the shorter side (the working frame keeps
    >= 1 pixel). Upsampling: ``1 / u`` for the smallest integer ``u`` with ``max(height, width) * u >=
    min_side``, cut to the largest ``u`` within ``max_side`` and with at most ``max_pixels`` working
    pixels (so no setting makes a working frame larger than the largest legal frame). 1 when the frame
    fits (or both sides are None)."""
    side = max(height, width)
    if max_side is not None and side > max_side:
        return max(1, min(math.ceil(side / max_side), height, width))
    if min_side is None or side >= min_side:
        return 1
    up = math.ceil(min_side / side)
    if max_side is not None:
        up = min(up, max_side // side)
    if max_pixels is not None:
        up = min(up, math.isqrt(max_pixels // (height * width)))
    return 1 if up <= 1 else 1.0 / up


def upsampling(factor: float) -> int:
    """The whole ``u`` of a factor ``1 / u`` below 1 (:func:`working_factor`); 1 otherwise."""
    return round(1.0 / factor) if factor < 1 else 1


def to_units(image: np.ndarray, full_scale: float) -> np.ndarray:
    """A frame (any of :data:`FULL_SCALE`'s dtypes) as a new float32 array in the model's units:
    ``full_scale`` at the type's full scale; floats clipped to 0.0..1.0 first."""
    x = image.astype(np.float32)  # always a copy: scaled in place below
    kind = image.dtype
    if kind == np.uint8:
        if full_scale != 255.0:
            x /= np.float32(255.0 / full_scale)
    elif kind == np.uint16:
        x /= np.float32(65535.0 / full_scale)  # 65535 / 255 = 257: 257 * v / 257 is v exactly
    else:
        np.clip(x, 0.0, 1.0, out=x)
        x *= np.float32(full_scale)  # float32(v / 255) * 255 is v exactly for v = 0..255
    return x


def working_frame(image: np.ndarray, full_scale: float, factor: float) -> np.ndarray:
    """The network's input: float32 in model units (:func:`to_units`); for an integer ``factor`` > 1
    ``(H // factor, W // factor)``, each pixel the mean of a ``factor`` x ``factor`` block
    (runtime/windows.py ``downscale``); for ``1 / u``, ``(H * u, W * u)``, each pixel repeated."""
    if factor < 1:
        u = upsampling(factor)
        return np.repeat(np.repeat(to_units(image, full_scale), u, axis=0), u, axis=1)
    if factor == 1:
        return to_units(image, full_scale)
    factor = int(factor)
    h, w = image.shape[0] // factor, image.shape[1] // factor
    out = np.empty((h, w), np.float32)
    rows = max(1, STRIP_PIXELS // max(w * factor * factor, 1))  # output rows per strip
    for r in range(0, h, rows):
        n = min(rows, h - r)
        strip = to_units(image[r * factor : (r + n) * factor, : w * factor], full_scale)
        out[r : r + n] = strip.reshape(n, factor, w, factor).mean(axis=(1, 3), dtype=np.float32)
    return out


def to_frame(boxes: np.ndarray, factor: float) -> np.ndarray:
    """Working-frame boxes (N, 4) in the frame's own pixels: times ``factor`` (exact for powers of 2;
    an upsampling's ``1 / u``: divided by ``u``)."""
    if factor == 1:
        return boxes
    if factor < 1:
        return np.ascontiguousarray(boxes / np.float32(upsampling(factor)), dtype=np.float32)
    return np.ascontiguousarray(boxes * np.float32(factor), dtype=np.float32)


def bilinear(grid: np.ndarray, ys: np.ndarray, xs: np.ndarray, h: int, w: int) -> np.ndarray:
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
