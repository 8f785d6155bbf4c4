"""The frame sources of ``sonar-replay`` and ``sonar-detect``: one iterator type for every kind of input.

A :class:`FrameSource` is iterable (again and again: ``--loop``) and yields :class:`SourceFrame`
``(name, image, geometry, stamp_ns)``:

- :class:`PngFrames`: PNG files (name: the file stem; no geometry, no stamp);
- :class:`SyntheticFrames`: runtime/synth.py frames (``synthetic-<seed>``; their fan geometry);
- :class:`ArisFrames`: an ``.aris`` recording (``<file stem>#<frame index>``; fan image, geometry and
  the recorded capture time, see :mod:`.aris`);
- :class:`BagFrames`: one topic of a ROS bag (``<bag stem>#<message index>``, see :mod:`.bag`).

A frame that cannot be read comes as a SourceFrame with ``image`` None and ``error`` (one line that
names it); the source goes on, except where ``fatal`` is set (a truncated or corrupt recording): that
one is the last. Problems found on opening (no such file, not a recording, unknown topic) raise
:class:`~sonar_proposals.runtime.errors.SourceError` from the constructor, before any frame.
``recorded`` says the stamps are capture times a replay can be paced by.

The recordings and PNG lists also have ``len()`` (their frame count, a truncated ARIS file's partial
last frame included) and ``read_range(start, stop)``: frames ``start .. stop - 1`` without reading the
ones before (an ARIS frame is found by its offset, a bag's earlier messages are read but not decoded),
each bad frame an error frame of its own: ARIS frames have a fixed size and a bag message that cannot
be decoded does not hide the next, so only a bag file that cannot be read further ends the range
early (with a fatal error frame). Frames that precede the first error are the same as iteration's.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...protocol import FanGeometry
from ..errors import ConfigError, ImageError, SourceError
from ..png import read_png
from ..synth import SynthConfig, synth_frame
from .aris import aris_bearings_deg, aris_fan, open_aris
from .bag import bag_stem, open_bag

__all__ = [
    "SourceFrame",
    "FrameSource",
    "PngFrames",
    "SyntheticFrames",
    "ArisFrames",
    "BagFrames",
    "synth_config",
]

_PRELOAD_BYTES = 64 << 20  # synthetic frames are made in advance up to this much


@dataclass(frozen=True, eq=False)
class SourceFrame:
    """One frame of a source; ``image`` is None (and ``error`` says why) where it cannot be read.

    ``stamp_ns`` is the capture time where the source records one (None: unknown, a publisher uses
    the time of sending). ``fatal``: the source cannot go on after this error.
    """

    name: str
    image: np.ndarray | None
    geometry: FanGeometry | None = None
    stamp_ns: int | None = None
    error: str | None = None
    fatal: bool = False


class FrameSource:
    """Base of the sources: iterate for the frames; ``recorded``: stamps are capture times."""

    recorded = False

    def __iter__(self) -> Iterator[SourceFrame]:
        raise NotImplementedError

    def read_range(self, start: int, stop: int) -> Iterator[SourceFrame]:
        """Frames ``start .. stop - 1`` (here: iterated from the first; sources that can seek do)."""
        yield from itertools.islice(self, start, stop)


class PngFrames(FrameSource):
    """PNG files in the given order, decoded by runtime/png.py (``preload``: all of them now)."""

    def __init__(self, paths: Sequence[Path], preload: bool = False) -> None:
        self.paths = [Path(p) for p in paths]
        self._frames = [self._read(p) for p in self.paths] if preload else None

    @staticmethod
    def _read(path: Path) -> SourceFrame:
        try:
            return SourceFrame(path.stem, read_png(path))
        except ImageError as exc:
            return SourceFrame(path.stem, None, error=str(exc))

    def __iter__(self) -> Iterator[SourceFrame]:
        if self._frames is not None:
            yield from self._frames
        else:
            for p in self.paths:
                yield self._read(p)

    def __len__(self) -> int:
        return len(self.paths)

    def read_range(self, start: int, stop: int) -> Iterator[SourceFrame]:
        if self._frames is not None:
            yield from self._frames[start:stop]
        else:
            for p in self.paths[start:stop]:
                yield self._read(p)


def synth_config(width: int, height: int) -> SynthConfig:
    """The default synthetic fan scaled to another frame size."""
    s = height / 480.0
    return SynthConfig(
        width=width,
        height=height,
        apex_below=120.0 * s,
        near_margin=15.0 * s,
        far_margin=25.0 * s,
        min_size=max(4.0, 12.0 * s),
        max_size=max(8.0, min(160.0 * s, 0.5 * width, 0.5 * height)),
        metres_per_pixel=0.012 / s,
    )


class SyntheticFrames(FrameSource):
    """``n`` synthetic frames of ``size`` (W, H), seeds ``seed .. seed + n - 1``, with their geometry
    (made in advance when they fit in 64 MiB, else each when it is asked for)."""

    def __init__(self, n: int, size: tuple[int, int] = (320, 480), seed: int = 0) -> None:
        self.n, self.seed, self.config = n, seed, synth_config(*size)
        first = synth_frame(seed, self.config)
        self.geometry = FanGeometry(first.apex_x, first.apex_y, first.metres_per_pixel)
        self._images: list[np.ndarray] | None = None
        if n * first.image.nbytes <= _PRELOAD_BYTES:
            self._images = [first.image] + [synth_frame(seed + i, self.config).image for i in range(1, n)]

    def __iter__(self) -> Iterator[SourceFrame]:
        for i in range(self.n):
            s = self.seed + i
            image = self._images[i] if self._images is not None else synth_frame(s, self.config).image
            yield SourceFrame(f"synthetic-{s}", image, self.geometry)


class ArisFrames(FrameSource):
    """The frames of an ``.aris`` recording as fan images (uint8) with geometry and capture time.

    Opened (and its beam table found) by the constructor; read lazily, one frame at a time, on each
    iteration. A truncated or corrupt frame ends the source with a fatal SourceFrame naming it.
    """

    recorded = True

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.stem = self.path.stem
        with open_aris(self.path) as f:
            try:
                aris_bearings_deg(f.first_header)
            except SourceError as exc:
                raise SourceError(f"{self.path}: {exc}") from None
            self.frame_count = len(f)  # complete frames
            self.truncated = f.truncated

    def __iter__(self) -> Iterator[SourceFrame]:
        index = 0
        try:
            with open_aris(self.path) as f:
                for frame in f:
                    fan = aris_fan(frame)
                    yield SourceFrame(f"{self.stem}#{index}", fan.image, fan.geometry, fan.stamp_ns)
                    index += 1
        except (SourceError, ConfigError) as exc:
            yield self._error(index, exc, fatal=True)

    def __len__(self) -> int:
        return self.frame_count + (1 if self.truncated else 0)

    def read_range(self, start: int, stop: int) -> Iterator[SourceFrame]:
        with open_aris(self.path) as f:
            for index in range(max(start, 0), min(stop, len(self))):
                try:
                    fan = aris_fan(f.read_frame(index))
                except (SourceError, ConfigError) as exc:
                    yield self._error(index, exc, fatal=False)
                    continue
                yield SourceFrame(f"{self.stem}#{index}", fan.image, fan.geometry, fan.stamp_ns)

    def _error(self, index: int, exc: SourceError | ConfigError, fatal: bool) -> SourceFrame:
        if isinstance(exc, ConfigError):  # a frame's fan cannot be drawn (e.g. wider than a Frame may be)
            msg = f"{self.path}: frame {index}: no fan image: {exc}"
        elif str(exc).startswith(f"{self.path}: "):  # the reader's own errors name the file
            msg = str(exc)
        else:  # a frame's header may not
            msg = f"{self.path}: frame {index}: {exc}"
        return SourceFrame(f"{self.stem}#{index}", None, error=msg, fatal=fatal)


class BagFrames(FrameSource):
    """The messages of one topic of a ROS bag (:mod:`.bag`) as frames; a bad message ends the source."""

    recorded = True

    def __init__(self, path: str | Path, topic: str) -> None:
        self.path, self.topic = Path(path), topic
        self.stem = bag_stem(self.path)
        with open_bag(self.path) as bag:
            self.msgtype = bag.check_topic(topic)
            self.message_count = bag.message_count(topic)

    def __iter__(self) -> Iterator[SourceFrame]:
        index = 0
        try:
            with open_bag(self.path) as bag:
                for bf in bag.frames(self.topic):
                    index = bf.index
                    yield SourceFrame(f"{self.stem}#{bf.index}", bf.image, bf.geometry, bf.stamp_ns)
                    index += 1
        except SourceError as exc:
            yield SourceFrame(f"{self.stem}#{index}", None, error=str(exc), fatal=True)

    def __len__(self) -> int:
        return self.message_count

    def read_range(self, start: int, stop: int) -> Iterator[SourceFrame]:
        index = start
        try:
            with open_bag(self.path) as bag:
                for m in bag.raw_messages(self.topic, start):
                    if m.index >= stop:
                        return
                    index = m.index
                    try:
                        bf = bag.decode(m)
                    except SourceError as exc:
                        yield SourceFrame(f"{self.stem}#{index}", None, error=str(exc))
                    else:
                        yield SourceFrame(f"{self.stem}#{index}", bf.image, bf.geometry, bf.stamp_ns)
                    index += 1
        except SourceError as exc:
            yield SourceFrame(f"{self.stem}#{index}", None, error=str(exc), fatal=True)
