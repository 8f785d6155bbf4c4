"""Wire format v1: strict little-endian encoders and decoders (layout in PROTOCOL.md).

Decoders check every claimed size against the limits and against the bytes actually present
before they slice or allocate anything, and raise :class:`DecodeError` naming the problem.
Decoded arrays are read-only; when the input is ``bytes`` they are zero-copy views into it.
"""

from __future__ import annotations

import struct
from typing import Any

import numpy as np

from .errors import DecodeError, EncodeError
from .keys import validate_id
from .messages import (
    FLAG_GEOMETRY,
    FLAG_RANGE_BEARING,
    HEADER_SIZE,
    MAGIC,
    MAX_HEIGHT,
    MAX_MESSAGE_BYTES,
    MAX_PIXELS,
    MAX_PROPOSALS,
    MAX_STRING,
    MAX_WIDTH,
    VERSION,
    FanGeometry,
    Frame,
    MessageType,
    PixelType,
    ProposalSet,
    Status,
    geometry_problem,
    proposals_problem,
    status_problem,
)

Message = Frame | ProposalSet | Status
"""Any protocol message."""

HEADER = struct.Struct("<4sBBH")  # magic, version, type, flags
FRAME_FIXED = struct.Struct("<QQIIBBH")  # seq, stamp_ns, width, height, pixel_type, reserved, sonar_id_len
GEOMETRY = struct.Struct("<dddd")  # apex_x, apex_y, metres_per_pixel, orientation_deg
PROPOSALS_FIXED = struct.Struct("<QQQIHH")  # seq, stamp_ns, processing_ns, count, sonar_id_len, model_id_len
# stamp_ns, uptime_s, frames_in, processed, dropped, rejected, p50, p90, p99, 3 string lengths
STATUS_FIXED = struct.Struct("<QdQQQQfffHHH")

_KNOWN_FLAGS = {1: FLAG_GEOMETRY, 2: FLAG_RANGE_BEARING, 3: 0}  # flag bits defined per message type
_U64_MAX = 2**64 - 1
_F4 = np.dtype("<f4")


# ----------------------------------------------------------------------------- encoding helpers


def _u64(value: Any, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or not 0 <= int(value) <= _U64_MAX:
        raise EncodeError(f"{what} must be an int in [0, 2**64 - 1], got {value!r}")
    return int(value)


def _string(value: Any, what: str, is_id: bool = False) -> bytes:
    if not isinstance(value, str):
        raise EncodeError(f"{what} must be a str, got {type(value).__name__}")
    try:
        raw = value.encode("utf-8")
    except UnicodeEncodeError as exc:
        raise EncodeError(f"{what} is not encodable as UTF-8: {exc}") from None
    if len(raw) > MAX_STRING:
        raise EncodeError(f"{what} is {len(raw)} UTF-8 bytes, above the limit MAX_STRING={MAX_STRING}")
    if is_id:
        try:
            validate_id(value, what)
        except ValueError as exc:
            raise EncodeError(str(exc)) from None
    return raw


def _header(msg_type: MessageType, flags: int) -> bytes:
    return HEADER.pack(MAGIC, VERSION, int(msg_type), flags)


def _f32_array(value: Any, what: str, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(value)
    if arr.dtype.kind != "f":
        raise EncodeError(f"{what} must be a floating-point array (float32), got dtype {arr.dtype}")
    if arr.shape != shape:
        raise EncodeError(f"{what} must have shape {shape}, got {arr.shape}")
    with np.errstate(over="ignore", invalid="ignore"):
        return np.ascontiguousarray(arr, dtype=_F4)


def _float(value: Any, what: str) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        raise EncodeError(f"{what} must be a float, got {value!r}") from None


# ----------------------------------------------------------------------------- encoders


def encode_frame(msg: Frame) -> bytes:
    """Encode a :class:`Frame`; raises :class:`EncodeError` if it is invalid."""
    if not isinstance(msg, Frame):
        raise EncodeError(f"expected a Frame, got {type(msg).__name__}")
    image = msg.image
    if not isinstance(image, np.ndarray):
        raise EncodeError(f"Frame.image must be a numpy.ndarray, got {type(image).__name__}")
    if image.ndim != 2:
        raise EncodeError(f"Frame.image must be 2-D (height, width), got shape {image.shape}")
    by_kind = {("u", 1): PixelType.UINT8, ("f", 4): PixelType.FLOAT32, ("u", 2): PixelType.UINT16}
    ptype = by_kind.get((image.dtype.kind, image.dtype.itemsize))
    if ptype is None:
        raise EncodeError(f"Frame.image dtype must be uint8, uint16 or float32, got {image.dtype}")
    height, width = image.shape
    if not (0 < width <= MAX_WIDTH and 0 < height <= MAX_HEIGHT) or width * height > MAX_PIXELS:
        raise EncodeError(
            f"Frame.image {width}x{height} is empty or above the limits "
            f"(MAX_WIDTH={MAX_WIDTH}, MAX_HEIGHT={MAX_HEIGHT}, MAX_PIXELS={MAX_PIXELS})"
        )
    flags, geometry = 0, b""
    if msg.geometry is not None:
        g = msg.geometry
        if not isinstance(g, FanGeometry):
            raise EncodeError(f"Frame.geometry must be a FanGeometry or None, got {type(g).__name__}")
        names = ("apex_x", "apex_y", "metres_per_pixel", "orientation_deg")
        values = [_float(getattr(g, n), f"geometry.{n}") for n in names]
        if problem := geometry_problem(*values):
            raise EncodeError(f"Frame {problem}")
        flags, geometry = FLAG_GEOMETRY, GEOMETRY.pack(*values)
    sonar = _string(msg.sonar_id, "sonar_id", is_id=True)
    fixed = FRAME_FIXED.pack(
        _u64(msg.seq, "seq"), _u64(msg.stamp_ns, "stamp_ns"), width, height, int(ptype), 0, len(sonar)
    )
    pixels = np.ascontiguousarray(image, dtype=ptype.dtype).tobytes()
    return b"".join((_header(MessageType.FRAME, flags), fixed, geometry, sonar, pixels))


def encode_proposal_set(msg: ProposalSet) -> bytes:
    """Encode a :class:`ProposalSet`; float arrays are converted to float32, anything invalid raises."""
    if not isinstance(msg, ProposalSet):
        raise EncodeError(f"expected a ProposalSet, got {type(msg).__name__}")
    n = int(np.shape(msg.scores)[0]) if np.ndim(msg.scores) == 1 else -1
    if n < 0:
        raise EncodeError(f"ProposalSet.scores must be 1-D (N,), got shape {np.shape(msg.scores)}")
    if n > MAX_PROPOSALS:
        raise EncodeError(f"ProposalSet has {n} proposals, above the limit MAX_PROPOSALS={MAX_PROPOSALS}")
    if (msg.range_m is None) != (msg.bearing_deg is None):
        raise EncodeError("ProposalSet.range_m and bearing_deg must both be set or both be None")
    boxes = _f32_array(msg.boxes, "ProposalSet.boxes", (n, 4))
    scores = _f32_array(msg.scores, "ProposalSet.scores", (n,))
    has_rb = msg.range_m is not None
    rng = _f32_array(msg.range_m, "ProposalSet.range_m", (n,)) if has_rb else None
    bearing = _f32_array(msg.bearing_deg, "ProposalSet.bearing_deg", (n,)) if has_rb else None
    if problem := proposals_problem(boxes, scores, rng, bearing):
        raise EncodeError(f"ProposalSet: {problem} (after conversion to float32)")
    arrays = [boxes, scores, rng, bearing] if has_rb else [boxes, scores]
    flags = FLAG_RANGE_BEARING if has_rb else 0
    sonar = _string(msg.sonar_id, "sonar_id", is_id=True)
    model = _string(msg.model_id, "model_id")
    seq, stamp, proc = (_u64(getattr(msg, f), f) for f in ("seq", "stamp_ns", "processing_ns"))
    fixed = PROPOSALS_FIXED.pack(seq, stamp, proc, n, len(sonar), len(model))
    return b"".join(
        [_header(MessageType.PROPOSAL_SET, flags), fixed, sonar, model, *(a.tobytes() for a in arrays)]
    )


def encode_status(msg: Status) -> bytes:
    """Encode a :class:`Status`; latencies are stored as float32 (NaN allowed, otherwise finite >= 0)."""
    if not isinstance(msg, Status):
        raise EncodeError(f"expected a Status, got {type(msg).__name__}")
    uptime = _float(msg.uptime_s, "uptime_s")
    lat = tuple(_float(getattr(msg, f"latency_{p}_ms"), f"latency_{p}_ms") for p in ("p50", "p90", "p99"))
    if problem := status_problem(uptime, lat):  # type: ignore[arg-type]
        raise EncodeError(f"Status {problem}")
    service = _string(msg.service_id, "service_id", is_id=True)
    model = _string(msg.model_id, "model_id")
    error = _string(msg.last_error, "last_error")
    counters = [_u64(getattr(msg, n), n) for n in ("frames_in", "processed", "dropped", "rejected")]
    fixed = STATUS_FIXED.pack(
        _u64(msg.stamp_ns, "stamp_ns"), uptime, *counters, *lat, len(service), len(model), len(error)
    )
    return b"".join((_header(MessageType.STATUS, 0), fixed, service, model, error))


def encode_message(msg: Message) -> bytes:
    """Encode any message (dispatch on its Python type)."""
    if isinstance(msg, Frame):
        return encode_frame(msg)
    if isinstance(msg, ProposalSet):
        return encode_proposal_set(msg)
    if isinstance(msg, Status):
        return encode_status(msg)
    raise EncodeError(f"not a protocol message: {type(msg).__name__}")


# ----------------------------------------------------------------------------- decoding


class _Reader:
    """Bounds-checked cursor over one message."""

    def __init__(self, buf: bytes | bytearray | memoryview) -> None:
        try:
            self.mv = memoryview(buf).cast("B")
        except TypeError as exc:
            raise DecodeError(f"cannot read a {type(buf).__name__} as bytes: {exc}") from None
        self.immutable = isinstance(self.mv.obj, bytes)
        self.pos = 0

    @property
    def left(self) -> int:
        return len(self.mv) - self.pos

    def need(self, n: int, what: str) -> None:
        if n > self.left:
            raise DecodeError(f"truncated {what}: need {n} bytes at offset {self.pos}, only {self.left} left")

    def unpack(self, st: struct.Struct, what: str) -> tuple[Any, ...]:
        self.need(st.size, what)
        out = st.unpack_from(self.mv, self.pos)
        self.pos += st.size
        return out

    def string(self, length: int, what: str, is_id: bool = False) -> str:
        if length > MAX_STRING:
            raise DecodeError(f"{what} length {length} is above the limit MAX_STRING={MAX_STRING}")
        self.need(length, what)
        raw = bytes(self.mv[self.pos : self.pos + length])
        self.pos += length
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise DecodeError(f"{what} is not valid UTF-8: {exc}") from None
        if is_id:
            try:
                validate_id(text, what)
            except ValueError as exc:
                raise DecodeError(str(exc)) from None
        return text

    def array(self, dtype: np.dtype, count: int, what: str) -> np.ndarray:
        self.need(count * dtype.itemsize, what)
        if count == 0:
            arr = np.empty(0, dtype=dtype.newbyteorder("="))
        else:
            arr = np.frombuffer(self.mv, dtype=dtype, count=count, offset=self.pos)
            arr = arr.astype(dtype.newbyteorder("="), copy=not self.immutable)
        self.pos += count * dtype.itemsize
        arr.flags.writeable = False
        return arr

    def finish(self, what: str) -> None:
        if self.left:
            raise DecodeError(f"{self.left} trailing bytes after the {what}")


def _read_header(r: _Reader, expected: MessageType | None) -> tuple[MessageType, int]:
    if len(r.mv) < HEADER_SIZE:
        raise DecodeError(f"buffer of {len(r.mv)} bytes is shorter than the {HEADER_SIZE}-byte header")
    magic, version, mtype, flags = r.unpack(HEADER, "header")
    if magic != MAGIC:
        raise DecodeError(f"bad magic {magic!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise DecodeError(f"unsupported version {version} (this decoder implements version {VERSION})")
    if mtype not in _KNOWN_FLAGS:
        raise DecodeError(f"unknown message type {mtype}")
    mtype = MessageType(mtype)
    if expected is not None and mtype != expected:
        raise DecodeError(
            f"wrong message type: expected {expected.value} ({expected.name}), got {mtype.value} ({mtype.name})"
        )
    if len(r.mv) > MAX_MESSAGE_BYTES:
        raise DecodeError(
            f"message of {len(r.mv)} bytes is above the limit MAX_MESSAGE_BYTES={MAX_MESSAGE_BYTES}"
        )
    unknown = flags & ~_KNOWN_FLAGS[mtype]
    if unknown:
        raise DecodeError(f"unknown flag bits 0x{unknown:04x} for {mtype.name}")
    return mtype, flags


def _decode_frame(r: _Reader, flags: int) -> Frame:
    seq, stamp, width, height, ptype, reserved, sonar_len = r.unpack(FRAME_FIXED, "Frame fixed fields")
    if reserved:
        raise DecodeError(f"Frame reserved byte is {reserved}, must be 0")
    if ptype not in PixelType._value2member_map_:
        raise DecodeError(f"unknown pixel type {ptype}")
    if width == 0 or height == 0:
        raise DecodeError(f"Frame width and height must be > 0, got {width}x{height}")
    if width > MAX_WIDTH or height > MAX_HEIGHT or width * height > MAX_PIXELS:
        raise DecodeError(
            f"Frame {width}x{height} is above the limit "
            f"(MAX_WIDTH={MAX_WIDTH}, MAX_HEIGHT={MAX_HEIGHT}, MAX_PIXELS={MAX_PIXELS})"
        )
    geometry = None
    if flags & FLAG_GEOMETRY:
        values = r.unpack(GEOMETRY, "Frame geometry")
        if problem := geometry_problem(*values):
            raise DecodeError(f"Frame {problem}")
        geometry = FanGeometry(*values)
    sonar_id = r.string(sonar_len, "sonar_id", is_id=True)
    dtype = PixelType(ptype).dtype
    expected = width * height * dtype.itemsize
    if r.left != expected:
        kind = "truncated" if r.left < expected else f"{r.left - expected} trailing bytes"
        raise DecodeError(
            f"pixel byte count mismatch: {width}x{height} {PixelType(ptype).name} needs {expected} bytes, "
            f"got {r.left} ({kind})"
        )
    image = r.array(dtype, width * height, "pixel data").reshape(height, width)
    return Frame(seq, stamp, sonar_id, image, geometry)


def _decode_proposal_set(r: _Reader, flags: int) -> ProposalSet:
    seq, stamp, proc, count, sonar_len, model_len = r.unpack(PROPOSALS_FIXED, "ProposalSet fixed fields")
    if count > MAX_PROPOSALS:
        raise DecodeError(f"proposal count {count} is above the limit MAX_PROPOSALS={MAX_PROPOSALS}")
    sonar_id = r.string(sonar_len, "sonar_id", is_id=True)
    model_id = r.string(model_len, "model_id")
    has_rb = bool(flags & FLAG_RANGE_BEARING)
    expected = count * (28 if has_rb else 20)
    if r.left != expected:
        raise DecodeError(
            f"proposal count {count} does not match the remaining length: need {expected} bytes, have {r.left}"
        )
    boxes = r.array(_F4, count * 4, "boxes").reshape(count, 4)
    scores = r.array(_F4, count, "scores")
    rng = r.array(_F4, count, "range_m") if has_rb else None
    bearing = r.array(_F4, count, "bearing_deg") if has_rb else None
    if problem := proposals_problem(boxes, scores, rng, bearing):
        raise DecodeError(f"ProposalSet: {problem}")
    return ProposalSet(seq, stamp, sonar_id, model_id, proc, boxes, scores, rng, bearing)


def _decode_status(r: _Reader, flags: int) -> Status:
    stamp, uptime, fin, proc, drop, rej, p50, p90, p99, slen, mlen, elen = r.unpack(
        STATUS_FIXED, "Status fixed fields"
    )
    if problem := status_problem(uptime, (p50, p90, p99)):
        raise DecodeError(f"Status {problem}")
    service_id = r.string(slen, "service_id", is_id=True)
    model_id = r.string(mlen, "model_id")
    last_error = r.string(elen, "last_error")
    r.finish("Status")
    return Status(service_id, model_id, uptime, fin, proc, drop, rej, last_error, p50, p90, p99, stamp)


_DECODERS = {
    MessageType.FRAME: _decode_frame,
    MessageType.PROPOSAL_SET: _decode_proposal_set,
    MessageType.STATUS: _decode_status,
}


def _decode(buf: bytes | bytearray | memoryview, expected: MessageType | None) -> Any:
    r = _Reader(buf)
    mtype, flags = _read_header(r, expected)
    return _DECODERS[mtype](r, flags)


def decode_frame(buf: bytes | bytearray | memoryview) -> Frame:
    """Decode a Frame message; raises :class:`DecodeError` for anything else."""
    return _decode(buf, MessageType.FRAME)


def decode_proposal_set(buf: bytes | bytearray | memoryview) -> ProposalSet:
    """Decode a ProposalSet message; raises :class:`DecodeError` for anything else."""
    return _decode(buf, MessageType.PROPOSAL_SET)


def decode_status(buf: bytes | bytearray | memoryview) -> Status:
    """Decode a Status message; raises :class:`DecodeError` for anything else."""
    return _decode(buf, MessageType.STATUS)


def decode_any(buf: bytes | bytearray | memoryview) -> Message:
    """Decode a message of any type, dispatching on the header's type byte."""
    return _decode(buf, None)
