"""Intensity normalisation: what a pixel value means to a model that asks for it. numpy only.

A model whose metadata names an intensity normalisation (runtime/contract.py :data:`~.contract.INTENSITY_KEY`,
written by ``export-onnx --intensity``) is fed, per frame, the working frame mapped by
:meth:`Intensity.apply`: ``center + spread * (x - median) / (p_high - p_low)`` on the valid pixels
(runtime/valid.py: the fan), ``outside`` on the others, the statistics taken over the valid pixels
only. The trainers call the same :meth:`Intensity.apply` on their numpy frames, so training and
inference see the same numbers. A model without the key is fed the working frame as it is.

Percentiles are numpy's default ("linear": the order statistics interpolated at ``p / 100 * (n - 1)``),
which commute with any increasing affine map, so ``apply(a * x + b) == apply(x)`` for ``a > 0`` up to
float rounding (tests/runtime/test_normalize.py). Integer-valued frames (every uint8 frame, and uint16
frames on a 255-unit model) take them from a histogram of the valid pixels (one pass, no sort), others
from ``np.percentile``; the two agree exactly on integer data.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass

import numpy as np

from .contract import (
    INTENSITY_CENTER,
    INTENSITY_HIGH,
    INTENSITY_LOW,
    INTENSITY_MIN_RANGE,
    INTENSITY_NAME,
    INTENSITY_OUTSIDE,
    INTENSITY_SPREAD,
    INTENSITY_VERSION,
)
from .errors import ConfigError

__all__ = ["Intensity", "percentiles"]

_HIST_MAX = 1 << 16  # integer-valued frames up to this value use a histogram


@dataclass(frozen=True)
class Intensity:
    """One intensity normalisation (runtime/contract.py); validated on construction."""

    low: float = INTENSITY_LOW
    high: float = INTENSITY_HIGH
    center: float = INTENSITY_CENTER
    spread: float = INTENSITY_SPREAD
    outside: float = INTENSITY_OUTSIDE
    min_range: float = INTENSITY_MIN_RANGE
    name: str = INTENSITY_NAME
    version: int = INTENSITY_VERSION

    def __post_init__(self) -> None:
        if self.name != INTENSITY_NAME or self.version != INTENSITY_VERSION:
            raise ConfigError(
                f"intensity normalisation {self.name!r} version {self.version!r} unknown "
                f"(this runtime applies {INTENSITY_NAME!r} version {INTENSITY_VERSION})"
            )
        values = (self.low, self.high, self.center, self.spread, self.outside, self.min_range)
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in values):
            raise ConfigError(f"intensity parameters must be finite numbers, got {values}")
        if not 0.0 <= self.low <= 50.0 <= self.high <= 100.0 or self.low == self.high:
            raise ConfigError(
                f"intensity percentiles need 0 <= low <= 50 <= high <= 100, low < high, got {self.low}, {self.high}"
            )
        if self.spread <= 0 or self.min_range <= 0:
            raise ConfigError(
                f"intensity spread and min_range must be > 0, got {self.spread}, {self.min_range}"
            )

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> Intensity:
        """Parse the metadata value; ConfigError (one line) when it is not a valid normalisation."""
        try:
            d = json.loads(text)
            if not isinstance(d, dict):
                raise TypeError(f"a JSON {type(d).__name__}, not an object")
            return cls(**d)
        except (ValueError, TypeError) as exc:
            raise ConfigError(f"invalid intensity metadata ({exc})") from None

    def stats(self, x: np.ndarray, valid: np.ndarray | None = None) -> tuple[float, float]:
        """(median, p_high - p_low) of the valid pixels of ``x``; (0, 0) when there are none."""
        v = x if valid is None else x[valid]
        if v.size == 0:
            return 0.0, 0.0
        lo, med, hi = percentiles(v, (self.low, 50.0, self.high))
        return med, hi - lo

    def apply(self, x: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
        """``x`` (float32 (H, W), model units) normalised: a new float32 array. ``valid``: bool (H, W)
        (None: every pixel). A frame without valid pixels becomes ``outside`` everywhere; a flat fan
        (a range below ``min_range``, e.g. a fan saturated beyond its upper percentile) is divided by
        ``min_range`` instead."""
        x = np.asarray(x, np.float32)
        return self._map(x.copy(), self.stats(x, valid), valid)

    def apply_uint8(self, image: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """``apply(image.astype(np.float32), valid)`` for a uint8 frame (a 255-unit model's working
        frame at its own size), bit for bit: the statistics from the valid bytes themselves (their
        histogram, no float copy of them)."""
        return self._map(image.astype(np.float32), self.stats(image, valid), valid)

    def _map(self, out: np.ndarray, stats: tuple[float, float], valid: np.ndarray | None) -> np.ndarray:
        """``out`` (a float32 array of its own) mapped in place by the frame's (median, range)."""
        med, rng = stats
        out -= np.float32(med)
        out *= np.float32(self.spread / max(rng, self.min_range))
        out += np.float32(self.center)
        if valid is not None:
            out[~valid] = np.float32(self.outside)
        return out


def _from_counts(cum: np.ndarray, n: int, qs: tuple[float, ...]) -> tuple[float, ...]:
    """Linear percentiles ``qs`` of ``n`` integer values whose cumulative histogram is ``cum``."""
    out = []
    for q in qs:
        pos = q / 100.0 * (n - 1)
        k = math.floor(pos)
        a = float(np.searchsorted(cum, k, side="right"))  # the k-th value (0-based) of the sorted data
        b = float(np.searchsorted(cum, min(k + 1, n - 1), side="right"))
        out.append(a + (pos - k) * (b - a))
    return tuple(out)


def percentiles(values: np.ndarray, qs: tuple[float, ...]) -> tuple[float, ...]:
    """numpy's linear percentiles ``qs`` (0..100) of a non-empty 1-D array, as floats; from a
    histogram when every value is a non-negative integer below 65536 (module docstring)."""
    v = np.asarray(values).reshape(-1)
    n = v.size
    top = float(v.max())
    if v.dtype.kind in "ui" or (top < _HIST_MAX and float(v.min()) >= 0 and bool((v == np.floor(v)).all())):
        if top < _HIST_MAX and float(v.min()) >= 0:
            return _from_counts(np.cumsum(np.bincount(v.astype(np.int64))), n, qs)
    return tuple(float(p) for p in np.percentile(v.astype(np.float64), qs))
