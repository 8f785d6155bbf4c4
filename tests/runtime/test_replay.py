"""sonar-replay as a real process publishing to this test's real Zenoh session on 127.0.0.1."""

from __future__ import annotations

import numpy as np
import pytest
from sonar_proposals.protocol import FanGeometry, Frame
from sonar_proposals.protocol.session import make_config as zenoh_config
from sonar_proposals.runtime.png import write_png
from sonar_proposals.runtime.replay import build_parser, synth_config, synthetic_sources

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
    flags = f"--rate 20 --sonar tank --geometry 20,80,0.01,5 -e {endpoint} --no-multicast-scouting"
    replay = svc_spawn.python(
        REPLAY, "--images", str(folder), *flags.split(), "--wait-subscriber", "20", name="replay"
    )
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
        REPLAY,
        *["--images", str(folder), "--list", str(tmp_path / "list.txt")],
        *"--loop --max-frames 5 --lazy --sonar listed".split(),
        *common,
        name="replay-list",
    )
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


@pytest.mark.zenoh
@pytest.mark.timeout(60)
def test_publish_goes_through_frame_publisher(frames_session, capsys):
    """replay.publish sends through protocol.FramePublisher: its key, seq, stamp and geometry."""
    import threading
    import time

    import zenoh
    from sonar_proposals.runtime.replay import publish

    endpoint, got = frames_session
    session = zenoh.open(zenoh_config(mode="peer", connect=[endpoint], no_multicast_scouting=True))
    try:
        images = [np.full((8, 10), v, np.uint8) for v in (1, 2, 3)]
        sources = [(f"img{i}", lambda img=img: img) for i, img in enumerate(images)]
        argv = ["--synthetic", "3", "--rate", "0", "--sonar", "pub", "--start-seq", "40"]
        args = build_parser().parse_args([*argv, "--wait-subscriber", "20", "-e", endpoint])
        geom = FanGeometry(5.0, 20.0, 0.25, 0.0)
        t0 = time.time_ns()
        assert publish(session, args, sources, geom, threading.Event(), print) == 3
        assert "published 3 frames on sonar/pub/frame" in capsys.readouterr().out
        frames = [f for f in got if f.sonar_id == "pub"]
        assert [f.seq for f in frames] == [40, 41, 42] and all(f.geometry == geom for f in frames)
        assert [int(f.image[0, 0]) for f in frames] == [1, 2, 3] and all(f.stamp_ns >= t0 for f in frames)
        lonely = build_parser().parse_args([*argv, "--prefix", "elsewhere", "--wait-subscriber", "0.2"])
        assert publish(session, lonely, sources[:1], None, threading.Event(), print) == 1
        assert (
            "no subscriber on elsewhere/pub/frame after 0.2 s; publishing anyway" in capsys.readouterr().err
        )
    finally:
        session.close()


def test_bad_folder_and_list_exit_1_with_one_line(tmp_path, capsys):
    from sonar_proposals.runtime.replay import main

    assert main(["--images", str(tmp_path / "nope")]) == 1
    assert capsys.readouterr().err == f"sonar-replay: error: {tmp_path / 'nope'}: not a folder\n"
    assert main(["--images", str(tmp_path), "--list", str(tmp_path / "missing.txt")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("sonar-replay: error: ") and "missing.txt: cannot read list file" in err
    assert err.count("\n") == 1


def test_bad_zenoh_flags_exit_2(tmp_path, capsys):
    from sonar_proposals.runtime.replay import main

    assert main(["--synthetic", "1", "--cfg", "no-colon"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("sonar-replay: error: bad Zenoh configuration: --cfg expects KEY:VALUE")
