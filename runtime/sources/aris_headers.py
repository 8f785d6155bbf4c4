"""ARIS file and frame headers (1024 bytes each): named, typed fields and sanity checks.

Offsets and types follow ``FileHeader.h`` / ``FrameHeader.h`` of SoundMetrics/aris-file-sdk; only
the fields needed for imaging and provenance are decoded. Ranges follow
``understanding-aris-data.md``: ``range_start = sample_start_delay * 1e-6 * c / 2``,
``sample_length = sample_period * 1e-6 * c / 2`` with ``c`` the frame's sound speed.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any

from .aris_beams import beams_from_ping_mode, table_name
from .aris_reorder import PINGS_PER_FRAME

__all__ = [
    "SIGNATURE",
    "FILE_HEADER_SIZE",
    "FRAME_HEADER_SIZE",
    "MAX_SAMPLES_PER_BEAM",
    "ArisFileHeader",
    "ArisFrameHeader",
]

SIGNATURE = 0x05464444
"""``Version`` of a valid file header and frame header (DDF_05)."""
FILE_HEADER_SIZE = 1024
FRAME_HEADER_SIZE = 1024
MAX_SAMPLES_PER_BEAM = 16384
"""Largest samples per beam accepted (ARIS records at most a few thousand)."""

_SYSTEMS = {0: "ARIS 1800", 1: "ARIS 3000", 2: "ARIS 1200"}

# name: (offset, struct format), from FileHeader.h / FrameHeader.h.
_FILE_FIELDS = {
    "version": (0, "I"),
    "frame_count": (4, "I"),
    "frame_rate": (8, "I"),
    "high_resolution": (12, "I"),
    "num_raw_beams": (16, "I"),
    "sample_rate": (20, "f"),
    "samples_per_channel": (24, "I"),
    "receiver_gain": (28, "I"),
    "window_start": (32, "f"),
    "window_length": (36, "f"),
    "reverse": (40, "I"),
    "serial_number": (44, "I"),
    "date": (48, "32s"),
    "header_id": (80, "256s"),
    "software_version": (392, "I"),
    "water_temp": (396, "I"),
    "salinity": (400, "I"),
}
_FRAME_FIELDS = {
    "frame_index": (0, "I"),
    "frame_time_us": (4, "Q"),
    "version": (12, "I"),
    "sonar_time_us": (20, "Q"),
    "window_start": (52, "f"),
    "window_length": (56, "f"),
    "receiver_gain": (68, "I"),
    "water_temp": (224, "f"),
    "ping_mode": (436, "I"),
    "frequency_hi": (440, "I"),
    "pulse_width_us": (444, "I"),
    "sample_period_us": (452, "I"),
    "frame_rate": (460, "f"),
    "sound_speed": (464, "f"),
    "samples_per_beam": (468, "I"),
    "sample_start_delay_us": (476, "I"),
    "large_lens": (480, "I"),
    "system_type": (484, "I"),
    "serial_number": (488, "I"),
    "reordered_samples": (516, "I"),
    "salinity": (520, "I"),
}


def _unpack(fields: dict[str, tuple[int, str]], buf: bytes) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, (offset, fmt) in fields.items():
        (v,) = struct.unpack_from("<" + fmt, buf, offset)
        if isinstance(v, bytes):
            v = v.split(b"\0", 1)[0].decode("latin-1")
        elif isinstance(v, float):
            v = float(v)
        out[name] = v
    return out


@dataclass(frozen=True)
class ArisFileHeader:
    """The file header's fields (most are informational; frames carry the geometry)."""

    version: int
    frame_count: int
    frame_rate: int
    high_resolution: int
    num_raw_beams: int
    sample_rate: float
    samples_per_channel: int
    receiver_gain: int
    window_start: float
    window_length: float
    reverse: int
    serial_number: int
    date: str
    header_id: str
    software_version: int
    water_temp: int
    salinity: int

    @classmethod
    def parse(cls, buf: bytes) -> ArisFileHeader:
        return cls(**_unpack(_FILE_FIELDS, buf))


@dataclass(frozen=True)
class ArisFrameHeader:
    """The frame header fields needed for imaging. Times are microseconds since the Unix epoch."""

    frame_index: int
    frame_time_us: int
    version: int
    sonar_time_us: int
    window_start: float
    window_length: float
    receiver_gain: int
    water_temp: float
    ping_mode: int
    frequency_hi: int
    pulse_width_us: int
    sample_period_us: int
    frame_rate: float
    sound_speed: float
    samples_per_beam: int
    sample_start_delay_us: int
    large_lens: int
    system_type: int
    serial_number: int
    reordered_samples: int
    salinity: int

    @classmethod
    def parse(cls, buf: bytes) -> ArisFrameHeader:
        return cls(**_unpack(_FRAME_FIELDS, buf))

    @property
    def beams(self) -> int | None:
        """Beam count from the ping mode (None for an unknown mode)."""
        return beams_from_ping_mode(self.ping_mode)

    @property
    def model(self) -> str:
        """ "ARIS 1200", "ARIS 1800" or "ARIS 3000" (or "ARIS system type N")."""
        return _SYSTEMS.get(self.system_type, f"ARIS system type {self.system_type}")

    @property
    def sample_length(self) -> float:
        """Range covered by one sample (m)."""
        return self.sample_period_us * 1e-6 * self.sound_speed / 2.0

    @property
    def range_start(self) -> float:
        """Range of the first sample (m)."""
        return self.sample_start_delay_us * 1e-6 * self.sound_speed / 2.0

    @property
    def range_stop(self) -> float:
        """Far end of the window (m): ``range_start + samples_per_beam * sample_length``."""
        return self.range_start + self.samples_per_beam * self.sample_length

    @property
    def table_name(self) -> str | None:
        """Name of the beam-angle table for this model and lens (None if none is shipped)."""
        beams = self.beams
        return None if beams is None else table_name(beams, bool(self.large_lens))

    def problem(self) -> str | None:
        """What makes this header unusable, or None."""
        if self.version != SIGNATURE:
            return f"bad frame signature 0x{self.version:08x} (expected 0x{SIGNATURE:08x})"
        if self.beams is None:
            return f"unknown ping mode {self.ping_mode}"
        if not 1 <= self.samples_per_beam <= MAX_SAMPLES_PER_BEAM:
            return f"samples per beam {self.samples_per_beam} outside 1..{MAX_SAMPLES_PER_BEAM}"
        if not (math.isfinite(self.sound_speed) and 1000.0 <= self.sound_speed <= 2000.0):
            return f"sound speed {self.sound_speed!r} m/s outside 1000..2000"
        if self.sample_period_us < 1:
            return f"sample period {self.sample_period_us} us must be >= 1"
        if self.reordered_samples == 0 and self.ping_mode not in PINGS_PER_FRAME:
            return (
                f"samples are not reordered (ReorderedSamples = 0) and ping mode {self.ping_mode} has no "
                "known reordering (modes 1, 3, 6, 9 have)"
            )
        return None
