"""``sonar-view --record``: a real sonar-view fed over real Zenoh, its MCAP read back with the ``mcap`` library."""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from view_helpers import GEOMETRY, corners, image, proposal_set, protobuf_class, status, wait_for

pytestmark = pytest.mark.zenoh
BIG = (480, 320)  # ~150 KiB of noise a frame: a few make a chunk, a few dozen a rotated file


def read_mcap(path: Path) -> list[tuple[str, int, object]]:
    """(topic, log_time, decoded message) of every message, in file order (protobuf or JSON)."""
    from mcap.reader import make_reader

    out, classes = [], {}
    with open(path, "rb") as f:
        for schema, channel, msg in make_reader(f).iter_messages(log_time_order=False):
            if channel.message_encoding == "protobuf":
                cls = classes.setdefault(schema.name, protobuf_class(schema.name, schema.data))
                out.append((channel.topic, msg.log_time, cls.FromString(msg.data)))
            else:
                out.append((channel.topic, msg.log_time, json.loads(msg.data)))
    return out


def send(hub, sonar: str, seqs, shape=(48, 32), pause: float = 0.01) -> None:
    pub = hub.frames(sonar)
    for seq in seqs:
        geometry = GEOMETRY if seq % 2 == 0 else None
        pub.publish(image(seq, shape), seq=seq, stamp_ns=1_000 + seq, geometry=geometry)
        hub.proposals.publish(proposal_set(sonar, seq, stamp_ns=1_000 + seq))
        time.sleep(pause)


def ready(hub, sonar: str) -> None:
    assert hub.frames(sonar).wait_for_subscriber(15), "sonar-view never subscribed"
    time.sleep(0.5)  # the other two subscriptions travel with the first


def test_recording_holds_every_message_in_order(view_spawn, view_hub, tmp_path):
    path = tmp_path / "dive.mcap"
    view = view_spawn.view(view_hub.endpoint, "--no-http", "--record", str(path), "--show", "4")
    ready(view_hub, "a")
    send(view_hub, "a", range(8))
    view_hub.status.publish(status("svc"))
    time.sleep(1.0)
    assert view.proc.stop() == 0
    counters = view.counters()
    assert (counters["frames"], counters["proposals"], counters["paired"]) == (8, 8, 8)
    msgs = read_mcap(path)
    assert [t for t, _, _ in msgs].count("/sonar/a/image") == 8
    log_times = [lt for _, lt, _ in msgs]
    assert log_times == sorted(log_times)
    geo = [m for t, _, m in msgs if t == "/sonar/a/geometry"]
    assert [g["seq"] for g in geo] == list(range(8))
    assert geo[0]["geometry"] == {
        "apex_x": 160.0,
        "apex_y": 600.0,
        "metres_per_pixel": 0.012,
        "orientation_deg": 0.0,
    }
    assert geo[1]["geometry"] is None
    images = [m for t, _, m in msgs if t == "/sonar/a/image"]
    for seq, im in enumerate(images):
        assert (im.width, im.height, im.encoding, im.step, im.frame_id) == (32, 48, "mono8", 32, "a")
        assert im.timestamp.seconds * 10**9 + im.timestamp.nanos == 1_000 + seq
        assert im.data == image(seq).tobytes()  # lossless
    anns = [m for t, _, m in msgs if t == "/sonar/a/proposals"]
    assert [dict((kv.key, kv.value) for kv in a.metadata)["seq"] for a in anns] == [str(s) for s in range(8)]
    for seq, a in enumerate(anns):
        ps = proposal_set("a", seq)
        got = [[(p.x, p.y) for p in pa.points] for pa in a.points]
        assert got == corners(ps.boxes[:4]) and all(pa.type == 2 for pa in a.points)  # LINE_LOOP
        assert [t.text for t in a.texts] == [f"{i + 1} {s:.2f}" for i, s in enumerate(ps.scores[:4])]
    (st,) = [m for t, _, m in msgs if t == "/sonar/service/svc/status"]
    assert (st["frames_in"], st["processed"], st["dropped"], st["latency_p99_ms"]) == (3, 2, 1, 6.0)


def test_rotation_by_size(view_spawn, view_hub, tmp_path):
    path = tmp_path / "dive.mcap"
    args = ("--no-http", "--record", str(path), "--record-max-mb", "1", "--record-chunk-kb", "64")
    view = view_spawn.view(view_hub.endpoint, *args)
    ready(view_hub, "a")
    send(view_hub, "a", range(20), BIG)
    time.sleep(1.0)
    assert view.proc.stop() == 0
    files = [Path(p) for p in view.counters()["files"]]
    assert files[:3] == [path, tmp_path / "dive-1.mcap", tmp_path / "dive-2.mcap"]
    seqs = []
    for f in files:
        assert f.stat().st_size <= 1024 * 1024 + 200 * 1024  # one frame past the limit at most
        seqs += [m["seq"] for t, _, m in read_mcap(f) if t == "/sonar/a/geometry"]
    assert seqs == list(range(20))


def test_killed_recording_is_readable_up_to_its_last_chunk(view_spawn, view_hub, tmp_path):
    from mcap.stream_reader import StreamReader
    from sonar_proposals.runtime.detect import main as detect
    from sonar_proposals.runtime.sources.mcap import McapFrames, decode_raw_image

    path = tmp_path / "cut.mcap"
    view = view_spawn.view(view_hub.endpoint, "--no-http", "--record", str(path), "--record-chunk-kb", "64")
    ready(view_hub, "a")
    send(view_hub, "a", range(12), BIG)
    wait_for(lambda: path.stat().st_size > 1024 * 1024, 20, "1 MiB recorded")
    view.proc.popen.send_signal(signal.SIGKILL)
    view.proc.popen.wait(10)
    got, error = [], None
    try:
        with open(path, "rb") as f:
            for rec in StreamReader(f).records:
                if type(rec).__name__ == "Message" and len(rec.data) > 100_000:
                    got.append(decode_raw_image(rec.data))
    except Exception as exc:  # noqa: BLE001 - the cut chunk
        error = exc
    assert error is not None or len(got) == 12  # cut mid-chunk, or every chunk finished before the kill
    assert len(got) >= 5
    for seq, (im, stamp) in enumerate(got):
        assert stamp == 1_000 + seq and np.array_equal(im, image(seq, BIG))
    frames = list(McapFrames(path))
    good = [f for f in frames if f.image is not None]
    assert len(good) == len(got)
    if error is not None:
        assert frames[-1].fatal and f"after {len(got)} frames" in frames[-1].error
        out = tmp_path / "cut.jsonl"
        assert detect(["--mcap", str(path), "--out", str(out), "--top-k", "3"]) == 1
        lines = [json.loads(x) for x in out.read_text().splitlines()]
        assert len(lines) == len(got) + 1 and "error" in lines[-1]
    assert os.path.getsize(path) > 0
