"""The v1 layout table (protocol/v1.py): sizes derived from its structs equal PROTOCOL.md's numbers."""

from __future__ import annotations

from sonar_proposals.protocol import FLAG_GEOMETRY, FLAG_RANGE_BEARING, HEADER_SIZE, MessageType, v1


def test_v1_sizes_are_the_documented_ones():
    lay = v1.LAYOUT
    assert lay.version == 1 and HEADER_SIZE == 4 + 1 + 1 + 2  # magic, version, type, flags
    # Frame: seq u64, stamp_ns u64, width u32, height u32, pixel_type u8, reserved u8, sonar_id_len u16
    assert lay.frame_fixed.size == 8 + 8 + 4 + 4 + 1 + 1 + 2 == 28
    assert lay.geometry.size == 4 * 8 == 32  # apex_x, apex_y, metres_per_pixel, orientation_deg: f64
    # ProposalSet: seq, stamp_ns, processing_ns u64, count u32, sonar_id_len u16, model_id_len u16
    assert lay.proposals_fixed.size == 3 * 8 + 4 + 2 + 2 == 32
    # Status: stamp_ns u64, uptime_s f64, 4 counters u64, 3 latencies f32, 3 string lengths u16
    assert lay.status_fixed.size == 8 + 8 + 4 * 8 + 3 * 4 + 3 * 2 == 66
    assert (lay.box.size, lay.score.size, lay.range_bearing.size) == (16, 4, 8)
    assert lay.proposal_size(False) == 16 + 4 == 20  # box + score
    assert lay.proposal_size(True) == 16 + 4 + 4 + 4 == 28  # + range_m + bearing_deg
    # PROTOCOL.md's ProposalSet example: 2 proposals with range/bearing, ids "fls1" and "objectness-v1"
    assert HEADER_SIZE + lay.proposals_fixed.size + 4 + 13 + 2 * lay.proposal_size(True) == 113


def test_v1_flags_per_type():
    assert dict(v1.LAYOUT.flags) == {
        MessageType.FRAME: FLAG_GEOMETRY,
        MessageType.PROPOSAL_SET: FLAG_RANGE_BEARING,
        MessageType.STATUS: 0,
    }
    assert FLAG_GEOMETRY == FLAG_RANGE_BEARING == 0x0001
    assert set(v1.ENCODERS) == set(v1.DECODERS) == set(MessageType)
