"""Synthetic Forward-Looking Sonar frames with ground truth, for tests and demos.

A Cartesian fan image like an ARIS frame: the apex lies below the bottom edge, the fan opens upwards,
everything outside it is black. Inside: Rayleigh speckle whose mean falls off with range, and objects as
bright speckled returns (ellipses and bars of several sizes and aspect ratios) each casting an acoustic
shadow away from the apex. Seeded and fast (a 320x480 frame takes a few milliseconds).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np


@dataclass(frozen=True)
class SynthConfig:
    width: int = 320
    height: int = 480
    half_angle_deg: float = 14.0  # half the horizontal field of view
    apex_below: float = 120.0  # pixels from the bottom edge down to the fan apex
    near_margin: float = 15.0  # the fan's near arc lies this far above the bottom edge
    far_margin: float = 25.0  # and its far arc this far below the top edge
    metres_per_pixel: float = 0.012
    min_objects: int = 1
    max_objects: int = 5
    min_size: float = 12.0  # object box side limits in pixels
    max_size: float = 160.0
    background: float = 40.0  # mean speckle level at the near arc
    falloff: float = 0.5  # fraction of the background left at the far arc


@dataclass(frozen=True)
class SynthFrame:
    image: np.ndarray  # (H, W) uint8
    boxes: np.ndarray  # (N, 4) float32 xyxy pixels
    apex_x: float
    apex_y: float
    metres_per_pixel: float


@lru_cache(maxsize=8)
def _polar(cfg: SynthConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
    ax, ay = cfg.width / 2.0, cfg.height + cfg.apex_below
    yy, xx = np.mgrid[0 : cfg.height, 0 : cfg.width].astype(np.float32)  # (H, W) each
    rng_px = np.hypot(xx - ax, ay - yy)
    bearing = np.degrees(np.arctan2(xx - ax, ay - yy))
    r_min = cfg.apex_below + cfg.near_margin
    r_max = cfg.height + cfg.apex_below - cfg.far_margin
    fan = (np.abs(bearing) <= cfg.half_angle_deg) & (rng_px >= r_min) & (rng_px <= r_max)
    gain = (1.0 - (1.0 - cfg.falloff) * (rng_px - r_min) / (r_max - r_min)).astype(np.float32)
    return rng_px, bearing, fan & (gain > 0), r_min, r_max


def synth_frame(seed: int | np.random.Generator = 0, config: SynthConfig | None = None) -> SynthFrame:
    """Make one synthetic frame; the same seed and config give the same frame."""
    cfg = config or SynthConfig()
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    rng_px, bearing, fan, r_min, r_max = _polar(cfg)
    gain = 1.0 - (1.0 - cfg.falloff) * (rng_px - r_min) / (r_max - r_min)
    img = rng.rayleigh(cfg.background * 0.8, size=(cfg.height, cfg.width)).astype(np.float32) * gain
    boxes: list[tuple[float, float, float, float]] = []
    shadows: list[tuple[np.ndarray, float]] = []
    returns: list[tuple[int, int, int, int, np.ndarray, np.ndarray]] = []
    n = int(rng.integers(cfg.min_objects, cfg.max_objects + 1))
    for _ in range(50):
        if len(boxes) == n:
            break
        size = float(np.exp(rng.uniform(np.log(cfg.min_size * 1.5), np.log(cfg.max_size))))
        aspect = float(np.exp(rng.uniform(np.log(0.25), np.log(4.0))))  # w / h
        w = float(np.clip(size * np.sqrt(aspect), cfg.min_size, cfg.width * 0.8))
        h = float(np.clip(size / np.sqrt(aspect), cfg.min_size, cfg.height * 0.6))
        cx = rng.uniform(w / 2, cfg.width - w / 2)
        cy = rng.uniform(h / 2 + cfg.far_margin, cfg.height - cfg.near_margin - h / 2)
        x1, y1, x2, y2 = int(cx - w / 2), int(cy - h / 2), int(np.ceil(cx + w / 2)), int(np.ceil(cy + h / 2))
        if not fan[int(cy), int(cx)]:
            continue
        if boxes and max(_overlap(b, (x1, y1, x2, y2)) for b in boxes) > 0.1:
            continue
        sub = (slice(y1, y2), slice(x1, x2))
        yy, xx = np.ogrid[y1:y2, x1:x2]
        if rng.random() < 0.5:  # ellipse
            inside = ((xx + 0.5 - cx) / (w / 2)) ** 2 + ((yy + 0.5 - cy) / (h / 2)) ** 2 <= 1.0
        else:  # bar: a filled rectangle, brighter on the side facing the sonar
            inside = np.ones((y2 - y1, x2 - x1), bool)
        inside &= fan[sub]
        if inside.sum() < 0.3 * (x2 - x1) * (y2 - y1):
            continue
        ys, xs = np.nonzero(inside)
        x1, x2, y1, y2 = x1 + xs.min(), x1 + xs.max() + 1, y1 + ys.min(), y1 + ys.max() + 1
        # Acoustic shadow: pixels behind the object (further in range, same bearings) go dark.
        b_lo, b_hi = bearing[sub][inside].min(), bearing[sub][inside].max()
        r_far = rng_px[sub][inside].max()
        shadow_len = rng.uniform(0.5, 2.0) * max(w, h)
        shadow = (bearing >= b_lo) & (bearing <= b_hi) & (rng_px > r_far) & (rng_px < r_far + shadow_len)
        shadows.append((shadow, rng.uniform(0.1, 0.35)))
        level = rng.uniform(2.5, 5.0) * cfg.background
        ret = rng.rayleigh(level * 0.7, size=inside.shape).astype(np.float32)
        ins = inside[ys.min() : ys.max() + 1, xs.min() : xs.max() + 1]
        returns.append((y1, y2, x1, x2, ins, ret[ys.min() : ys.max() + 1, xs.min() : xs.max() + 1][ins]))
        boxes.append((float(x1), float(y1), float(x2), float(y2)))
    for shadow, factor in shadows:  # every shadow first, so no object sits in another's shadow
        img[shadow] *= factor
    for y1, y2, x1, x2, ins, ret in returns:
        patch = img[y1:y2, x1:x2]
        patch[ins] = np.maximum(patch[ins], ret)
    img[~fan] = 0.0
    image = np.clip(img, 0, 255).astype(np.uint8)
    return SynthFrame(
        image=image,
        boxes=np.asarray(boxes, np.float32).reshape(-1, 4),
        apex_x=cfg.width / 2.0,
        apex_y=cfg.height + cfg.apex_below,
        metres_per_pixel=cfg.metres_per_pixel,
    )


def _overlap(a, b) -> float:
    """Intersection over the smaller box's area."""
    iw = min(a[2], b[2]) - max(a[0], b[0])
    ih = min(a[3], b[3]) - max(a[1], b[1])
    if iw <= 0 or ih <= 0:
        return 0.0
    return iw * ih / min((a[2] - a[0]) * (a[3] - a[1]), (b[2] - b[0]) * (b[3] - b[1]))
