"""sonar-replay as a real process publishing to this test's real Zenoh session on 127.0.0.1."""

from __future__ import annotations

import numpy as np
import pytest
from sonar_proposals.protocol import FanGeometry, Frame
from sonar_proposals.runtime.png import write_png
from sonar_proposals.runtime.replay import build_parser, synth_config, synthetic_sources
from sonar_proposals.runtime.service_config import zenoh_config

REPLAY = "sonar_proposals.runtime.replay"


def test_flags():
    p = build_parser()
    a = p.parse_args(["--images", "d", "--rate", "0", "--geometry", "1,2,0.5", "-e", "tcp/127.0.0.1:1"])
    assert (
        a.rate == 0.0 and a.geometry == FanGeometry(1.0, 2.0, 0.5, 0.0) and a.connect == ["tcp/127.0.0.1:1"]
    )
    bad_argvs = [
        [],  # a source is required
        ["--images", "d", "--synthetic", "2"],  # one source only
        ["--synthetic", "0"],
        ["--synthetic", "1", "--rate", "-1"],
        ["--synthetic", "1", "--geometry", "1,2,0"],  # metres_per_pixel must be > 0
        ["--synthetic", "1", "--size", "10x10000"],
    ]
    for bad in bad_argvs:
        with pytest.raises(SystemExit) as exc:
            p.parse_args(bad)
        assert exc.value.code == 2, bad
    sources, geom = synthetic_sources(2, (64, 96), 5)
    assert [n for n, _ in sources] == ["synthetic-5", "synthetic-6"] and sources[0][1]().shape == (96, 64)
    assert geom.metres_per_pixel == pytest.approx(synth_config(64, 96).metres_per_pixel)


@pytest.fixture
def frames_session(svc_spawn):
    """A peer session listening on a free port, collecting the frames published to sonar/*/frame."""
    import zenoh
    from sonar_proposals.protocol import FrameSubscriber

    endpoint = f"tcp/127.0.0.1:{svc_spawn.free_port()}"
    session = zenoh.open(zenoh_config(mode="peer", listen=[endpoint], no_multicast_scouting=True))
    got: list[Frame] = []
    sub = FrameSubscriber(session, callback=got.append)
    yield endpoint, got
    sub.close()
    session.close()


@pytest.mark.zenoh
@pytest.mark.timeout(60)
def test_replay_png_folder_skips_bad_file(svc_spawn, frames_session, tmp_path):
    endpoint, got = frames_session
    folder = tmp_path / "frames"
    folder.mkdir()
    rng = np.random.default_rng(1)
    images = {f"f{i:02d}": rng.integers(0, 255, (30 + i, 40), dtype=np.uint8) for i in range(4)}
    for stem, img in images.items():
        write_png(folder / f"{stem}.png", img)
    (folder / "f01b.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"broken")  # sorts between f01 and f02
    (folder / "notes.txt").write_text("not a frame")
    replay = svc_spawn.python(
        REPLAY, "--images", str(folder), "--rate", "20", "--sonar", "tank", "--geometry", "20,80,0.01,5",
        "-e", endpoint, "--no-multicast-scouting", "--wait-subscriber", "20", name="replay",
    )  # fmt: skip
    assert replay.wait(50) == 0, replay.err()
    assert "f01b.png" in replay.err() and "skipping" in replay.err()
    assert "published 4 frames on sonar/tank/frame" in replay.out()
    svc_spawn.wait_for(lambda: len(got) >= 4, 10, "4 frames")
    assert [f.seq for f in got] == [0, 1, 2, 3] and all(f.sonar_id == "tank" for f in got)
    for f, img in zip(got, images.values()):
        np.testing.assert_array_equal(f.image, img)
        assert f.geometry == FanGeometry(20.0, 80.0, 0.01, 5.0)


@pytest.mark.zenoh
@pytest.mark.timeout(60)
def test_replay_list_order_loop_and_synthetic(svc_spawn, frames_session, tmp_path):
    endpoint, got = frames_session
    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(3):
        write_png(folder / f"a{i}.png", np.full((20, 20), i * 10, np.uint8))
    (tmp_path / "list.txt").write_text("# order\na2\nmissing\na0\n")
    common = ["-e", endpoint, "--no-multicast-scouting", "--wait-subscriber", "20", "--rate", "0"]
    listed = svc_spawn.python(
        REPLAY, "--images", str(folder), "--list", str(tmp_path / "list.txt"), "--loop", "--max-frames", "5",
        "--lazy", "--sonar", "listed", *common, name="replay-list",
    )  # fmt: skip
    synth = svc_spawn.python(
        REPLAY, "--synthetic", "3", "--size", "64x96", "--sonar", "syn", *common, name="replay-syn"
    )
    assert listed.wait(50) == 0 and synth.wait(50) == 0, listed.err() + synth.err()
    assert "missing" in listed.err()
    svc_spawn.wait_for(lambda: len(got) >= 8, 10, "8 frames")
    listed_values = [int(f.image[0, 0]) for f in got if f.sonar_id == "listed"]
    assert listed_values == [20, 0, 20, 0, 20]  # list order, looped, stopped by --max-frames
    syn = [f for f in got if f.sonar_id == "syn"]
    assert (
        [f.seq for f in syn] == [0, 1, 2] and syn[0].image.shape == (96, 64) and syn[0].geometry is not None
    )
