"""Wire format v1: every decode error, every encode error, and the codec's dispatch by (version, type)."""

from __future__ import annotations

import math
import struct
import sys
import tracemalloc

import numpy as np
import pytest
from sonar_proposals.protocol import (
    MAX_MESSAGE_BYTES,
    MAX_PROPOSALS,
    DecodeError,
    EncodeError,
    FanGeometry,
    Frame,
    ProposalSet,
    ProtocolError,
    Status,
    decode_any,
    decode_frame,
    decode_proposal_set,
    decode_status,
    encode_frame,
    encode_message,
    encode_proposal_set,
    encode_status,
)

# ----------------------------------------------------------------------------- decode errors

GEOM = FanGeometry(1.0, 2.0, 0.1, 0.0)
FRAME = encode_frame(Frame(1, 2, "fls1", np.arange(12, dtype=np.uint8).reshape(3, 4), GEOM))  # id at 68
FRAME_NG = encode_frame(Frame(1, 2, "fls1", np.zeros((3, 4), np.uint8)))  # id at 36
BOXES = np.array([[0, 0, 2, 2], [1, 1, 3, 4]], np.float32)
PSET = encode_proposal_set(
    ProposalSet(
        1,
        2,
        "fls1",
        "m1",
        3,
        BOXES,
        np.array([0.9, 0.1], np.float32),
        np.ones(2, np.float32),
        np.zeros(2, np.float32),
    )
)  # strings at 40, arrays at 46
PSET_A = 46
STATUS = encode_status(Status("svc", "m1", 1.0, 1, 2, 3, 4, "oops", 1.0, 2.0, math.nan, 5))


def patch(buf: bytes, fmt: str, offset: int, *values) -> bytes:
    out = bytearray(buf)
    struct.pack_into(fmt, out, offset, *values)
    return bytes(out)


def pset_with(n: int, boxes, scores, flags=0, rb=b"") -> bytes:
    body = struct.pack("<QQQIHH", 0, 0, 0, n, 1, 0) + b"s" + np.asarray(boxes, "<f4").tobytes()
    return struct.pack("<4sBBH", b"SNRP", 1, 2, flags) + body + np.asarray(scores, "<f4").tobytes() + rb


DECODE_ERRORS = [
    ("short", decode_any, b"SNRP\x01", "shorter than the 8-byte header"),
    ("empty", decode_frame, b"", "shorter than the 8-byte header"),
    ("magic", decode_any, b"XNRP" + FRAME[4:], "bad magic"),
    ("version", decode_any, patch(FRAME, "<B", 4, 2), "unsupported version 2"),
    ("version0", decode_any, patch(FRAME, "<B", 4, 0), "unsupported version 0"),
    ("unknown type", decode_any, patch(FRAME, "<B", 5, 9), "unknown message type 9"),
    ("wrong type", decode_frame, PSET, r"wrong message type: expected 1 \(FRAME\), got 2"),
    ("wrong type 2", decode_proposal_set, STATUS, r"expected 2 \(PROPOSAL_SET\), got 3"),
    ("wrong type 3", decode_status, FRAME, r"expected 3 \(STATUS\), got 1"),
    ("flags frame", decode_frame, patch(FRAME, "<H", 6, 0x8001), "unknown flag bits 0x8000 for FRAME"),
    ("flags pset", decode_any, patch(PSET, "<H", 6, 0x0003), "unknown flag bits 0x0002"),
    ("flags status", decode_status, patch(STATUS, "<H", 6, 1), "unknown flag bits 0x0001 for STATUS"),
    ("frame fixed", decode_frame, FRAME[:30], "truncated Frame fixed fields"),
    ("frame geometry", decode_frame, FRAME[:50], "truncated Frame geometry"),
    ("frame sonar_id", decode_frame, FRAME[:70], "truncated sonar_id"),
    (
        "pixels short",
        decode_frame,
        FRAME[:-1],
        r"pixel byte count mismatch: 4x3 UINT8 needs 12 bytes, got 11 \(truncated\)",
    ),
    ("pixels long", decode_frame, FRAME + b"\0\0", r"pixel byte count mismatch.*\(2 trailing bytes\)"),
    ("width 0", decode_frame, patch(FRAME, "<I", 24, 0), "width and height must be > 0"),
    ("height 0", decode_frame, patch(FRAME, "<I", 28, 0), "width and height must be > 0"),
    ("width limit", decode_frame, patch(FRAME, "<I", 24, 8193), "8193x3 is above the limit"),
    ("height limit", decode_frame, patch(FRAME, "<I", 28, 8193), "4x8193 is above the limit"),
    ("pixels limit", decode_frame, patch(FRAME, "<II", 24, 8192, 8192), "above the limit.*MAX_PIXELS"),
    ("pixel type", decode_frame, patch(FRAME, "<B", 32, 7), "unknown pixel type 7"),
    ("reserved", decode_frame, patch(FRAME, "<B", 33, 1), "reserved byte is 1, must be 0"),
    ("geometry nan", decode_frame, patch(FRAME, "<d", 36, math.nan), "geometry must be finite"),
    ("geometry scale", decode_frame, patch(FRAME, "<d", 52, 0.0), "metres_per_pixel must be > 0"),
    (
        "string limit",
        decode_frame,
        patch(FRAME_NG, "<H", 34, 300),
        "sonar_id length 300 is above the limit MAX_STRING=255",
    ),
    ("utf-8", decode_frame, patch(FRAME_NG, "<4s", 36, b"f\xffs1"), "sonar_id is not valid UTF-8"),
    ("bad id", decode_frame, patch(FRAME_NG, "<4s", 36, b"f/s1"), "invalid sonar_id 'f/s1'"),
    ("empty id", decode_frame, patch(FRAME_NG, "<H", 34, 0), "invalid sonar_id '': is empty"),
    ("pset fixed", decode_proposal_set, PSET[:39], "truncated ProposalSet fixed fields"),
    ("pset sonar_id", decode_proposal_set, PSET[:42], "truncated sonar_id"),
    ("pset model_id", decode_proposal_set, PSET[:45], "truncated model_id"),
    ("model utf-8", decode_proposal_set, patch(PSET, "<2s", 44, b"\xc3("), "model_id is not valid UTF-8"),
    (
        "count limit",
        decode_proposal_set,
        patch(PSET, "<I", 32, MAX_PROPOSALS + 1),
        "proposal count 10001 is above the limit",
    ),
    ("count huge", decode_proposal_set, patch(PSET, "<I", 32, 2**32 - 1), "above the limit MAX_PROPOSALS"),
    (
        "count short",
        decode_proposal_set,
        PSET[:-1],
        r"proposal count 2 does not match the remaining length: need 56 bytes, have 55",
    ),
    (
        "count long",
        decode_proposal_set,
        PSET + b"\0" * 28,
        "proposal count 2 does not match the remaining length",
    ),
    ("count claim", decode_proposal_set, patch(PSET, "<I", 32, 3), "proposal count 3 does not match"),
    ("box nan", decode_proposal_set, patch(PSET, "<f", PSET_A + 4, math.nan), "non-finite box coordinate"),
    ("box inf", decode_proposal_set, patch(PSET, "<f", PSET_A + 8, math.inf), "non-finite box coordinate"),
    ("box x reversed", decode_proposal_set, patch(PSET, "<f", PSET_A + 8, -1.0), r"reversed box .*x2 < x1"),
    ("box y reversed", decode_proposal_set, pset_with(1, [[0, 5, 1, 4]], [0.5]), "reversed box"),
    ("score > 1", decode_proposal_set, patch(PSET, "<f", PSET_A + 32, 1.5), r"score outside \[0, 1\]"),
    ("score nan", decode_proposal_set, pset_with(1, [[0, 0, 1, 1]], [math.nan]), "score outside"),
    (
        "range < 0",
        decode_proposal_set,
        patch(PSET, "<f", PSET_A + 40, -1.0),
        "range_m must be finite and >= 0",
    ),
    (
        "bearing nan",
        decode_proposal_set,
        patch(PSET, "<f", PSET_A + 48, math.nan),
        "bearing_deg must be finite",
    ),
    ("status fixed", decode_status, STATUS[:73], "truncated Status fixed fields"),
    ("status service_id", decode_status, STATUS[:76], "truncated service_id"),
    ("status model_id", decode_status, STATUS[:78], "truncated model_id"),
    ("status last_error", decode_status, STATUS[:-1], "truncated last_error"),
    ("status trailing", decode_status, STATUS + b"x", "1 trailing bytes after the Status"),
    ("status uptime", decode_status, patch(STATUS, "<d", 16, -1.0), "uptime_s must be finite and >= 0"),
    (
        "status latency",
        decode_status,
        patch(STATUS, "<f", 60, -math.inf),
        "latency_p90_ms must be NaN or a finite float32",
    ),
    (
        "status string",
        decode_status,
        patch(STATUS, "<H", 72, 256),
        "last_error length 256 is above the limit",
    ),
    ("not bytes", decode_any, "SNRP", "cannot read a str as bytes"),
]


@pytest.mark.parametrize(
    "decoder,buf,match", [c[1:] for c in DECODE_ERRORS], ids=[c[0] for c in DECODE_ERRORS]
)
def test_decode_error(decoder, buf, match):
    with pytest.raises(DecodeError, match=match):
        decoder(buf)


def test_message_too_large():
    big = bytearray(MAX_MESSAGE_BYTES + 1)
    big[:36] = FRAME_NG[:36]
    with pytest.raises(DecodeError, match="above the limit MAX_MESSAGE_BYTES"):
        decode_frame(memoryview(big))


def test_60000_square_claim_fails_fast_without_allocating():
    """The claimed size is refused from the header: a few calls and no image-sized allocation (the
    3.6 GB of pixels, or a loop over rows, would show in either bound)."""
    claim = struct.pack("<4sBBHQQIIBBH", b"SNRP", 1, 1, 0, 0, 0, 60000, 60000, 1, 0, 4) + b"fls1"
    calls = 0

    def count(frame, event, arg):
        nonlocal calls
        calls += event in ("call", "c_call")

    error = None
    tracemalloc.start()
    sys.setprofile(count)
    try:
        decode_frame(claim)
    except DecodeError as exc:
        error = exc
    finally:
        sys.setprofile(None)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    assert error is not None and "60000x60000 is above the limit" in str(error)
    assert calls < 200 and peak < 100_000  # 23 calls measured


def test_decode_error_is_protocol_error():
    assert issubclass(DecodeError, ProtocolError) and issubclass(EncodeError, ProtocolError)
    assert issubclass(EncodeError, ValueError)


# ----------------------------------------------------------------------------- encode errors

IMG = np.zeros((3, 4), np.uint8)
B1, S1 = np.array([[0, 0, 1, 1]], np.float32), np.array([0.5], np.float32)


def pset(**kw):
    args = dict(seq=0, stamp_ns=0, sonar_id="s", model_id="m", processing_ns=0, boxes=B1, scores=S1)
    return ProposalSet(**{**args, **kw})


def status(**kw):
    args = dict(service_id="svc", model_id="m", uptime_s=1.0, frames_in=0, processed=0, dropped=0, rejected=0)
    return Status(**{**args, **kw})


ENCODE_ERRORS = [
    (
        "float64 image",
        Frame(0, 0, "s", IMG.astype(np.float64)),
        "dtype must be uint8, uint16 or float32, got float64",
    ),
    ("int32 image", Frame(0, 0, "s", IMG.astype(np.int32)), "got int32"),
    (
        "3-D image",
        Frame(0, 0, "s", np.zeros((2, 3, 3), np.uint8)),
        r"must be 2-D \(height, width\), got shape \(2, 3, 3\)",
    ),
    ("list image", Frame(0, 0, "s", [[1, 2]]), "must be a numpy.ndarray"),
    ("empty image", Frame(0, 0, "s", np.zeros((0, 4), np.uint8)), "empty or above the limits"),
    ("wide image", Frame(0, 0, "s", np.zeros((1, 8193), np.uint8)), "above the limits"),
    ("long id", Frame(0, 0, "s" * 256, IMG), "sonar_id is 256 UTF-8 bytes, above the limit MAX_STRING=255"),
    ("long utf-8 id", Frame(0, 0, "é" * 128, IMG), "256 UTF-8 bytes"),
    ("bad id", Frame(0, 0, "a/b", IMG), "invalid sonar_id 'a/b'"),
    ("empty id", Frame(0, 0, "", IMG), "is empty"),
    ("id type", Frame(0, 0, 7, IMG), "sonar_id must be a str"),
    ("negative seq", Frame(-1, 0, "s", IMG), r"seq must be an int in \[0, 2\*\*64 - 1\]"),
    ("huge stamp", Frame(0, 2**64, "s", IMG), "stamp_ns must be an int"),
    ("float seq", Frame(1.5, 0, "s", IMG), "seq must be an int"),
    ("geometry type", Frame(0, 0, "s", IMG, (1, 2, 3, 4)), "geometry must be a FanGeometry"),
    ("geometry scale", Frame(0, 0, "s", IMG, FanGeometry(0, 0, 0.0)), "metres_per_pixel must be > 0"),
    ("geometry nan", Frame(0, 0, "s", IMG, FanGeometry(math.nan, 0, 1.0)), "Frame geometry must be finite"),
    ("boxes shape", pset(boxes=np.zeros((1, 3), np.float32)), r"boxes must have shape \(1, 4\)"),
    ("boxes int", pset(boxes=np.zeros((1, 4), np.int64)), "boxes must be a floating-point array"),
    ("boxes nan", pset(boxes=np.array([[0, 0, np.nan, 1]], np.float32)), "non-finite box coordinate"),
    (
        "boxes overflow",
        pset(boxes=np.array([[0, 0, 1e300, 1]])),
        "non-finite box coordinate .after conversion to float32",
    ),
    ("reversed", pset(boxes=np.array([[2, 0, 1, 1]], np.float32)), "reversed box"),
    ("scores 2-D", pset(scores=np.zeros((1, 1), np.float32)), "scores must be 1-D"),
    ("scores range", pset(scores=np.array([1.5], np.float32)), r"score outside \[0, 1\]"),
    ("range only", pset(range_m=S1), "must both be set or both be None"),
    ("negative range", pset(range_m=-S1, bearing_deg=S1), "range_m must be finite and >= 0"),
    (
        "bearing shape",
        pset(range_m=S1, bearing_deg=np.zeros(2, np.float32)),
        r"bearing_deg must have shape \(1,\)",
    ),
    (
        "too many",
        pset(boxes=np.zeros((10_001, 4), np.float32), scores=np.zeros(10_001, np.float32)),
        "MAX_PROPOSALS",
    ),
    ("model too long", pset(model_id="m" * 300), "model_id is 300 UTF-8 bytes"),
    ("status uptime", status(uptime_s=-1.0), "uptime_s must be finite and >= 0"),
    ("status uptime nan", status(uptime_s=math.nan), "uptime_s must be finite"),
    ("status latency", status(latency_p99_ms=math.inf), "latency_p99_ms must be NaN or a finite float32"),
    ("status counter", status(dropped=-1), "dropped must be an int"),
    ("status error", status(last_error="x" * 256), "last_error is 256 UTF-8 bytes"),
    ("status id", status(service_id="a b"), "invalid service_id"),
    ("not a message", "hello", "not a protocol message: str"),
]


@pytest.mark.parametrize("msg,match", [c[1:] for c in ENCODE_ERRORS], ids=[c[0] for c in ENCODE_ERRORS])
def test_encode_error(msg, match):
    with pytest.raises(EncodeError, match=match):
        encode_message(msg)


def test_typed_encoders_reject_other_types():
    with pytest.raises(EncodeError, match="expected a Frame"):
        encode_frame(status())
    with pytest.raises(EncodeError, match="expected a ProposalSet"):
        encode_proposal_set(status())
    with pytest.raises(EncodeError, match="expected a Status"):
        encode_status(pset())


def test_codec_dispatch_is_keyed_by_version_and_type():
    from sonar_proposals.protocol import MessageType, wire

    every = {(1, MessageType.FRAME), (1, MessageType.PROPOSAL_SET), (1, MessageType.STATUS)}
    assert set(wire.ENCODERS) == set(wire.DECODERS) == every and set(wire.VERSIONS) == {1}
    assert encode_frame(Frame(1, 2, "fls1", np.zeros((3, 4), np.uint8)), version=1) == FRAME_NG
    frame = Frame(1, 2, "fls1", np.zeros((3, 4), np.uint8))
    for version in (0, 2, 255):
        with pytest.raises(EncodeError, match=rf"cannot encode version {version} \(.*implements version 1\)"):
            encode_frame(frame, version=version)
        with pytest.raises(EncodeError, match=f"cannot encode version {version}"):
            encode_message(frame, version=version)
        with pytest.raises(DecodeError, match=rf"unsupported version {version} \(.*implements version 1\)"):
            decode_frame(patch(FRAME_NG, "<B", 4, version))
    with pytest.raises(EncodeError, match="cannot encode version '1'"):
        encode_status(Status("s", "m", 0.0, 0, 0, 0, 0), version="1")  # type: ignore[arg-type]
