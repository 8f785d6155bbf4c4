"""Polar-to-Cartesian ("fan") conversion of beamformed sonar samples, for any sonar.

Input: samples ``(n_ranges, n_beams)`` (uint8, uint16 or float32), one bearing per beam column and
one range per sample row. Output: an ``(H, W)`` image of the same dtype with the fan apex at the
bottom centre, the boresight pointing up, zeros outside the fan, and the
:class:`~sonar_proposals.protocol.FanGeometry` that makes ``FanGeometry.range_bearing`` give each
pixel's range and bearing (PROTOCOL.md section 4).

Bearings are degrees or radians (``unit="deg"`` / ``"rad"``), clockwise-positive like
``FanGeometry`` (negative to port, the image's left), strictly monotonic in either order. Each beam
owns an angular cell: edges halfway between neighbouring beam centres, the outer edges half a beam
spacing beyond the outermost centres. Ranges are either cell centres (strictly monotonic, edges
placed the same way) or a window ``range_start``..``range_stop`` split into ``n_ranges`` equal cells.

Resampling is nearest-cell: a pixel takes the sample of the (range cell, beam cell) that contains
its centre. Reasons: a beam is an angular cell, not a point, so interpolating across beams would
invent values between beams; nearest keeps the raw sample values (the model sees the sonar's own
intensity statistics, any dtype, no rounding); and the whole conversion is one gather through a
lookup table precomputed once per geometry (:func:`fan_map`, cached), so a frame costs well under a
millisecond for an ARIS frame at the default size.

Output size: exactly one of ``metres_per_pixel``, ``height`` or ``width``; none gives
``height=DEFAULT_HEIGHT`` (480 rows, the height of the Cartesian ARIS frames the bundled model was
trained on, in which the fan fills the image height).
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import numpy as np

from ...protocol import MAX_HEIGHT, MAX_PIXELS, MAX_WIDTH, FanGeometry
from ..errors import ConfigError, ImageError

__all__ = ["DEFAULT_HEIGHT", "FanMap", "cell_edges", "fan_map", "polar_to_fan"]

DEFAULT_HEIGHT = 480
"""Output height in pixels when no resolution is given."""

_DTYPES = (np.dtype(np.uint8), np.dtype(np.uint16), np.dtype(np.float32))
_CACHE_SIZE = 16
_BUILD_PIXELS = 1 << 20
_cache: OrderedDict[tuple, FanMap] = OrderedDict()
_cache_lock = threading.Lock()


@dataclass(frozen=True, eq=False)
class FanMap:
    """Precomputed pixel -> sample lookup for one polar geometry and output size.

    ``lut`` is ``(H, W)`` int32: the index into the row-major flattened samples of the cell that
    contains the pixel's centre, or ``n_ranges * n_beams`` for pixels outside the fan.
    """

    n_ranges: int
    n_beams: int
    lut: np.ndarray
    geometry: FanGeometry

    @property
    def shape(self) -> tuple[int, int]:
        """Output image shape ``(H, W)``."""
        return int(self.lut.shape[0]), int(self.lut.shape[1])

    @property
    def mask(self) -> np.ndarray:
        """Boolean ``(H, W)``: True for pixels inside the fan."""
        return self.lut != self.n_ranges * self.n_beams

    def convert(self, samples: Any) -> np.ndarray:
        """The fan image of ``samples`` ``(n_ranges, n_beams)``; same dtype, zeros outside the fan."""
        a = np.asarray(samples)
        if a.shape != (self.n_ranges, self.n_beams):
            raise ImageError(
                f"samples have shape {a.shape}, this fan map needs {(self.n_ranges, self.n_beams)}"
            )
        if a.dtype.newbyteorder("=") not in _DTYPES:
            raise ImageError(f"samples must be uint8, uint16 or float32, got {a.dtype}")
        buf = np.empty(a.size + 1, dtype=a.dtype.newbyteorder("="))
        buf[:-1] = a.reshape(-1)
        buf[-1] = 0
        return buf[self.lut]


def cell_edges(centres: Any, what: str) -> np.ndarray:
    """Cell edges (n + 1, float64, increasing) around strictly increasing ``centres`` (n >= 2).

    Inner edges lie halfway between neighbouring centres, the outer ones half a spacing beyond.
    """
    c = np.asarray(centres, dtype=np.float64)
    if c.ndim != 1 or c.size < 2:
        raise ConfigError(f"{what} must be a 1-D array of at least 2 values, got shape {c.shape}")
    if not np.isfinite(c).all():
        raise ConfigError(f"{what} must be finite")
    d = np.diff(c)
    if not (d > 0).all():
        raise ConfigError(f"{what} must be strictly monotonic")
    edges = np.empty(c.size + 1)
    edges[1:-1] = (c[:-1] + c[1:]) / 2.0
    edges[0] = c[0] - d[0] / 2.0
    edges[-1] = c[-1] + d[-1] / 2.0
    return edges


def _increasing(values: Any, what: str) -> tuple[np.ndarray, bool]:
    """``values`` as float64, reversed when decreasing; and whether it was reversed."""
    v = np.asarray(values, dtype=np.float64)
    flip = v.ndim == 1 and v.size >= 2 and bool(v[0] > v[-1])
    return (v[::-1] if flip else v), flip


def _range_edges(
    ranges: Any, range_start: float | None, range_stop: float | None, n_ranges: int | None
) -> tuple[np.ndarray, bool]:
    if ranges is not None:
        if range_start is not None or range_stop is not None:
            raise ConfigError("give either ranges or range_start/range_stop, not both")
        r, flip = _increasing(ranges, "ranges")
        edges = cell_edges(r, "ranges")
        if n_ranges is not None and n_ranges != r.size:
            raise ConfigError(f"{r.size} ranges for {n_ranges} range samples")
        return edges, flip
    if range_start is None or range_stop is None or n_ranges is None:
        raise ConfigError("give ranges, or range_start, range_stop and the number of range samples")
    start, stop = float(range_start), float(range_stop)
    if not (math.isfinite(start) and math.isfinite(stop) and 0 <= start < stop):
        raise ConfigError(f"need 0 <= range_start < range_stop, got {start!r}..{stop!r}")
    if isinstance(n_ranges, bool) or not isinstance(n_ranges, (int, np.integer)) or n_ranges < 1:
        raise ConfigError(f"number of range samples must be an int >= 1, got {n_ranges!r}")
    return np.linspace(start, stop, int(n_ranges) + 1), False


def _bearing_edges(bearings: Any, unit: str) -> tuple[np.ndarray, bool]:
    if unit not in ("deg", "rad"):
        raise ConfigError(f"bearing unit must be 'deg' or 'rad', got {unit!r}")
    b, flip = _increasing(bearings, "bearings")
    if unit == "rad":
        b = np.degrees(b)
    edges = cell_edges(b, "bearings")
    if edges[0] < -180.0 or edges[-1] > 180.0:
        raise ConfigError(f"beam cells must lie within -180..180 deg, got {edges[0]:.3f}..{edges[-1]:.3f}")
    return edges, flip


def _scale(
    half_width: float, depth: float, metres_per_pixel: float | None, height: int | None, width: int | None
) -> float:
    given = [v is not None for v in (metres_per_pixel, height, width)]
    if sum(given) > 1:
        raise ConfigError("give at most one of metres_per_pixel, height and width")
    if metres_per_pixel is not None:
        m = float(metres_per_pixel)
        if not (math.isfinite(m) and m > 0):
            raise ConfigError(f"metres_per_pixel must be finite and > 0, got {metres_per_pixel!r}")
        return m
    for name, v in (("height", height), ("width", width)):
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1):
            raise ConfigError(f"{name} must be an int >= 1, got {v!r}")
    if width is not None:
        return 2.0 * half_width / int(width)
    return depth / int(height if height is not None else DEFAULT_HEIGHT)


def _ceil(v: float) -> int:
    """Pixels needed to hold ``v`` pixels' worth, forgiving float noise just above an integer."""
    return max(1, math.ceil(v - 1e-6))


def _build(
    b_edges: np.ndarray, b_flip: bool, r_edges: np.ndarray, r_flip: bool, m: float, half_w: float, dys: tuple
) -> FanMap:
    dy_min, dy_max = dys
    w, h = _ceil(2.0 * half_w / m), _ceil((dy_max - dy_min) / m)
    if w > MAX_WIDTH or h > MAX_HEIGHT or w * h > MAX_PIXELS:
        raise ConfigError(
            f"fan image would be {w}x{h} pixels (limits {MAX_WIDTH}x{MAX_HEIGHT}, {MAX_PIXELS} pixels); "
            "use a coarser resolution"
        )
    geometry = FanGeometry(apex_x=w / 2.0, apex_y=dy_max / m, metres_per_pixel=m, orientation_deg=0.0)
    n_r, n_b = r_edges.size - 1, b_edges.size - 1
    x = np.arange(w, dtype=np.float64)[None, :] + 0.5
    lut = np.empty((h, w), dtype=np.int32)
    rows = max(1, _BUILD_PIXELS // w)  # bounded temporaries even for a 4096 x 4096 output
    for r0 in range(0, h, rows):
        y = np.arange(r0, min(h, r0 + rows), dtype=np.float64)[:, None] + 0.5
        rng, brg = geometry.range_bearing(x, y)
        ri = np.searchsorted(r_edges, rng, side="right") - 1
        bi = np.searchsorted(b_edges, brg, side="right") - 1
        inside = (ri >= 0) & (ri < n_r) & (bi >= 0) & (bi < n_b)
        if r_flip:
            ri = n_r - 1 - ri
        if b_flip:
            bi = n_b - 1 - bi
        lut[r0 : r0 + rows] = np.where(inside, ri * n_b + bi, n_r * n_b)
    lut.setflags(write=False)
    return FanMap(n_ranges=n_r, n_beams=n_b, lut=lut, geometry=geometry)


def fan_map(
    bearings: Any,
    *,
    unit: str,
    ranges: Any = None,
    range_start: float | None = None,
    range_stop: float | None = None,
    n_ranges: int | None = None,
    metres_per_pixel: float | None = None,
    height: int | None = None,
    width: int | None = None,
) -> FanMap:
    """The (cached) :class:`FanMap` for a polar geometry and output resolution.

    Args:
        bearings: one bearing per beam column (``unit`` "deg" or "rad"), clockwise-positive,
            strictly monotonic in either order; at least 2.
        ranges: one range (m) per sample row, cell centres, strictly monotonic; or else
        range_start, range_stop, n_ranges: the window (m) and its number of equal range cells.
        metres_per_pixel, height, width: at most one; none means ``height=DEFAULT_HEIGHT``.

    Raises ConfigError for invalid geometry or an output larger than a Frame may be.
    """
    b_edges, b_flip = _bearing_edges(bearings, unit)
    r_edges, r_flip = _range_edges(ranges, range_start, range_stop, n_ranges)
    r_lo, r_hi = max(float(r_edges[0]), 0.0), float(r_edges[-1])
    if not r_hi > 0:
        raise ConfigError(f"the range window must reach beyond 0 m, got {r_edges[0]!r}..{r_hi!r}")
    a, b = float(b_edges[0]), float(b_edges[-1])
    angles = np.radians([a, b, *(t for t in (-180.0, -90.0, 0.0, 90.0, 180.0) if a < t < b)])
    radii = np.array([r_lo, r_hi])[:, None]
    dx, dy = radii * np.sin(angles), radii * np.cos(angles)
    half_w = float(np.abs(dx).max())
    dys = (float(dy.min()), float(dy.max()))
    m = _scale(half_w, dys[1] - dys[0], metres_per_pixel, height, width)
    key = (b_edges.tobytes(), b_flip, r_edges.tobytes(), r_flip, m)
    with _cache_lock:
        hit = _cache.get(key)
        if hit is not None:
            _cache.move_to_end(key)
            return hit
    fmap = _build(b_edges, b_flip, r_edges, r_flip, m, half_w, dys)
    with _cache_lock:
        _cache[key] = fmap
        while len(_cache) > _CACHE_SIZE:
            _cache.popitem(last=False)
    return fmap


def polar_to_fan(
    samples: Any,
    bearings: Any,
    *,
    unit: str,
    ranges: Any = None,
    range_start: float | None = None,
    range_stop: float | None = None,
    metres_per_pixel: float | None = None,
    height: int | None = None,
    width: int | None = None,
) -> tuple[np.ndarray, FanGeometry]:
    """Fan image (same dtype as ``samples``) and its geometry; arguments as for :func:`fan_map`."""
    a = np.asarray(samples)
    if a.ndim != 2:
        raise ImageError(f"samples must be 2-D (n_ranges, n_beams), got shape {a.shape}")
    if np.shape(bearings) != (a.shape[1],):
        raise ConfigError(f"{np.size(bearings)} bearings for {a.shape[1]} beam columns")
    fmap = fan_map(
        bearings,
        unit=unit,
        ranges=ranges,
        range_start=range_start,
        range_stop=range_stop,
        n_ranges=a.shape[0],
        metres_per_pixel=metres_per_pixel,
        height=height,
        width=width,
    )
    return fmap.convert(a), fmap.geometry
