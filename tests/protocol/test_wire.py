"""Wire format v1: round trips of every message (hypothesis); the codec imports no zenoh.

Every decode and encode error, and the dispatch by version: test_wire_errors.py.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from sonar_proposals.protocol import (
    FanGeometry,
    Frame,
    ProposalSet,
    Status,
    decode_any,
    decode_frame,
    decode_proposal_set,
    decode_status,
    encode_frame,
    encode_message,
    encode_proposal_set,
    encode_status,
    keys,
)

U64 = st.integers(0, 2**64 - 1)
IDS = st.text(
    st.characters(blacklist_categories=("Cs", "Cc", "Zs", "Zl", "Zp")), min_size=1, max_size=12
).filter(lambda s: keys._chunk_problem(s) is None)
TEXT = st.text(max_size=40).filter(lambda s: len(s.encode("utf-8", "surrogatepass")) <= 255)
TEXT = TEXT.filter(lambda s: not any(0xD800 <= ord(c) <= 0xDFFF for c in s))
FIN = st.floats(-1e6, 1e6, allow_nan=False)
F32 = st.floats(0, 1e4, width=32)


@st.composite
def images(draw):
    h, w = draw(st.integers(1, 9)), draw(st.integers(1, 9))
    kind = draw(st.sampled_from(["u1", "u2", "f4"]))
    if kind == "f4":  # every float32 bit pattern: NaN payloads, signalling NaN, +-inf, -0, subnormals
        return draw(hnp.arrays(np.uint32, (h, w))).view(np.float32)
    return draw(hnp.arrays(np.dtype(kind), (h, w)))


geometries = st.none() | st.builds(FanGeometry, FIN, FIN, st.floats(1e-6, 1e3), st.floats(-720, 720))
frames = st.builds(Frame, U64, U64, IDS, images(), geometries)


@st.composite
def proposal_sets(draw):
    n = draw(st.integers(0, 12))
    xy = draw(hnp.arrays(np.float32, (n, 2), elements=st.floats(-1e4, 1e4, width=32)))
    wh = draw(hnp.arrays(np.float32, (n, 2), elements=st.floats(0, 1e4, width=32)))
    boxes = np.concatenate([xy, xy + wh], axis=1)
    scores = draw(hnp.arrays(np.float32, (n,), elements=st.floats(0, 1, width=32)))
    rng = brg = None
    if draw(st.booleans()):
        rng = draw(hnp.arrays(np.float32, (n,), elements=F32))
        brg = draw(hnp.arrays(np.float32, (n,), elements=st.floats(-180, 180, width=32)))
    return ProposalSet(draw(U64), draw(U64), draw(IDS), draw(TEXT), draw(U64), boxes, scores, rng, brg)


latency = st.just(math.nan) | F32
statuses = st.builds(
    Status, IDS, TEXT, st.floats(0, 1e9), U64, U64, U64, U64, TEXT, latency, latency, latency, U64
)


@settings(max_examples=60, deadline=None)
@given(frames)
def test_frame_round_trip(frame):
    buf = encode_frame(frame)
    out = decode_frame(buf)
    assert out == frame
    assert out.image.tobytes() == np.ascontiguousarray(frame.image).tobytes()  # bit-exact NaN/inf
    assert decode_any(bytearray(buf)) == frame and decode_any(memoryview(buf)) == frame
    assert encode_message(frame) == buf


@settings(max_examples=60, deadline=None)
@given(proposal_sets())
def test_proposal_set_round_trip(pset):
    buf = encode_proposal_set(pset)
    out = decode_proposal_set(buf)
    assert out == pset and len(out) == len(pset)
    assert out.boxes.dtype == np.float32 and out.boxes.shape == (len(pset), 4)
    assert decode_any(memoryview(buf)) == pset


@settings(max_examples=60, deadline=None)
@given(statuses)
def test_status_round_trip(status):
    buf = encode_status(status)
    assert decode_status(buf) == status and decode_any(buf) == status
    assert encode_message(status) == buf


def test_empty_proposal_set_and_float_conversion():
    empty = ProposalSet(1, 2, "s", "", 3, np.zeros((0, 4), np.float32), np.zeros(0, np.float32))
    out = decode_proposal_set(encode_proposal_set(empty))
    assert out == empty and len(out) == 0 and out.range_m is None
    f64 = ProposalSet(1, 2, "s", "m", 3, [[0.0, 0.0, 1.0, 1.0]], np.array([0.5]))
    assert decode_proposal_set(encode_message(f64)).boxes.dtype == np.float32


def test_decoded_arrays_are_read_only_and_owned():
    frame = Frame(0, 0, "s", np.zeros((2, 3), np.float32))
    data = bytearray(encode_frame(frame))
    out = decode_frame(data)
    data[-4:] = b"\xff\xff\xff\xff"  # mutating the source does not change a decoded bytearray
    assert out == frame and not out.image.flags.writeable


def test_range_bearing_formula():
    g = FanGeometry(apex_x=10.0, apex_y=20.0, metres_per_pixel=0.5, orientation_deg=0.0)
    rng, brg = g.range_bearing(np.array([10.0, 14.0, 6.0, 10.0]), np.array([10.0, 20.0, 20.0, 30.0]))
    np.testing.assert_allclose(rng, [5.0, 2.0, 2.0, 5.0])
    np.testing.assert_allclose(brg, [0.0, 90.0, -90.0, -180.0])
    r, b = FanGeometry(0, 0, 1.0, 170.0).range_bearing(1.0, -1.0)  # 45 + 170 wraps to -145
    assert math.isclose(r, math.sqrt(2)) and math.isclose(b, -145.0)
    assert FanGeometry(0, 0, 1.0, 30.0).range_bearing(0.0, 0.0)[1] == 30.0  # apex: orientation
    rb = g.boxes_range_bearing(np.array([[8, 8, 12, 12]], np.float32))
    assert rb[0].dtype == np.float32 and rb[0][0] == 5.0 and rb[1][0] == 0.0


def test_wire_does_not_import_zenoh():
    code = (
        "import sys, numpy as np; import sonar_proposals.protocol as p; "
        "b = p.encode_frame(p.Frame(0, 0, 's', np.zeros((2, 2), np.uint8))); p.decode_any(b); "
        "assert not {'zenoh', 'torch', 'cv2'} & set(sys.modules), sorted(sys.modules)"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
