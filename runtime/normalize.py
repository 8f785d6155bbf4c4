"""Intensity normalisation: what a pixel value means to a model that asks for it. numpy only.

A model whose metadata names an intensity normalisation (runtime/contract.py :data:`~.contract.INTENSITY_KEY`,
written by ``export-onnx --intensity``) is fed, per frame, the working frame mapped by
:meth:`Intensity.apply`: ``center + spread * (x - median) / (p_high - p_low)`` on the valid pixels
(runtime/valid.py: the fan), ``outside`` on the others, the statistics taken over the valid pixels
only. Version 2 takes the median and range of a stream (:class:`IntensityStream`, one per sonar or
recording, which the caller keeps): the medians of its last ``frames`` frames' own, this one's included,
so a frame's content does not move them and a setting held over the stream is undone. Without a stream
(or at version 1) a frame's own statistics are used. Version 3 shows a saturated pixel (at ``top``,
the input's full scale) ``tail`` above where the map puts full scale, at the value a clipped echo
has on average (runtime/contract.py), so a gain that clips the fan does not flatten its echoes onto
the clip. The trainers call the same :meth:`Intensity.apply`
on their numpy frames, so training and inference see the same numbers. A model without the key is fed
the working frame as it is.

Percentiles are numpy's default ("linear": the order statistics interpolated at ``p / 100 * (n - 1)``),
which commute with any increasing affine map, so ``apply(a * x + b) == apply(x)`` for ``a > 0`` up to
float rounding (tests/runtime/test_normalize.py). Integer-valued frames (every uint8 frame, and uint16
frames on a 255-unit model) take them from a histogram of the valid pixels (one pass, no sort), others
from ``np.percentile``; the two agree exactly on integer data.
"""

from __future__ import annotations

import json
import math
import statistics
import threading
from collections import deque
from dataclasses import asdict, dataclass
from typing import Protocol

import numpy as np

from .contract import (
    INTENSITY_CENTER,
    INTENSITY_FRAMES,
    INTENSITY_HIGH,
    INTENSITY_LOW,
    INTENSITY_MAX_FRAMES,
    INTENSITY_MIN_RANGE,
    INTENSITY_NAME,
    INTENSITY_OUTSIDE,
    INTENSITY_SPREAD,
    INTENSITY_TAIL,
    INTENSITY_VERSION,
    MODEL_FULL_SCALE,
)
from .errors import ConfigError

__all__ = ["Intensity", "IntensityStream", "Stream", "StreamTurn", "percentiles"]

_HIST_MAX = 1 << 16  # integer-valued frames up to this value use a histogram
TURN_TIMEOUT_S = 600.0  # a turn waiting longer for an earlier one is a bug (a turn never closed)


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
    frames: int = INTENSITY_FRAMES  # a stream's frames whose statistics' medians are used (versions 2, 3)
    # version 3: a pixel at ``top`` (the input's full scale) is shown ``tail`` above the map of ``top``
    tail: float | None = None  # None: INTENSITY_TAIL at version 3, 0 (none) before
    top: float = MODEL_FULL_SCALE

    def __post_init__(self) -> None:
        if self.name != INTENSITY_NAME or self.version not in (1, 2, INTENSITY_VERSION):
            raise ConfigError(
                f"intensity normalisation {self.name!r} version {self.version!r} unknown "
                f"(this runtime applies {INTENSITY_NAME!r} versions 1 to {INTENSITY_VERSION})"
            )
        if self.tail is None:
            object.__setattr__(self, "tail", INTENSITY_TAIL if self.version >= 3 else 0.0)
        if self.version < 3 and (self.tail != 0 or self.top != MODEL_FULL_SCALE):
            raise ConfigError(
                f"intensity version {self.version} has no tail or top (version 3), got {self.tail}, {self.top}"
            )
        if type(self.frames) is not int or not 1 <= self.frames <= INTENSITY_MAX_FRAMES:
            raise ConfigError(
                f"intensity frames must be a whole number 1..{INTENSITY_MAX_FRAMES}, got {self.frames!r}"
            )
        if self.version == 1 and self.frames != 1:
            raise ConfigError(
                f"intensity version 1 has no frames (a frame's own statistics), got {self.frames}"
            )
        values = (
            self.low,
            self.high,
            self.center,
            self.spread,
            self.outside,
            self.min_range,
            self.tail,
            self.top,
        )
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in values):
            raise ConfigError(f"intensity parameters must be finite numbers, got {values}")
        if self._tail < 0 or self.top <= 0:
            raise ConfigError(f"intensity tail must be >= 0 and top > 0, got {self.tail}, {self.top}")
        if not 0.0 <= self.low <= 50.0 <= self.high <= 100.0 or self.low == self.high:
            raise ConfigError(
                f"intensity percentiles need 0 <= low <= 50 <= high <= 100, low < high, got {self.low}, {self.high}"
            )
        if self.spread <= 0 or self.min_range <= 0:
            raise ConfigError(
                f"intensity spread and min_range must be > 0, got {self.spread}, {self.min_range}"
            )

    @property
    def _tail(self) -> float:
        return float(self.tail or 0.0)

    def to_json(self) -> str:
        d = asdict(self)
        if self.version == 1:
            del d["frames"]  # version 1 has none: a frame's own statistics
        if self.version < 3:
            del d["tail"], d["top"]  # nor before version 3: the files of versions 1 and 2 as written
        return json.dumps(d, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> Intensity:
        """Parse the metadata value; ConfigError (one line) when it is not a valid normalisation."""
        try:
            d = json.loads(text)
            if not isinstance(d, dict):
                raise TypeError(f"a JSON {type(d).__name__}, not an object")
            if d.get("version") == 1:
                d.setdefault("frames", 1)  # version 1: a frame's own statistics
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

    def stream(self) -> IntensityStream:
        """A new stream (one per sonar or recording) of this normalisation's ``frames``."""
        return IntensityStream(self.frames)

    def apply(
        self, x: np.ndarray, valid: np.ndarray | None = None, stream: Stream | None = None
    ) -> np.ndarray:
        """``x`` (float32 (H, W), model units) normalised: a new float32 array. ``valid``: bool (H, W)
        (None: every pixel). ``stream``: the frame's stream, which takes its statistics (None: the
        frame's own are used). A frame without valid pixels becomes ``outside`` everywhere; a flat fan
        (a range below ``min_range``, e.g. a fan saturated beyond its upper percentile) is divided by
        ``min_range`` instead."""
        x = np.asarray(x, np.float32)
        return self._map(x.copy(), self._stats(x, valid, stream), valid)

    def apply_uint8(self, image: np.ndarray, valid: np.ndarray, stream: Stream | None = None) -> np.ndarray:
        """``apply(image.astype(np.float32), valid, stream)`` for a uint8 frame (a 255-unit model's
        working frame at its own size), bit for bit: the statistics from the valid bytes themselves
        (their histogram, no float copy of them)."""
        return self._map(image.astype(np.float32), self._stats(image, valid, stream), valid)

    def observe(self, x: np.ndarray, valid: np.ndarray | None, stream: Stream) -> None:
        """Give ``stream`` the frame's statistics as :meth:`apply` would (``x`` float32 model units, or
        a uint8 frame as :meth:`apply_uint8` takes it), without mapping the frame."""
        self._stats(x, valid, stream)

    def _stats(self, x: np.ndarray, valid: np.ndarray | None, stream: Stream | None) -> tuple[float, float]:
        own = self.stats(x, valid)
        if stream is None or self.version == 1:
            return own
        if own == (0.0, 0.0) and valid is not None and not valid.any():
            return own  # a frame without valid pixels leaves the stream as it was
        return stream.add(own)

    def _map(self, out: np.ndarray, stats: tuple[float, float], valid: np.ndarray | None) -> np.ndarray:
        """``out`` (a float32 array of its own) mapped in place by the frame's (median, range)."""
        med, rng = stats
        gain = self.spread / max(rng, self.min_range)
        saturated = out >= np.float32(self.top) if self._tail > 0 else None
        out -= np.float32(med)
        out *= np.float32(gain)
        out += np.float32(self.center)
        if saturated is not None:
            out[saturated] = np.float32(self.center + gain * (self.top - med) + self._tail)
        if valid is not None:
            out[~valid] = np.float32(self.outside)
        return out


class Stream(Protocol):
    """What :meth:`Intensity.apply` feeds a frame's statistics to: an :class:`IntensityStream` or one
    frame's :class:`StreamTurn` of it."""

    def add(self, stats: tuple[float, float]) -> tuple[float, float]: ...


class IntensityStream:
    """The statistics of a stream's last ``frames`` frames (median, range each): :meth:`add` one frame's
    and get the stream's, the medians over the window (this frame's included). Bounded: two floats a
    frame. Thread-safe; frames proposed at once by several engines take :meth:`turn` s in frame order."""

    def __init__(self, frames: int) -> None:
        if type(frames) is not int or not 1 <= frames <= INTENSITY_MAX_FRAMES:
            raise ConfigError(f"a stream of 1..{INTENSITY_MAX_FRAMES} frames, got {frames!r}")
        self.frames = frames
        self._medians: deque[float] = deque(maxlen=frames)
        self._ranges: deque[float] = deque(maxlen=frames)
        self._turns = threading.Condition()
        self._issued = 0  # turns handed out
        self._settled = 0  # every turn below this one has added its frame or closed
        self._closed: set[int] = set()

    def __len__(self) -> int:
        return len(self._medians)

    @property
    def ordered(self) -> bool:
        """Whether the order of its frames matters (a window of more than one frame): only then do
        frames proposed at once need :meth:`turn` s."""
        return self.frames > 1

    def add(self, stats: tuple[float, float]) -> tuple[float, float]:
        """Add one frame's (median, range); the window's (median of medians, median of ranges)."""
        with self._turns:
            self._medians.append(float(stats[0]))
            self._ranges.append(float(stats[1]))
            return self._current()

    def copy(self) -> IntensityStream:
        """A stream of its own holding the same frames."""
        out = IntensityStream(self.frames)
        with self._turns:
            out._medians.extend(self._medians)
            out._ranges.extend(self._ranges)
        return out

    def current(self) -> tuple[float, float]:
        """The window's (median of medians, median of ranges); (0, 0) before any frame."""
        with self._turns:
            return self._current()

    def _current(self) -> tuple[float, float]:
        if not self._medians:
            return 0.0, 0.0
        return float(statistics.median(self._medians)), float(statistics.median(self._ranges))

    def turn(self) -> StreamTurn:
        """The next frame's turn, taken in frame order (by the reader): its :meth:`StreamTurn.add`
        waits until every earlier turn has added its frame or closed, so frames proposed at once see
        the window they would see one after another."""
        with self._turns:
            self._issued += 1
            return StreamTurn(self, self._issued - 1)

    def _wait(self, ticket: int) -> None:
        with self._turns:
            if not self._turns.wait_for(lambda: self._settled == ticket, TURN_TIMEOUT_S):
                raise RuntimeError(f"intensity stream: turn {ticket} still waiting for turn {self._settled}")

    def _settle(self, ticket: int) -> None:
        with self._turns:
            self._closed.add(ticket)
            while self._settled in self._closed:
                self._closed.remove(self._settled)
                self._settled += 1
            self._turns.notify_all()


class StreamTurn:
    """One frame's place in an :class:`IntensityStream` (:meth:`IntensityStream.turn`): give it to the
    engine as the frame's stream, then :meth:`close` it (a ``with`` block does) whether or not the
    frame got that far, so the frames after it go on."""

    def __init__(self, stream: IntensityStream, ticket: int) -> None:
        self.stream, self.ticket, self._open = stream, ticket, True

    def add(self, stats: tuple[float, float]) -> tuple[float, float]:
        if not self._open:
            raise RuntimeError(f"intensity stream: turn {self.ticket} used twice")
        self.stream._wait(self.ticket)
        try:
            return self.stream.add(stats)
        finally:
            self.close()

    def close(self) -> None:
        if self._open:
            self._open = False
            self.stream._settle(self.ticket)

    def __enter__(self) -> StreamTurn:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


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
