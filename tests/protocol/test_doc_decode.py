"""PROTOCOL.md is enough to decode: a struct + numpy decoder written from the doc, and the doc's hex examples."""

from __future__ import annotations

import math
import re
import struct
from pathlib import Path

import numpy as np
import sonar_proposals.protocol as protocol
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from sonar_proposals.protocol import FanGeometry, Frame, ProposalSet, Status

DOC = Path(protocol.__file__).with_name("PROTOCOL.md")
STAMP = 1_700_000_000_123_456_789


def doc_decode_proposal_set(buf: bytes) -> dict:
    """Decoder written from PROTOCOL.md sections 2 and 5 only (no library code)."""
    magic, version, mtype, flags = struct.unpack_from("<4sBBH", buf, 0)
    assert (magic, version, mtype) == (b"SNRP", 1, 2) and flags & ~1 == 0
    seq, stamp_ns, processing_ns, n, ls, lm = struct.unpack_from("<QQQIHH", buf, 8)
    sonar_id = buf[40 : 40 + ls].decode("utf-8")
    model_id = buf[40 + ls : 40 + ls + lm].decode("utf-8")
    a = 40 + ls + lm
    assert len(buf) == a + n * (28 if flags & 1 else 20)
    out = dict(seq=seq, stamp_ns=stamp_ns, sonar_id=sonar_id, model_id=model_id, processing_ns=processing_ns)
    out["boxes"] = np.frombuffer(buf, "<f4", 4 * n, a).reshape(n, 4)
    out["scores"] = np.frombuffer(buf, "<f4", n, a + 16 * n)
    out["range_m"] = np.frombuffer(buf, "<f4", n, a + 20 * n) if flags & 1 else None
    out["bearing_deg"] = np.frombuffer(buf, "<f4", n, a + 24 * n) if flags & 1 else None
    return out


def same(a, b) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return np.asarray(a, np.float32).tobytes() == np.asarray(b, np.float32).tobytes()


@st.composite
def proposal_sets(draw):
    n = draw(st.integers(0, 20))
    xy = draw(hnp.arrays(np.float32, (n, 2), elements=st.floats(0, 4000, width=32)))
    boxes = np.concatenate([xy, xy + np.float32(draw(st.floats(0, 100, width=32)))], axis=1)
    scores = draw(hnp.arrays(np.float32, (n,), elements=st.floats(0, 1, width=32)))
    rb = draw(st.booleans())
    rng = np.linspace(0, 50, n, dtype=np.float32) if rb else None
    brg = np.linspace(-60, 60, n, dtype=np.float32) if rb else None
    ids = st.text("abcXYZ09-_.é", min_size=1, max_size=20)
    seq, stamp, proc = (draw(st.integers(0, 2**64 - 1)) for _ in range(3))
    return ProposalSet(seq, stamp, draw(ids), draw(ids), proc, boxes, scores, rng, brg)


@settings(max_examples=40, deadline=None)
@given(proposal_sets())
def test_doc_decoder_matches_encoder(pset):
    d = doc_decode_proposal_set(protocol.encode_proposal_set(pset))
    for name in ("seq", "stamp_ns", "sonar_id", "model_id", "processing_ns"):
        assert d[name] == getattr(pset, name)
    for name in ("boxes", "scores", "range_m", "bearing_deg"):
        assert same(d[name], getattr(pset, name)), name


def hex_block(name: str) -> bytes:
    """Bytes of the ```hexdump NAME``` block of PROTOCOL.md, checking its offset column."""
    m = re.search(rf"^```hexdump {name}\n(.*?)^```", DOC.read_text("utf-8"), re.S | re.M)
    assert m, f"no hexdump {name} block in {DOC}"
    out = bytearray()
    for line in m.group(1).splitlines():
        offset, data, _note = line.split("|", 2)
        assert int(offset, 16) == len(out), line
        out += bytes.fromhex(data)
    return bytes(out)


def test_doc_proposal_set_example():
    buf = hex_block("proposalset")
    assert len(buf) == 113
    d = doc_decode_proposal_set(buf)
    assert d["seq"] == 42 and d["stamp_ns"] == STAMP and d["processing_ns"] == 3_500_000
    assert d["sonar_id"] == "fls1" and d["model_id"] == "objectness-v1"
    assert d["boxes"].tolist() == [[1, 0, 3, 2], [4, 0, 6, 2]] and d["scores"].tolist() == [0.875, 0.25]
    assert d["range_m"][0] == 1.5 and d["range_m"][1].view(np.uint32) == 0x4007C3B6
    assert d["bearing_deg"].tolist() == [0.0, 45.0]
    geom = FanGeometry(2.0, 4.0, 0.5, 0.0)
    rng, brg = geom.boxes_range_bearing(d["boxes"])
    expected = ProposalSet(42, STAMP, "fls1", "objectness-v1", 3_500_000, d["boxes"], d["scores"], rng, brg)
    assert protocol.decode_proposal_set(buf) == expected
    assert protocol.encode_proposal_set(expected) == buf  # the doc is what the encoder produces today


def test_doc_frame_example():
    buf = hex_block("frame")
    frame = Frame(
        42, STAMP, "fls1", np.arange(12, dtype=np.uint8).reshape(3, 4), FanGeometry(2.0, 4.0, 0.5, 0.0)
    )
    assert protocol.decode_frame(buf) == frame and protocol.encode_frame(frame) == buf


def test_doc_status_example():
    buf = hex_block("status")
    status = Status(
        "proposald-1", "objectness-v1", 12.5, 100, 97, 2, 1, "bad magic", 4.5, 6.25, math.nan, STAMP + 10**9
    )
    assert protocol.decode_status(buf) == status and protocol.encode_status(status) == buf


def test_doc_states_the_limits():
    text = DOC.read_text("utf-8")
    for name in ("MAX_WIDTH", "MAX_HEIGHT", "MAX_PIXELS", "MAX_PROPOSALS", "MAX_STRING", "MAX_MESSAGE_BYTES"):
        value = getattr(protocol, name)
        assert re.search(rf"`{name}`\s*\|\s*{value}\b", text), name
