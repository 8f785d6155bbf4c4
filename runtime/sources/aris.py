"""Sound Metrics ARIS recordings (``.aris``): headers, frames and the fan image of a frame.

Layout (``understanding-aris-data.md`` of SoundMetrics/aris-file-sdk): a 1024-byte file header,
then frames of a 1024-byte frame header followed by ``samples_per_beam * beams`` bytes, one uint8
per sample, stored sample-major (row = range sample, nearest first; column = beam) with beam 0 the
right-most beam. The beam count follows from the ping mode; the frame count from the file size
(the file header's count is not trusted). Range of sample ``k``:
``window_start + k * sample_length`` with ``window_start = sample_start_delay * 1e-6 * c / 2`` and
``sample_length = sample_period * 1e-6 * c / 2`` (``c`` the frame's sound speed).

Frames are read lazily, one at a time (memory bounded for multi-GB files). Every size is checked
before anything is allocated. A truncated or corrupt frame raises :class:`SourceError` naming the
file and the frame index, after every good frame before it was yielded. Frames whose samples are
not reordered (``ReorderedSamples`` = 0: as the sonar sends them; every file Sound Metrics' tools
write is reordered) are reordered (aris_reorder.py) in the four ping modes the SDK defines, and
refused in the others.
"""

from __future__ import annotations

import os
import stat
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, NamedTuple

import numpy as np

from ...protocol import FanGeometry
from ..errors import SourceError
from .aris_beams import beam_tables, natural_bearings_deg
from .aris_headers import (
    FILE_HEADER_SIZE,
    FRAME_HEADER_SIZE,
    MAX_SAMPLES_PER_BEAM,
    SIGNATURE,
    ArisFileHeader,
    ArisFrameHeader,
)
from .aris_reorder import reorder
from .fan import fan_map

__all__ = [
    "SIGNATURE",
    "FILE_HEADER_SIZE",
    "FRAME_HEADER_SIZE",
    "MAX_SAMPLES_PER_BEAM",
    "ArisFileHeader",
    "ArisFrameHeader",
    "ArisFrame",
    "ArisFile",
    "FanImage",
    "open_aris",
    "aris_bearings_deg",
    "aris_fan",
]


@dataclass(frozen=True, eq=False)
class ArisFrame:
    """One frame: ``samples`` uint8 (samples_per_beam, beams), nearest range first, beams in natural
    order (column 0 the port-most beam); ``ranges`` float64 (samples_per_beam,) metres of each row."""

    index: int
    header: ArisFrameHeader
    samples: np.ndarray
    ranges: np.ndarray

    @property
    def stamp_ns(self) -> int:
        """Capture time: the recording PC's ``FrameTime`` in ns since the Unix epoch."""
        return int(self.header.frame_time_us) * 1000


class FanImage(NamedTuple):
    """A frame as a fan image, ready for a :class:`~sonar_proposals.protocol.Frame`."""

    image: np.ndarray
    geometry: FanGeometry
    stamp_ns: int


class ArisFile:
    """An open ``.aris`` recording; iterate it for its frames (lazily). Use as a context manager.

    ``header`` is the file header, ``first_header`` frame 0's header, ``beams`` and
    ``samples_per_beam`` the frame shape, ``frame_count`` the complete frames (a partial last frame
    is not counted, see :attr:`truncated`).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            # stat first: a FIFO or a device named .aris is refused, never opened (opening one blocks)
            if not stat.S_ISREG(os.stat(self.path).st_mode):
                raise SourceError(f"{self.path}: not a regular file")
            self._f: BinaryIO = open(self.path, "rb")
        except OSError as e:
            raise SourceError(f"{self.path}: cannot open: {e.strerror}") from None
        try:
            self._open()
        except BaseException:
            self._f.close()
            raise

    def _open(self) -> None:
        size = self.path.stat().st_size
        head = self._f.read(FILE_HEADER_SIZE)
        if len(head) < FILE_HEADER_SIZE:
            raise SourceError(f"{self.path}: not an ARIS file: {size} bytes, shorter than the file header")
        self.header = ArisFileHeader.parse(head)
        if self.header.version != SIGNATURE:
            raise SourceError(f"{self.path}: not an ARIS file: signature 0x{self.header.version:08x}")
        first = self._f.read(FRAME_HEADER_SIZE)
        if len(first) < FRAME_HEADER_SIZE:
            raise SourceError(f"{self.path}: frame 0 is truncated: no complete frame header")
        fh = ArisFrameHeader.parse(first)
        problem = fh.problem()
        if problem:
            raise SourceError(f"{self.path}: frame 0: {problem}")
        self.beams: int = fh.beams  # type: ignore[assignment]
        self.samples_per_beam: int = fh.samples_per_beam
        self.first_header = fh
        self.frame_size = FRAME_HEADER_SIZE + self.beams * self.samples_per_beam
        self.frame_count, self._tail = divmod(size - FILE_HEADER_SIZE, self.frame_size)

    @property
    def truncated(self) -> bool:
        """True when the file ends inside a frame (iteration raises after the complete frames)."""
        return self._tail != 0

    def __len__(self) -> int:
        return self.frame_count

    def read_frame(self, index: int) -> ArisFrame:
        """Frame ``index`` (0-based); SourceError naming it when it is missing, cut short or corrupt."""
        if not 0 <= index <= self.frame_count - (0 if self._tail else 1):
            raise SourceError(f"{self.path}: no frame {index} (the file has {self.frame_count} frames)")
        offset = FILE_HEADER_SIZE + index * self.frame_size
        try:
            self._f.seek(offset)
            buf = self._f.read(FRAME_HEADER_SIZE)
            if len(buf) < FRAME_HEADER_SIZE:
                raise SourceError(f"{self.path}: frame {index} is truncated: {len(buf)} of 1024 header bytes")
            fh = ArisFrameHeader.parse(buf)
            problem = fh.problem()
            if problem is None and (fh.beams, fh.samples_per_beam) != (self.beams, self.samples_per_beam):
                problem = (
                    f"{fh.beams} beams x {fh.samples_per_beam} samples, "
                    f"the file's frames have {self.beams} x {self.samples_per_beam}"
                )
            if problem:
                raise SourceError(f"{self.path}: frame {index}: {problem}")
            n = self.beams * self.samples_per_beam
            data = self._f.read(n)
        except OSError as e:
            raise SourceError(f"{self.path}: frame {index}: read failed: {e.strerror}") from None
        if len(data) < n:
            raise SourceError(f"{self.path}: frame {index} is truncated: {len(data)} of {n} sample bytes")
        raw = np.frombuffer(data, dtype=np.uint8)
        if fh.reordered_samples == 0:  # as the sonar sent it (aris_reorder.py)
            ordered = reorder(raw, fh.ping_mode, self.samples_per_beam)
        else:
            ordered = raw.reshape(self.samples_per_beam, self.beams)
        samples = np.ascontiguousarray(ordered[:, ::-1])
        ranges = fh.range_start + np.arange(self.samples_per_beam, dtype=np.float64) * fh.sample_length
        return ArisFrame(index=index, header=fh, samples=samples, ranges=ranges)

    def __iter__(self) -> Iterator[ArisFrame]:
        for i in range(self.frame_count + (1 if self._tail else 0)):
            yield self.read_frame(i)

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> ArisFile:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_aris(path: str | Path) -> ArisFile:
    """Open an ``.aris`` recording (reads the file header and frame 0's header only)."""
    return ArisFile(path)


def aris_bearings_deg(header: ArisFrameHeader) -> np.ndarray:
    """Bearings (deg, clockwise-positive) of a frame's sample columns in natural order."""
    name = header.table_name
    if name is None:
        lens = "telephoto" if header.large_lens else "standard"
        raise SourceError(f"no beam-angle table for {header.model} ({header.beams} beams, {lens} lens)")
    return natural_bearings_deg(beam_tables()[name])


def aris_fan(
    frame: ArisFrame,
    *,
    metres_per_pixel: float | None = None,
    height: int | None = None,
    width: int | None = None,
) -> FanImage:
    """The fan image (uint8), its geometry and the capture time of ``frame``.

    Resolution as for :func:`~.fan.fan_map` (default: the fan fills 480 rows). The lookup table is
    cached per geometry, so consecutive frames of a recording cost one gather each.
    """
    h = frame.header
    fmap = fan_map(
        aris_bearings_deg(h),
        unit="deg",
        range_start=h.range_start,
        range_stop=h.range_stop,
        n_ranges=h.samples_per_beam,
        metres_per_pixel=metres_per_pixel,
        height=height,
        width=width,
    )
    return FanImage(fmap.convert(frame.samples), fmap.geometry, frame.stamp_ns)
