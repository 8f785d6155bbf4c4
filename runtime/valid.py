"""The valid region of a frame: the pixels where the sonar has data (its fan). numpy only.

Three ways to know it, from the most to the least exact:

- **A polar fan** (:func:`fan_mask`): a geometry (runtime/sources/fan.py makes one for ARIS recordings
  and ProjectedSonarImage beams) and the fan's range and bearing window. A pixel is inside when its
  centre's range ``r`` and bearing ``b`` (``FanGeometry.range_bearing``) satisfy ``r_lo <= r < r_hi``
  and ``b_lo <= b < b_hi``, the same rule as the fan lookup table (``FanMap.mask``), so the two agree
  pixel for pixel. Cached per (geometry, shape, window).
- **A frame with a FanGeometry and no window** (a Frame received over Zenoh, a bag's frame): the
  polar hull of its non-zero pixels, i.e. :func:`fan_mask` over the smallest range and bearing window
  that holds every non-zero pixel's centre (closed at both ends). Dark water inside the fan is inside
  the hull; a fan image whose samples are all non-zero gives exactly ``FanMap.mask``.
  :class:`RegionCache` keeps one hull per (geometry, shape) and widens it when a later frame has a
  non-zero pixel outside it (it never shrinks), so the mask is computed once per geometry.
- **A frame without geometry** (PNG, sensor_msgs Image): :func:`span_mask`, the pixels lying both
  between the first and the last non-zero pixel of their row and between the first and the last
  non-zero pixel of their column. A fan of aperture below 180 degrees with its apex outside the image
  (or on its edge) meets every column in one interval, so dark water inside the fan (a gap in a row or
  a column with non-zero pixels on both sides) is kept, and the black below the near arc (outside the
  column intervals) is not. On the 249 val frames all 511 object boxes' centres lie inside it (94.0%
  of their pixels: boxes reach past the fan's edge), and 0.001% of its pixels are zero.

A frame with no non-zero pixel has an empty region (the engine then returns no proposals). A frame
whose region is smaller than the frame (a fan in a wider black canvas) is proposed on
:func:`fan_crop`'s part of it (runtime/engine.py).
"""

from __future__ import annotations

import threading
from collections import OrderedDict

import numpy as np

from ..protocol.messages import FanGeometry
from .pixels import to_frame, upsampling

__all__ = [
    "FanTest",
    "InsideCache",
    "RegionCache",
    "Window",
    "block_mask",
    "centre_cells",
    "centres_inside",
    "fan_mask",
    "flip_boxes",
    "in_window",
    "polar_grid",
    "range_runs_down",
    "span_mask",
]

_CACHE_SIZE = 8
_lock = threading.Lock()
_grids: OrderedDict[tuple, tuple[np.ndarray, np.ndarray]] = OrderedDict()
_fans: OrderedDict[tuple, np.ndarray] = OrderedDict()


def _geometry_key(g: FanGeometry, shape: tuple[int, int]) -> tuple:
    return (float(g.apex_x), float(g.apex_y), float(g.metres_per_pixel), float(g.orientation_deg), *shape)


def _cached(cache: OrderedDict, key: tuple, make):
    with _lock:
        hit = cache.get(key)
        if hit is not None:
            cache.move_to_end(key)
            return hit
    value = make()
    with _lock:
        cache[key] = value
        while len(cache) > _CACHE_SIZE:
            cache.popitem(last=False)
    return value


def polar_grid(geometry: FanGeometry, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Range (m) and bearing (deg) of every pixel centre of a ``shape`` frame: two float64 (H, W)
    arrays, read-only, cached per (geometry, shape)."""

    def make():
        h, w = shape
        x = np.arange(w, dtype=np.float64)[None, :] + 0.5
        y = np.arange(h, dtype=np.float64)[:, None] + 0.5
        r, b = geometry.range_bearing(x, y)
        r, b = np.broadcast_to(r, shape).copy(), np.broadcast_to(b, shape).copy()
        r.setflags(write=False)
        b.setflags(write=False)
        return r, b

    return _cached(_grids, _geometry_key(geometry, shape), make)


def fan_mask(
    geometry: FanGeometry,
    shape: tuple[int, int],
    ranges: tuple[float, float],
    bearings: tuple[float, float],
    closed: bool = False,
) -> np.ndarray:
    """Bool (H, W), read-only: pixels whose centre lies in the polar window ``ranges`` (m) x
    ``bearings`` (deg), half-open (``lo <= v < hi``, as ``FanMap``) or ``closed`` (``lo <= v <= hi``).
    Cached per (geometry, shape, window)."""

    def make():
        r, b = polar_grid(geometry, shape)
        if closed:
            m = (r >= ranges[0]) & (r <= ranges[1]) & (b >= bearings[0]) & (b <= bearings[1])
        else:
            m = (r >= ranges[0]) & (r < ranges[1]) & (b >= bearings[0]) & (b < bearings[1])
        m.setflags(write=False)
        return m

    key = (*_geometry_key(geometry, shape), *map(float, ranges), *map(float, bearings), closed)
    return _cached(_fans, key, make)


Window = tuple[float, float, float, float]  # (range_lo, range_hi, bearing_lo, bearing_hi), closed


def _hull(nonzero: np.ndarray, geometry: FanGeometry) -> tuple[np.ndarray, Window | None]:
    """The closed polar window of the non-zero pixels' centres, as a mask, and the window itself."""
    if not nonzero.any():
        return np.zeros(nonzero.shape, bool), None
    r, b = polar_grid(geometry, nonzero.shape)
    rs, bs = r[nonzero], b[nonzero]
    w = (float(rs.min()), float(rs.max()), float(bs.min()), float(bs.max()))
    return fan_mask(geometry, nonzero.shape, w[:2], w[2:], closed=True), w


def in_window(geometry: FanGeometry, window: Window, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bool: points (pixel coordinates) whose range and bearing lie in the closed polar ``window``."""
    r, b = geometry.range_bearing(x, y)
    return (r >= window[0]) & (r <= window[1]) & (b >= window[2]) & (b <= window[3])


def span_mask(image: np.ndarray) -> np.ndarray:
    """Bool (H, W): pixels between the first and last non-zero pixel of both their row and their
    column (module docstring). All False for a frame without a non-zero pixel."""
    nz = np.asarray(image) != 0
    h, w = nz.shape
    rows, cols = nz.any(axis=1), nz.any(axis=0)
    # first and last non-zero index of each row / column (rows without one: an empty span), as the
    # narrowest integers that hold them, so the four comparisons below move little memory
    it = np.int16 if max(h, w) < 2**15 else np.int64
    r_lo = np.where(rows, nz.argmax(axis=1), w).astype(it)
    r_hi = np.where(rows, w - 1 - nz[:, ::-1].argmax(axis=1), -1).astype(it)
    c_lo = np.where(cols, nz.argmax(axis=0), h).astype(it)
    c_hi = np.where(cols, h - 1 - nz[::-1].argmax(axis=0), -1).astype(it)
    xs, ys = np.arange(w, dtype=it)[None, :], np.arange(h, dtype=it)[:, None]
    out = xs >= r_lo[:, None]
    out &= xs <= r_hi[:, None]
    out &= ys >= c_lo[None, :]
    out &= ys <= c_hi[None, :]
    return out


def fan_crop(valid: np.ndarray, margin: int, align: int) -> tuple[int, int, int, int] | None:
    """The part of a frame the network needs to see, ``(y0, y1, x0, x1)``: the bounding box of the
    valid region grown by ``margin`` pixels on each side, its top-left corner moved up and left to a
    multiple of ``align`` (so the pyramid's cells fall where they fall in the whole frame), within the
    frame; None when that is the whole frame or the region is empty. A fan drawn in a wider black
    canvas is then proposed at the resolution of the fan, not scaled down with the canvas."""
    rows, cols = np.flatnonzero(valid.any(axis=1)), np.flatnonzero(valid.any(axis=0))
    if len(rows) == 0:
        return None
    h, w = valid.shape
    y0, y1, x0, x1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
    y0, x0 = max(0, y0 - margin) // align * align, max(0, x0 - margin) // align * align
    y1, x1 = min(h, y1 + margin), min(w, x1 + margin)
    return None if (y0, y1, x0, x1) == (0, h, 0, w) else (y0, y1, x0, x1)


class RegionCache:
    """The valid region of each frame an engine sees (module docstring): with a geometry, the polar
    hull of the non-zero pixels, kept per (geometry, shape) and widened when needed; without one,
    :func:`span_mask` of the frame. Thread-safe; at most :data:`_CACHE_SIZE` geometries kept."""

    def __init__(self) -> None:
        self._hulls: OrderedDict[tuple, tuple[np.ndarray, Window | None]] = OrderedDict()
        self._lock = threading.Lock()

    def region(self, image: np.ndarray, geometry: FanGeometry | None = None) -> np.ndarray:
        """Bool (H, W) valid region of ``image`` (do not write to it)."""
        return span_mask(image) if geometry is None else self.hull(image, geometry)[0]

    def hull(self, image: np.ndarray, geometry: FanGeometry) -> tuple[np.ndarray, Window | None]:
        """The polar hull of a frame with geometry: its mask and its window (None: no valid pixel)."""
        nz = np.asarray(image) != 0
        key = _geometry_key(geometry, nz.shape)
        with self._lock:
            hit = self._hulls.get(key)
            if hit is not None:
                self._hulls.move_to_end(key)
        if hit is not None and not (nz & ~hit[0]).any():
            return hit
        if hit is not None:
            nz |= hit[0]  # widen: the hull of this frame's pixels and every earlier frame's
        hit = _hull(nz, geometry)
        with self._lock:
            self._hulls[key] = hit
            while len(self._hulls) > _CACHE_SIZE:
                self._hulls.popitem(last=False)
        return hit


def block_mask(mask: np.ndarray, factor: float) -> np.ndarray:
    """The mask of a working frame box-averaged by ``factor`` (runtime/pixels.py): a working pixel is
    valid when at least half of its ``factor`` x ``factor`` block is; upsampled by ``1 / u``: each
    pixel repeated as the frame's are."""
    if factor == 1:
        return mask
    if factor < 1:
        u = upsampling(factor)
        return np.repeat(np.repeat(mask, u, axis=0), u, axis=1)
    factor = int(factor)
    h, w = mask.shape[0] // factor, mask.shape[1] // factor
    blocks = mask[: h * factor, : w * factor].reshape(h, factor, w, factor)
    return blocks.mean(axis=(1, 3)) >= 0.5


def centres_inside(boxes: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Bool (N,): the centre of each box (xyxy, ``mask``'s pixels) lies on a True pixel of ``mask``
    (a centre on a pixel boundary belongs to the pixel right of / below it; outside the frame: False)."""
    pos, cell = centre_cells(boxes, mask.shape)
    out = np.zeros(np.asarray(boxes).reshape(-1, 4).shape[0], bool)
    out[pos] = mask.reshape(-1)[cell]
    return out


def centre_cells(boxes: np.ndarray, shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """The indices of the boxes (xyxy) centred inside a frame of ``shape`` and the flat index of the
    pixel each is centred on (:func:`centres_inside`'s rule)."""
    b = np.asarray(boxes, np.float32).reshape(-1, 4)
    h, w = shape
    cx = np.floor((b[:, 0] + b[:, 2]) * np.float32(0.5)).astype(np.int64)
    cy = np.floor((b[:, 1] + b[:, 3]) * np.float32(0.5)).astype(np.int64)
    pos = np.flatnonzero((cx >= 0) & (cx < w) & (cy >= 0) & (cy < h))
    return pos, cy[pos] * w + cx[pos]


class FanTest:
    """Which boxes are centred inside a frame's valid region: on a True pixel of its mask or, for a
    frame with geometry and a polar window, at a range and bearing inside that window (exact: a
    centre inside a valid pixel but past the fan's edge is outside). ``flipped``: the frame's height
    when the boxes are in the frame flipped top to bottom (the geometry is the unflipped frame's)."""

    def __init__(
        self,
        mask: np.ndarray,
        geometry: FanGeometry | None = None,
        window: Window | None = None,
        flipped: int | None = None,
    ) -> None:
        self.mask, self.geometry, self.window, self.flipped = mask, geometry, window, flipped
        if geometry is not None and window is not None:
            self.key: tuple = ("polar", _geometry_key(geometry, mask.shape), window, flipped)
        else:
            self.key = ("mask", mask.shape, hash(np.packbits(mask).tobytes()))

    def __call__(self, boxes: np.ndarray) -> np.ndarray:
        """Bool (N,) for boxes (N, 4) xyxy in the frame's pixels."""
        if self.geometry is None or self.window is None:
            return centres_inside(boxes, self.mask)
        b = np.asarray(boxes, np.float64).reshape(-1, 4)
        cx, cy = (b[:, 0] + b[:, 2]) / 2.0, (b[:, 1] + b[:, 3]) / 2.0
        if self.flipped is not None:
            cy = self.flipped - cy
        return np.asarray(in_window(self.geometry, self.window, cx, cy), bool).reshape(-1)


class InsideCache:
    """Indices of the windows of a cached window table centred inside a region (:class:`FanTest`),
    kept for the last ``size`` (table, region) pairs."""

    def __init__(self, size: int = _CACHE_SIZE) -> None:
        self.size = size
        self._idx: OrderedDict[tuple, np.ndarray] = OrderedDict()
        self._centres: OrderedDict[tuple, tuple[np.ndarray, np.ndarray, np.ndarray]] = OrderedDict()

    def get(self, test: FanTest, boxes: np.ndarray, factor: float) -> np.ndarray:
        """``boxes``: the table, in working pixels (``factor``: working to frame pixels)."""
        key = (test.key, factor, boxes.shape[0])
        hit = self._idx.get(key)
        if hit is not None:
            self._idx.move_to_end(key)
            return hit
        if test.geometry is None or test.window is None:  # a mask: its pixels at the table's centres
            pos, cell = self._cells(boxes, factor, test.mask.shape)
            idx = pos[test.mask.reshape(-1)[cell]]
        else:
            idx = np.flatnonzero(test(to_frame(boxes, factor)))
        self._idx[key] = idx
        while len(self._idx) > self.size:
            self._idx.popitem(last=False)
        return idx

    def _cells(
        self, boxes: np.ndarray, factor: float, shape: tuple[int, ...]
    ) -> tuple[np.ndarray, np.ndarray]:
        """:func:`centre_cells` of a window table, kept per table, factor and frame shape."""
        key = (id(boxes), boxes.shape[0], factor, shape)
        hit = self._centres.get(key)
        if hit is not None and hit[0] is boxes:
            self._centres.move_to_end(key)
            return hit[1], hit[2]
        pos, cell = centre_cells(to_frame(boxes, factor), shape)
        self._centres[key] = (boxes, pos, cell)  # the table is kept alive with its entry: ids stay unique
        while len(self._centres) > self.size:
            self._centres.popitem(last=False)
        return pos, cell


def range_runs_down(given: bool | None, geometry: FanGeometry | None, height: int) -> bool:
    """Whether range runs down a frame: ``given`` when not None (``ProposalConfig.range_down``), else
    the geometry's apex lies above the frame's middle row (no geometry: False)."""
    if given is not None:
        return given
    return geometry is not None and float(geometry.apex_y) < height / 2.0


def flip_boxes(boxes: np.ndarray, height: int) -> np.ndarray:
    """Boxes (N, 4) of a frame flipped top to bottom, in the unflipped frame's pixels (a new array)."""
    out = np.array(boxes, np.float32, copy=True).reshape(-1, 4)
    out[:, 1], out[:, 3] = height - boxes[:, 3], height - boxes[:, 1]
    return out
