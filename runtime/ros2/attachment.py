"""The attachment rmw_zenoh requires on every sample, and the publisher GID it carries.

33 bytes (rmw_zenoh ``attachment_helpers.cpp``, releases since April 2025)::

    int64 LE   sequence number (per publisher, from 1)
    int64 LE   source timestamp, ns since the epoch
    uint8      0x10 (the GID length)
    16 bytes   GID = XXH3-128 of the publisher's liveliness token, low 64 bits LE then high 64 bits LE

The GID byte order is the reversal of ``xxhash.xxh3_128_digest(token)`` (which is big-endian).
A sample rmw_zenoh receives without this attachment is dropped, so :func:`decode` turns a missing,
short, long or malformed attachment into a one-line
:class:`~sonar_proposals.runtime.errors.SourceError`. ``xxhash`` is imported when a GID is computed.
"""

from __future__ import annotations

import itertools
import struct
import threading
import time
from dataclasses import dataclass

from ..errors import SourceError

__all__ = ["ATTACHMENT_SIZE", "GID_SIZE", "Attachment", "SequenceCounter", "gid_of_token", "decode"]

GID_SIZE = 16
_HEAD = struct.Struct("<qqB")
ATTACHMENT_SIZE = _HEAD.size + GID_SIZE  # 33


def gid_of_token(token: str) -> bytes:
    """The 16-byte GID of the entity whose liveliness token is ``token``."""
    import xxhash

    return xxhash.xxh3_128_digest(token.encode("utf-8"))[::-1]


@dataclass(frozen=True)
class Attachment:
    """One sample's attachment: ``sequence`` (from 1), ``timestamp_ns`` and the publisher's ``gid``."""

    sequence: int
    timestamp_ns: int
    gid: bytes

    def __post_init__(self) -> None:
        if not isinstance(self.gid, bytes) or len(self.gid) != GID_SIZE:
            raise ValueError(f"gid must be {GID_SIZE} bytes, got {self.gid!r}")

    def encode(self) -> bytes:
        """The 33 bytes rmw_zenoh expects."""
        return _HEAD.pack(self.sequence, self.timestamp_ns, GID_SIZE) + self.gid


def decode(data: bytes | bytearray | memoryview | None) -> Attachment:
    """Parse a sample's attachment (``None`` when the sample has none); SourceError if it is not rmw_zenoh's."""
    if data is None:
        raise SourceError(
            "sample has no attachment (not from an rmw_zenoh publisher, or a release before 2025)"
        )
    data = bytes(data)
    if len(data) != ATTACHMENT_SIZE:
        raise SourceError(f"sample attachment is {len(data)} bytes, expected {ATTACHMENT_SIZE}")
    sequence, timestamp_ns, gid_size = _HEAD.unpack_from(data)
    if gid_size != GID_SIZE:
        raise SourceError(f"sample attachment has GID length byte {gid_size:#04x}, expected {GID_SIZE:#04x}")
    return Attachment(sequence, timestamp_ns, data[_HEAD.size :])


class SequenceCounter:
    """Thread-safe attachments of one publisher: sequence numbers 1, 2, ... with the current time."""

    def __init__(self, gid: bytes):
        if len(gid) != GID_SIZE:
            raise ValueError(f"gid must be {GID_SIZE} bytes, got {len(gid)}")
        self.gid = gid
        self._count = itertools.count(1)
        self._lock = threading.Lock()

    def next(self, timestamp_ns: int | None = None) -> Attachment:
        """The attachment of the next sample (``timestamp_ns`` defaults to now)."""
        with self._lock:
            seq = next(self._count)
        return Attachment(seq, time.time_ns() if timestamp_ns is None else timestamp_ns, self.gid)
