"""sonar-replay as a real process publishing to this test's real Zenoh session on 127.0.0.1."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from sonar_proposals.protocol import FanGeometry, Frame
from sonar_proposals.protocol.session import make_config as zenoh_config
from sonar_proposals.runtime.png import write_png
from sonar_proposals.runtime.replay import build_parser, main, open_source, synth_config
from sonar_proposals.runtime.sources.aris import aris_fan, open_aris
from sonar_proposals.runtime.sources.frames import SourceFrame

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
    for bad in (["--bag", "b"], ["--aris", "a", "--topic", "/t"], ["--aris", "a", "--list", "l"]):
        with pytest.raises(SystemExit) as exc:
            main(bad)
        assert exc.value.code == 2, bad
    a = p.parse_args(["--aris", "rec.aris"])
    assert a.rate is None and a.aris == Path("rec.aris")  # no --rate: the recorded timing
    src = open_source(p.parse_args(["--synthetic", "2", "--size", "64x96", "--seed", "5"]))
    frames = list(src)
    assert [f.name for f in frames] == ["synthetic-5", "synthetic-6"] and frames[0].image.shape == (96, 64)
    assert frames[0].geometry.metres_per_pixel == pytest.approx(synth_config(64, 96).metres_per_pixel)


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
        sources = [SourceFrame(f"img{i}", img) for i, img in enumerate(images)]
        argv = ["--synthetic", "3", "--rate", "0", "--sonar", "pub", "--start-seq", "40"]
        args = build_parser().parse_args([*argv, "--wait-subscriber", "20", "-e", endpoint])
        geom = FanGeometry(5.0, 20.0, 0.25, 0.0)
        t0 = time.time_ns()
        args.geometry = geom
        assert publish(session, args, sources, threading.Event(), print) == (3, None)
        assert "published 3 frames on sonar/pub/frame" in capsys.readouterr().out
        frames = [f for f in got if f.sonar_id == "pub"]
        assert [f.seq for f in frames] == [40, 41, 42] and all(f.geometry == geom for f in frames)
        assert [int(f.image[0, 0]) for f in frames] == [1, 2, 3] and all(f.stamp_ns >= t0 for f in frames)
        lonely = build_parser().parse_args([*argv, "--prefix", "elsewhere", "--wait-subscriber", "0.2"])
        assert publish(session, lonely, sources[:1], threading.Event(), print) == (1, None)
        assert (
            "no subscriber on elsewhere/pub/frame after 0.2 s; publishing anyway" in capsys.readouterr().err
        )
    finally:
        session.close()


def test_bad_folder_and_list_exit_1_with_one_line(tmp_path, capsys):
    assert main(["--images", str(tmp_path / "nope")]) == 1
    assert capsys.readouterr().err == f"sonar-replay: error: {tmp_path / 'nope'}: not a folder\n"
    assert main(["--images", str(tmp_path), "--list", str(tmp_path / "missing.txt")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("sonar-replay: error: ") and "missing.txt: cannot read list file" in err
    assert err.count("\n") == 1


def test_bad_zenoh_flags_exit_2(tmp_path, capsys):
    assert main(["--synthetic", "1", "--cfg", "no-colon"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("sonar-replay: error: bad Zenoh configuration: --cfg expects KEY:VALUE")


# ------------------------------------------------------------------ ARIS recordings and ROS bags


def _aris_fans(path: Path):
    with open_aris(path) as f:
        return [aris_fan(fr) for fr in f]


def _published_seconds(out: str) -> float:
    line = next(x for x in out.splitlines() if x.startswith("published") and " in " in x)
    return float(line.split(" in ")[1].split(" s ")[0])


@pytest.mark.zenoh
@pytest.mark.timeout(60)
def test_replay_aris_at_the_recorded_timing(svc_spawn, frames_session, aris_sample, tmp_path):
    endpoint, got = frames_session
    common = ["-e", endpoint, "--no-multicast-scouting", "--wait-subscriber", "20"]
    replay = svc_spawn.python(REPLAY, "--aris", str(aris_sample), "--sonar", "aris", *common, name="aris")
    cut = tmp_path / "cut.aris"
    cut.write_bytes(aris_sample.read_bytes()[: 1024 + 2 * (1024 + 96000) + 2000])
    broken = svc_spawn.python(
        REPLAY, "--aris", str(cut), "--sonar", "cut", "--rate", "10", *common, name="cut"
    )
    assert replay.wait(50) == 0, replay.err()
    assert broken.wait(50) == 1
    assert broken.err().strip().splitlines() == [
        f"sonar-replay: error: {cut}: frame 2 is truncated: 976 of 96000 sample bytes"
    ]
    assert "published 2 frames on sonar/cut/frame" in broken.out()
    # sample.aris spans 0.764 s from its first frame to its last (FrameTime stamps), sent at that pace
    assert 0.7 <= _published_seconds(replay.out()) < 5.0
    svc_spawn.wait_for(lambda: len([f for f in got if f.sonar_id == "aris"]) >= 6, 10, "6 ARIS frames")
    frames = [f for f in got if f.sonar_id == "aris"]
    fans = _aris_fans(aris_sample)
    assert [f.seq for f in frames] == list(range(6))
    for f, fan in zip(frames, fans):
        np.testing.assert_array_equal(f.image, fan.image)
        assert f.geometry == fan.geometry and f.stamp_ns == fan.stamp_ns  # the recorded capture time
    assert [f.seq for f in got if f.sonar_id == "cut"] == [0, 1]


@pytest.mark.zenoh
@pytest.mark.timeout(60)
def test_replay_image_bag_in_native_dtype(svc_spawn, frames_session, tmp_path):
    from sonar_proposals.runtime.ros2.messages import Header, encode_image
    from sonar_proposals.runtime.ros2.msgtypes import IMAGE
    from sonar_proposals.runtime.sources.bag_write import write_bag

    endpoint, got = frames_session
    images = [np.arange(20, dtype=np.uint16).reshape(4, 5) * (1000 + i) for i in range(3)]
    msgs = [(i, encode_image(im, Header(100 + i, 0, "fls"), "mono16")) for i, im in enumerate(images)]
    write_bag(tmp_path / "cam", "/fls/image", IMAGE, msgs, "mcap")
    flags = f"--rate 0 --sonar bag -e {endpoint} --no-multicast-scouting --wait-subscriber 20"
    replay = svc_spawn.python(
        REPLAY, "--bag", str(tmp_path / "cam"), "--topic", "/fls/image", *flags.split(), name="bag"
    )
    assert replay.wait(50) == 0, replay.err()
    svc_spawn.wait_for(lambda: len([f for f in got if f.sonar_id == "bag"]) >= 3, 10, "3 bag frames")
    frames = [f for f in got if f.sonar_id == "bag"]
    for f, im in zip(frames, images):
        assert f.image.dtype == np.uint16 and f.geometry is None
        np.testing.assert_array_equal(f.image, im)
    assert [f.stamp_ns for f in frames] == [100_000_000_000, 101_000_000_000, 102_000_000_000]
    bad = svc_spawn.python(
        REPLAY, "--bag", str(tmp_path / "cam"), "--topic", "/other", *flags.split(), name="bad-topic"
    )
    assert bad.wait(30) == 1
    assert bad.err() == (
        f"sonar-replay: error: {tmp_path / 'cam'}: no topic '/other'; the bag has /fls/image "
        "(sensor_msgs/msg/Image)\n"
    )


@pytest.mark.zenoh
@pytest.mark.timeout(120)
def test_aris_and_bags_into_the_service_give_six_proposal_sets(svc_spawn, aris_sample, tmp_path):
    """sonar-replay --aris, and the same frames through an .mcap, a .db3 and a ROS 1 .bag, into a running
    sonar-proposald: six ProposalSets each, with the range and bearing of the ARIS fan geometry."""
    import zenoh
    from sonar_proposals.protocol import ProposalSubscriber
    from sonar_proposals.protocol.session import DEFAULT_CONNECT_RETRY
    from sonar_proposals.runtime.ros2.msgtypes import PROJECTED_SONAR_IMAGE
    from sonar_proposals.runtime.sources.bag_write import aris_sonar_messages, write_bag

    for storage, name in (("mcap", "m"), ("sqlite3", "s"), ("ros1", "r.bag")):
        write_bag(
            tmp_path / name, "/fls/raw", PROJECTED_SONAR_IMAGE, aris_sonar_messages(aris_sample), storage
        )
    port = svc_spawn.free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    svc_spawn.router(port)
    session = zenoh.open(
        zenoh_config(
            mode="client", connect=[endpoint], no_multicast_scouting=True, connect_retry=DEFAULT_CONNECT_RETRY
        )
    )
    psets: list = []
    sub = ProposalSubscriber(session, callback=psets.append)
    link = f"-m client -e {endpoint} --no-multicast-scouting".split()
    daemon = svc_spawn.python(
        "sonar_proposals.runtime.service", *link, "--service-id", "svc-rec", name="daemon"
    )
    try:

        def answers(sonar):
            return {p.seq: p for p in list(psets) if p.sonar_id == sonar}

        def replay(sonar, *source, rate=()):
            proc = svc_spawn.python(
                REPLAY, *source, "--sonar", sonar, *rate, *link, "--wait-subscriber", "40", name=sonar
            )
            assert proc.wait(60) == 0, proc.err()
            return proc

        replay("warm", "--aris", str(aris_sample), "--max-frames", "1")  # the engine warms up on this size
        svc_spawn.wait_for(lambda: answers("warm") or not daemon.alive(), 30, "the warm-up frame")
        assert daemon.alive(), daemon.err()
        fan = _aris_fans(aris_sample)[0]
        runs = {
            "aris": ["--aris", str(aris_sample)],
            "mcap": ["--bag", str(tmp_path / "m"), "--topic", "/fls/raw"],
            "db3": ["--bag", str(tmp_path / "s" / "s.db3"), "--topic", "/fls/raw"],
            "ros1": ["--bag", str(tmp_path / "r.bag"), "--topic", "/fls/raw"],
        }
        for sonar, source in runs.items():
            out = replay(sonar, *source, rate=() if sonar == "aris" else ("--rate", "4")).out()
            assert f"published 6 frames on sonar/{sonar}/frame" in out
        for sonar in runs:
            got = svc_spawn.wait_for(
                lambda s=sonar: len(answers(s)) == 6 and answers(s), 20, f"6 sets of {sonar}"
            )
            for p in got.values():
                assert len(p.scores) > 0 and p.range_m is not None and p.bearing_deg is not None
                rng, bearing = fan.geometry.boxes_range_bearing(p.boxes)
                np.testing.assert_allclose(p.range_m, rng, rtol=1e-4)
                np.testing.assert_allclose(p.bearing_deg, bearing, atol=1e-3)
    finally:
        sub.close()
        session.close()
