"""Message types and limits of wire format v1 (see PROTOCOL.md; the codec is in :mod:`.wire`, which this
module does not import).

Messages are frozen dataclasses holding numpy arrays. Constructors do not validate: the encoder
checks everything (:class:`~.errors.EncodeError`) and the decoder only builds valid messages.
Equality (``==``) compares arrays by dtype, shape and bytes, so NaN payloads compare equal when
they are bit-identical.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from enum import IntEnum
from typing import Any

import numpy as np

__all__ = [
    "MAGIC",
    "VERSION",
    "MAX_WIDTH",
    "MAX_HEIGHT",
    "MAX_PIXELS",
    "MAX_PROPOSALS",
    "MAX_STRING",
    "MAX_MESSAGE_BYTES",
    "MAX_LINK_BYTES",
    "FLAG_GEOMETRY",
    "FLAG_RANGE_BEARING",
    "MessageType",
    "PixelType",
    "FanGeometry",
    "Frame",
    "ProposalSet",
    "Status",
]

MAGIC = b"SNRP"
"""First 4 bytes of every message."""
VERSION = 1
"""The wire-format version this package encodes by default (the decoder accepts the versions in
``wire.VERSIONS``)."""

MAX_WIDTH = 8192
"""Largest Frame width in pixels."""
MAX_HEIGHT = 8192
"""Largest Frame height in pixels."""
MAX_PIXELS = 16_777_216
"""Largest width * height of a Frame (4096 x 4096)."""
MAX_PROPOSALS = 10_000
"""Largest number of proposals in one ProposalSet."""
MAX_STRING = 255
"""Longest string (sonar id, service id, model id, error text) in UTF-8 bytes."""
MAX_MESSAGE_BYTES = 64 * 1024 * 1024 + 4096
"""Largest message of any type in bytes (a maximal float32 Frame is 67,109,187 bytes)."""
MAX_LINK_BYTES = MAX_MESSAGE_BYTES + 64 * 1024
"""Largest Zenoh message the programs' sessions receive (protocol/session.py sets it as
``transport/link/rx/max_message_size``): the largest message plus 64 KiB for Zenoh's own framing."""

FLAG_GEOMETRY = 0x0001
"""Frame flag: the 32-byte fan geometry block is present."""
FLAG_RANGE_BEARING = 0x0001
"""ProposalSet flag: the range_m and bearing_deg arrays are present."""


class MessageType(IntEnum):
    """Value of the message type byte (header offset 5)."""

    FRAME = 1
    PROPOSAL_SET = 2
    STATUS = 3


class PixelType(IntEnum):
    """Value of a Frame's pixel type byte and the numpy dtype it stands for."""

    UINT8 = 0
    FLOAT32 = 1
    UINT16 = 2

    @property
    def dtype(self) -> np.dtype:
        """Little-endian numpy dtype of one sample."""
        return np.dtype(("<u1", "<f4", "<u2")[self.value])


@dataclass(frozen=True)
class FanGeometry:
    """Where the sonar sits in a Cartesian (fan) image, and its scale.

    Pixel coordinates are continuous: pixel (row r, column c) covers ``c <= x < c + 1`` and
    ``r <= y < r + 1``; its centre is ``(c + 0.5, r + 0.5)``. ``x`` grows to the right, ``y`` down.

    Attributes:
        apex_x, apex_y: the sonar's acoustic centre (the fan apex) in pixel coordinates; it may lie
            outside the image.
        metres_per_pixel: ground size of one pixel, the same along x and y (> 0).
        orientation_deg: bearing, relative to the sonar boresight, of the image's "up" axis (the
            direction of decreasing y). 0 for the usual fan image with the boresight pointing up.
    """

    apex_x: float
    apex_y: float
    metres_per_pixel: float
    orientation_deg: float = 0.0

    def range_bearing(self, x: Any, y: Any) -> tuple[Any, Any]:
        """Range (m) and bearing (deg) of pixel coordinates ``x``, ``y`` (scalars or arrays, broadcast).

        ``dx = (x - apex_x) * metres_per_pixel``, ``dy = (apex_y - y) * metres_per_pixel``,
        ``range = hypot(dx, dy)``, ``bearing = wrap(degrees(atan2(dx, dy)) + orientation_deg)``
        where ``wrap`` maps to [-180, 180). Bearing is clockwise-positive seen from above
        (positive to starboard, the image's right when orientation is 0); at the apex it is
        ``orientation_deg``. Returns float64 (numpy scalars for scalar input).
        """
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        m = float(self.metres_per_pixel)
        dx = (x - float(self.apex_x)) * m
        dy = (float(self.apex_y) - y) * m
        rng = np.hypot(dx, dy)
        bearing = np.degrees(np.arctan2(dx, dy)) + float(self.orientation_deg)
        bearing = np.mod(bearing + 180.0, 360.0) - 180.0
        return rng[()], bearing[()]

    def boxes_range_bearing(self, boxes: Any) -> tuple[np.ndarray, np.ndarray]:
        """Range and bearing of the centres of ``boxes`` ((N, 4) xyxy pixels), as float32 (N,) arrays."""
        b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        rng, bearing = self.range_bearing((b[:, 0] + b[:, 2]) / 2.0, (b[:, 1] + b[:, 3]) / 2.0)
        return np.asarray(rng, dtype=np.float32), np.asarray(bearing, dtype=np.float32)


def _value_eq(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        if not (isinstance(a, np.ndarray) and isinstance(b, np.ndarray)):
            return False
        return (
            a.shape == b.shape
            and a.dtype.newbyteorder("=") == b.dtype.newbyteorder("=")
            and np.ascontiguousarray(a, a.dtype.newbyteorder("<")).tobytes()
            == np.ascontiguousarray(b, b.dtype.newbyteorder("<")).tobytes()
        )
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return bool(a == b)


class _ArrayEq:
    """Field-wise equality that understands numpy arrays and NaN (fields with ``compare=False`` aside)."""

    __hash__ = None  # type: ignore[assignment]

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return all(
            _value_eq(getattr(self, f.name), getattr(other, f.name))
            for f in fields(self)  # type: ignore[arg-type]
            if f.compare
        )


@dataclass(frozen=True, eq=False)
class Frame(_ArrayEq):
    """One sonar image. ``image`` is (H, W) uint8, uint16 or float32, row-major; row 0 is the top."""

    seq: int
    stamp_ns: int
    sonar_id: str
    image: np.ndarray
    geometry: FanGeometry | None = None

    @property
    def height(self) -> int:
        return int(self.image.shape[0])

    @property
    def width(self) -> int:
        return int(self.image.shape[1])


@dataclass(frozen=True, eq=False)
class ProposalSet(_ArrayEq):
    """Ranked (best first) object proposals for one frame.

    ``boxes`` is float32 (N, 4) xyxy in the frame's pixel coordinates (x1 <= x < x2, y1 <= y < y2),
    ``scores`` float32 (N,) objectness in [0, 1]; ``range_m`` and ``bearing_deg`` are both None or
    both float32 (N,) (box centres, see :meth:`FanGeometry.boxes_range_bearing`).

    ``answered_by`` is the id of the service that answered, where known: not part of the message (v1
    has no such field, PROTOCOL.md section 8) but the sample's Zenoh attachment, which
    ``ProposalSubscriber`` puts here; None for a set decoded from its bytes alone, or a sample
    without a valid attachment. Encoders ignore it and ``==`` does not compare it.
    """

    seq: int
    stamp_ns: int
    sonar_id: str
    model_id: str
    processing_ns: int
    boxes: np.ndarray
    scores: np.ndarray
    range_m: np.ndarray | None = None
    bearing_deg: np.ndarray | None = None
    answered_by: str | None = field(default=None, compare=False)

    def __len__(self) -> int:
        return int(np.shape(self.scores)[0])


@dataclass(frozen=True, eq=False)
class Status(_ArrayEq):
    """Periodic health of a proposal service. Latencies are in ms, NaN when there is no data.

    ``frames_in`` counts frames received, ``processed`` those turned into a ProposalSet,
    ``dropped`` those skipped (e.g. overtaken by a newer frame), ``rejected`` those that failed to
    decode or validate. ``stamp_ns`` is the send time (ns since the Unix epoch).
    """

    service_id: str
    model_id: str
    uptime_s: float
    frames_in: int
    processed: int
    dropped: int
    rejected: int
    last_error: str = ""
    latency_p50_ms: float = math.nan
    latency_p90_ms: float = math.nan
    latency_p99_ms: float = math.nan
    stamp_ns: int = 0


# ----------------------------------------------------------------------------- value rules
# Shared by the encoder (EncodeError) and the decoder (DecodeError): None when valid, else the problem.


def geometry_problem(
    apex_x: float, apex_y: float, metres_per_pixel: float, orientation_deg: float
) -> str | None:
    """Problem with fan geometry values, or None (all finite, metres_per_pixel > 0)."""
    if not all(math.isfinite(v) for v in (apex_x, apex_y, metres_per_pixel, orientation_deg)):
        return "geometry must be finite"
    return (
        None if metres_per_pixel > 0 else f"geometry metres_per_pixel must be > 0, got {metres_per_pixel!r}"
    )


def proposals_problem(
    boxes: np.ndarray, scores: np.ndarray, range_m: np.ndarray | None, bearing_deg: np.ndarray | None
) -> str | None:
    """Problem with float32 proposal arrays of matching shapes, or None."""
    if not np.isfinite(boxes).all():
        return "non-finite box coordinate"
    if ((boxes[:, 2] < boxes[:, 0]) | (boxes[:, 3] < boxes[:, 1])).any():
        return "reversed box (x2 < x1 or y2 < y1)"
    if not ((scores >= 0) & (scores <= 1)).all():
        return "score outside [0, 1] or NaN"
    if range_m is not None and not (np.isfinite(range_m).all() and (range_m >= 0).all()):
        return "range_m must be finite and >= 0"
    if bearing_deg is not None and not np.isfinite(bearing_deg).all():
        return "bearing_deg must be finite"
    return None


def status_problem(uptime_s: float, latencies_ms: tuple[float, float, float]) -> str | None:
    """Problem with Status floats, or None (uptime finite >= 0; each latency NaN or finite float32 >= 0)."""
    if not (math.isfinite(uptime_s) and uptime_s >= 0):
        return f"uptime_s must be finite and >= 0, got {uptime_s!r}"
    for name, v in zip(("p50", "p90", "p99"), latencies_ms):
        if not (math.isnan(v) or 0 <= v <= 3.4028234663852886e38):
            return f"latency_{name}_ms must be NaN or a finite float32 >= 0, got {v!r}"
    return None
