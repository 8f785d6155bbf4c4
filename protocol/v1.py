"""Wire format v1: its layout table and its body encoders and decoders (PROTOCOL.md sections 4-6).

Everything version 1 defines is here: the struct formats of each body, the per-element sizes of
the proposal arrays, and the flag bits per message type. :mod:`.wire` dispatches to
:data:`ENCODERS` / :data:`DECODERS` by (version, message type); a later version gets a module of
its own beside this one, and this one is not touched.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .codec import Reader, f32_array, to_float, u64, utf8
from .errors import DecodeError, EncodeError
from .messages import (
    FLAG_GEOMETRY,
    FLAG_RANGE_BEARING,
    MAX_HEIGHT,
    MAX_PIXELS,
    MAX_PROPOSALS,
    MAX_WIDTH,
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


@dataclass(frozen=True)
class Layout:
    """The body layouts of one wire-format version; every byte size is derived from these structs."""

    version: int
    flags: Mapping[MessageType, int]  # flag bits defined per message type
    frame_fixed: struct.Struct
    geometry: struct.Struct
    proposals_fixed: struct.Struct
    status_fixed: struct.Struct
    box: struct.Struct  # one box of the boxes array
    score: struct.Struct  # one element of scores (and of range_m, bearing_deg)
    range_bearing: struct.Struct  # one range_m element plus one bearing_deg element

    def proposal_size(self, has_range_bearing: bool) -> int:
        """Array bytes per proposal: box + score (+ range + bearing with FLAG_RANGE_BEARING)."""
        return self.box.size + self.score.size + (self.range_bearing.size if has_range_bearing else 0)


LAYOUT = Layout(
    version=1,
    flags={
        MessageType.FRAME: FLAG_GEOMETRY,
        MessageType.PROPOSAL_SET: FLAG_RANGE_BEARING,
        MessageType.STATUS: 0,
    },
    frame_fixed=struct.Struct("<QQIIBBH"),  # seq, stamp_ns, width, height, pixel_type, reserved, sonar_id_len
    geometry=struct.Struct("<dddd"),  # apex_x, apex_y, metres_per_pixel, orientation_deg
    proposals_fixed=struct.Struct(
        "<QQQIHH"
    ),  # seq, stamp_ns, processing_ns, count, sonar_id_len, model_id_len
    # stamp_ns, uptime_s, frames_in, processed, dropped, rejected, p50, p90, p99, 3 string lengths
    status_fixed=struct.Struct("<QdQQQQfffHHH"),
    box=struct.Struct("<ffff"),  # x1, y1, x2, y2
    score=struct.Struct("<f"),
    range_bearing=struct.Struct("<ff"),
)
_F4 = np.dtype("<f4")  # the element type of every proposal array
_GEOMETRY_FIELDS = ("apex_x", "apex_y", "metres_per_pixel", "orientation_deg")
_PIXEL_TYPE_OF = {("u", 1): PixelType.UINT8, ("f", 4): PixelType.FLOAT32, ("u", 2): PixelType.UINT16}

Body = tuple[int, list[bytes]]  # (flags, body parts in wire order)


# ----------------------------------------------------------------------------- encoders


def encode_frame(msg: Frame) -> Body:
    if not isinstance(msg, Frame):
        raise EncodeError(f"expected a Frame, got {type(msg).__name__}")
    image = msg.image
    if not isinstance(image, np.ndarray):
        raise EncodeError(f"Frame.image must be a numpy.ndarray, got {type(image).__name__}")
    if image.ndim != 2:
        raise EncodeError(f"Frame.image must be 2-D (height, width), got shape {image.shape}")
    ptype = _PIXEL_TYPE_OF.get((image.dtype.kind, image.dtype.itemsize))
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
        values = [to_float(getattr(g, n), f"geometry.{n}") for n in _GEOMETRY_FIELDS]
        if problem := geometry_problem(*values):
            raise EncodeError(f"Frame {problem}")
        flags, geometry = FLAG_GEOMETRY, LAYOUT.geometry.pack(*values)
    sonar = utf8(msg.sonar_id, "sonar_id", is_id=True)
    fixed = LAYOUT.frame_fixed.pack(
        u64(msg.seq, "seq"), u64(msg.stamp_ns, "stamp_ns"), width, height, int(ptype), 0, len(sonar)
    )
    pixels = np.ascontiguousarray(image, dtype=ptype.dtype).tobytes()
    return flags, [fixed, geometry, sonar, pixels]


def encode_proposal_set(msg: ProposalSet) -> Body:
    if not isinstance(msg, ProposalSet):
        raise EncodeError(f"expected a ProposalSet, got {type(msg).__name__}")
    n = int(np.shape(msg.scores)[0]) if np.ndim(msg.scores) == 1 else -1
    if n < 0:
        raise EncodeError(f"ProposalSet.scores must be 1-D (N,), got shape {np.shape(msg.scores)}")
    if n > MAX_PROPOSALS:
        raise EncodeError(f"ProposalSet has {n} proposals, above the limit MAX_PROPOSALS={MAX_PROPOSALS}")
    if (msg.range_m is None) != (msg.bearing_deg is None):
        raise EncodeError("ProposalSet.range_m and bearing_deg must both be set or both be None")
    boxes = f32_array(msg.boxes, "ProposalSet.boxes", (n, LAYOUT.box.size // _F4.itemsize))
    scores = f32_array(msg.scores, "ProposalSet.scores", (n,))
    rng = bearing = None
    if msg.range_m is not None and msg.bearing_deg is not None:
        rng = f32_array(msg.range_m, "ProposalSet.range_m", (n,))
        bearing = f32_array(msg.bearing_deg, "ProposalSet.bearing_deg", (n,))
    if problem := proposals_problem(boxes, scores, rng, bearing):
        raise EncodeError(f"ProposalSet: {problem} (after conversion to float32)")
    arrays = [boxes, scores] if rng is None or bearing is None else [boxes, scores, rng, bearing]
    flags = 0 if rng is None else FLAG_RANGE_BEARING
    sonar = utf8(msg.sonar_id, "sonar_id", is_id=True)
    model = utf8(msg.model_id, "model_id")
    seq, stamp, proc = (u64(getattr(msg, f), f) for f in ("seq", "stamp_ns", "processing_ns"))
    fixed = LAYOUT.proposals_fixed.pack(seq, stamp, proc, n, len(sonar), len(model))
    return flags, [fixed, sonar, model, *(a.tobytes() for a in arrays)]


def encode_status(msg: Status) -> Body:
    if not isinstance(msg, Status):
        raise EncodeError(f"expected a Status, got {type(msg).__name__}")
    uptime = to_float(msg.uptime_s, "uptime_s")
    p50, p90, p99 = (
        to_float(getattr(msg, f"latency_{p}_ms"), f"latency_{p}_ms") for p in ("p50", "p90", "p99")
    )
    if problem := status_problem(uptime, (p50, p90, p99)):
        raise EncodeError(f"Status {problem}")
    service = utf8(msg.service_id, "service_id", is_id=True)
    model = utf8(msg.model_id, "model_id")
    error = utf8(msg.last_error, "last_error")
    counters = [u64(getattr(msg, n), n) for n in ("frames_in", "processed", "dropped", "rejected")]
    fixed = LAYOUT.status_fixed.pack(
        u64(msg.stamp_ns, "stamp_ns"), uptime, *counters, p50, p90, p99, len(service), len(model), len(error)
    )
    return 0, [fixed, service, model, error]


# ----------------------------------------------------------------------------- decoders


def decode_frame(r: Reader, flags: int) -> Frame:
    seq, stamp, width, height, ptype, reserved, sonar_len = r.unpack(LAYOUT.frame_fixed, "Frame fixed fields")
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
        values = r.unpack(LAYOUT.geometry, "Frame geometry")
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


def decode_proposal_set(r: Reader, flags: int) -> ProposalSet:
    fixed = r.unpack(LAYOUT.proposals_fixed, "ProposalSet fixed fields")
    seq, stamp, proc, count, sonar_len, model_len = fixed
    if count > MAX_PROPOSALS:
        raise DecodeError(f"proposal count {count} is above the limit MAX_PROPOSALS={MAX_PROPOSALS}")
    sonar_id = r.string(sonar_len, "sonar_id", is_id=True)
    model_id = r.string(model_len, "model_id")
    has_rb = bool(flags & FLAG_RANGE_BEARING)
    expected = count * LAYOUT.proposal_size(has_rb)
    if r.left != expected:
        raise DecodeError(
            f"proposal count {count} does not match the remaining length: need {expected} bytes, have {r.left}"
        )
    per_box = LAYOUT.box.size // _F4.itemsize
    boxes = r.array(_F4, count * per_box, "boxes").reshape(count, per_box)
    scores = r.array(_F4, count, "scores")
    rng = r.array(_F4, count, "range_m") if has_rb else None
    bearing = r.array(_F4, count, "bearing_deg") if has_rb else None
    if problem := proposals_problem(boxes, scores, rng, bearing):
        raise DecodeError(f"ProposalSet: {problem}")
    return ProposalSet(seq, stamp, sonar_id, model_id, proc, boxes, scores, rng, bearing)


def decode_status(r: Reader, flags: int) -> Status:
    stamp, uptime, fin, proc, drop, rej, p50, p90, p99, slen, mlen, elen = r.unpack(
        LAYOUT.status_fixed, "Status fixed fields"
    )
    if problem := status_problem(uptime, (p50, p90, p99)):
        raise DecodeError(f"Status {problem}")
    service_id = r.string(slen, "service_id", is_id=True)
    model_id = r.string(mlen, "model_id")
    last_error = r.string(elen, "last_error")
    r.finish("Status")
    return Status(service_id, model_id, uptime, fin, proc, drop, rej, last_error, p50, p90, p99, stamp)


ENCODERS: dict[MessageType, Callable[[Any], Body]] = {
    MessageType.FRAME: encode_frame,
    MessageType.PROPOSAL_SET: encode_proposal_set,
    MessageType.STATUS: encode_status,
}
DECODERS: dict[MessageType, Callable[[Reader, int], Frame | ProposalSet | Status]] = {
    MessageType.FRAME: decode_frame,
    MessageType.PROPOSAL_SET: decode_proposal_set,
    MessageType.STATUS: decode_status,
}
