"""ViewConfig (the flags, their checks) and the pairing of ProposalSets with frames (hand-made messages)."""

from __future__ import annotations

import numpy as np
import pytest
from sonar_proposals.protocol import Frame
from sonar_proposals.view.cli import main
from sonar_proposals.view.config import ViewConfig, parse_config
from sonar_proposals.view.errors import ViewConfigError
from sonar_proposals.view.pairing import PAIR_WAIT_S, Pairer
from sonar_proposals.view.picture import display_u8, page_image
from view_helpers import proposal_set


def test_flags_map_to_the_config(tmp_path):
    cfg = parse_config(["--sonar", "fls1", "--no-http", "--foxglove", "0", "-e", "tcp/127.0.0.1:1"])
    assert (cfg.sonar, cfg.http, cfg.foxglove, cfg.connect, cfg.show) == (
        "fls1",
        None,
        0,
        ("tcp/127.0.0.1:1",),
        10,
    )
    assert parse_config([]) == ViewConfig()  # every default in one place
    for bad in (
        {"http": None},  # nothing to do
        {"show": -1},
        {"max_rate": 0.0},
        {"record": str(tmp_path / "x.txt")},
        {"record": str(tmp_path / "no" / "x.mcap")},
        {"record": str(tmp_path / "x.mcap"), "record_max_mb": 0.5},
        {"http": 9000, "foxglove": 9000},
    ):
        with pytest.raises(ViewConfigError):
            ViewConfig(**bad)
    existing = tmp_path / "old.mcap"
    existing.write_bytes(b"x")
    assert main(["--no-http", "--record", str(existing)]) == 2  # never overwritten
    assert main(["--no-http"]) == 2
    with pytest.raises(SystemExit) as exc:
        parse_config(["--sonar", "a/b"])
    assert exc.value.code == 2


def frame(sonar: str, seq: int) -> Frame:
    return Frame(seq, 0, sonar, np.zeros((4, 4), np.uint8))


def test_pairing_by_sonar_and_seq_bounded():
    p = Pairer(frames_per_sonar=3, max_sonars=2)
    for seq in range(5):
        p.add_frame(frame("a", seq))
    assert p.waiting() == 3 and p.forgotten == 2  # the oldest two forgotten
    (got,) = p.add_proposals(proposal_set("a", 3), arrived_ns=0)
    assert got.frame.seq == 3 and got.frame.sonar_id == "a"
    assert p.add_proposals(proposal_set("b", 3), arrived_ns=0) == []  # waits for its frame
    (late,) = p.add_frame(frame("b", 3))
    assert late.frame.sonar_id == "b" and late.seq == 3
    assert p.add_proposals(proposal_set("a", 0), arrived_ns=0) == []  # forgotten frame: waits in vain
    assert p.expire(now_ns=int(PAIR_WAIT_S * 1e9) - 1) == []
    (lonely,) = p.expire(now_ns=int(PAIR_WAIT_S * 1e9) + 1)
    assert lonely.frame is None and lonely.seq == 0
    assert p.counters() == {"frames": 6, "proposals": 3, "paired": 2, "unpaired": 1, "forgotten": 2}
    p.add_frame(frame("c", 0))  # a third sonar: the least recent one's frames go
    assert p.waiting() <= 2 * 3
    assert p.add_proposals(proposal_set("c", 5), arrived_ns=0) == []
    (gone,) = p.add_frame(frame("c", 6))  # a newer frame: set 5's frame will not come
    assert gone.seq == 5 and gone.frame is None and p.unpaired == 2


def test_page_image_downscales_and_maps_to_gray():
    img16 = np.array([[0, 1000], [500, 65535]], np.uint16)
    assert display_u8(img16).tolist() == [[0, 4], [2, 255]]
    f32 = np.array([[np.nan, -1.0], [0.0, 1.0]], np.float32)
    assert display_u8(f32).tolist() == [[128, 0], [128, 255]]  # NaN as 0, range [-1, 1]
    small, factor = page_image(np.zeros((2048, 8192), np.uint8), 1024)
    assert factor == 8 and small.shape == (256, 1024)
    same, factor = page_image(np.zeros((480, 320), np.uint8), 1024)
    assert factor == 1 and same.shape == (480, 320)
