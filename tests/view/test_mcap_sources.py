"""``sonar-detect --mcap`` and ``sonar-replay --mcap`` on recordings written by view/'s channels and recorder
(foxglove-sdk's real writer), against the same frames as PNG files."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from sonar_proposals.protocol import Frame
from sonar_proposals.runtime import loader
from sonar_proposals.runtime.detect import main as detect
from sonar_proposals.runtime.errors import SourceError
from sonar_proposals.runtime.png import write_png
from sonar_proposals.runtime.sources.mcap import McapFrames, decode_raw_image, proto_fields
from sonar_proposals.runtime.synth import synth_frame
from sonar_proposals.view.foxglove import FoxgloveChannels, raw_image
from sonar_proposals.view.record import Recorder
from view_helpers import GEOMETRY, free_port, image, wait_for


def record(path, frames: list[Frame]) -> None:
    channels = FoxgloveChannels("sonar", 10)
    rec = Recorder(path, channels.context, None, 64)
    for f in frames:
        channels.log_frame(f, f.stamp_ns)
    rec.close()


def test_raw_image_decoding_round_trips_every_pixel_type():
    for dtype in (np.uint8, np.uint16, np.float32):
        frame = Frame(3, 12_345_678_901, "s", image(3, (5, 7), dtype))
        data = raw_image(frame).encode()
        img, stamp = decode_raw_image(data)
        assert stamp == 12_345_678_901 and img.dtype == np.dtype(dtype) and np.array_equal(img, frame.image)
    assert proto_fields(b"\x08\x96\x01\x15\x01\x00\x00\x00") == {1: 150, 2: 1}  # varint 150, fixed32 1
    with pytest.raises(SourceError, match="truncated"):
        decode_raw_image(raw_image(Frame(0, 0, "s", image(0))).encode()[:-10])


def test_detect_mcap_equals_detect_on_the_same_frames_as_png(tmp_path, monkeypatch):
    # both runs on the same kernels: each sonar-detect picks blocked or plain by a timed trial at load,
    # and the two round differently in the last bit (runtime/loader.py); under load they may differ
    monkeypatch.setattr(loader, "_trial_ms", lambda session, *args, **kwargs: 1.0)  # the first: blocked
    pngs = tmp_path / "png"
    pngs.mkdir()
    frames = []
    for seed in range(3):
        img = synth_frame(seed).image
        write_png(pngs / f"f{seed}.png", img)
        frames.append(Frame(seed, 1_000 + seed, "s", img, GEOMETRY if seed == 1 else None))
    record(tmp_path / "rec.mcap", frames)
    assert detect(["--images", str(pngs), "--out", str(tmp_path / "png.jsonl"), "--top-k", "20"]) == 0
    assert (
        detect(["--mcap", str(tmp_path / "rec.mcap"), "--out", str(tmp_path / "m.jsonl"), "--top-k", "20"])
        == 0
    )
    a = [json.loads(x) for x in (tmp_path / "png.jsonl").read_text().splitlines()]
    b = [json.loads(x) for x in (tmp_path / "m.jsonl").read_text().splitlines()]
    assert [r["image"] for r in b] == ["rec#0", "rec#1", "rec#2"]
    assert [r["proposals"] for r in a] == [r["proposals"] for r in b] and len(a[0]["proposals"]) == 20
    assert "range_bearing" in b[1] and "range_bearing" not in b[0]  # the geometry travels


def test_several_sonars_need_a_topic(tmp_path):
    record(tmp_path / "two.mcap", [Frame(0, 1, "a", image(0)), Frame(0, 2, "b", image(1))])
    with pytest.raises(SourceError, match="--topic"):
        McapFrames(tmp_path / "two.mcap")
    (only,) = list(McapFrames(tmp_path / "two.mcap", "/sonar/b/image"))
    assert np.array_equal(only.image, image(1)) and only.stamp_ns == 2
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all")
    assert detect(["--mcap", str(tmp_path / "junk.mcap")]) == 2


@pytest.mark.zenoh
def test_replay_mcap_publishes_the_recorded_frames(tmp_path):
    import zenoh
    from sonar_proposals.protocol import FrameSubscriber
    from sonar_proposals.protocol.session import make_config

    frames = [Frame(s, 10_000 + s, "x", image(s, (40, 30), np.uint16), GEOMETRY) for s in range(4)]
    record(tmp_path / "rec.mcap", frames)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = zenoh.open(make_config(mode="peer", listen=[endpoint], no_multicast_scouting=True))
    got: list[Frame] = []
    sub = FrameSubscriber(session, callback=got.append)
    try:
        argv = ["--mcap", str(tmp_path / "rec.mcap"), "--rate", "0", "--sonar", "back", "-e", endpoint]
        run = subprocess.run(
            [sys.executable, "-m", "sonar_proposals.runtime.replay", *argv, "--no-multicast-scouting"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert run.returncode == 0, run.stderr
        wait_for(lambda: len(got) == 4, 10, "4 frames")
    finally:
        sub.close()
        session.close()
    for sent, back in zip(frames, got):
        assert (back.sonar_id, back.stamp_ns, back.geometry) == ("back", sent.stamp_ns, GEOMETRY)
        assert np.array_equal(back.image, sent.image) and back.image.dtype == np.uint16
