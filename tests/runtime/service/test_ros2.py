"""``sonar-proposald --ros2`` as a real process, fed and read by a ROS 2 peer written from RMW_ZENOH.md alone
(conftest.py: :class:`RosPeer`). It talks to the service through a Zenoh router on 127.0.0.1, finds the
service's tokens by liveliness query, and checks each Detection2DArray against the native ProposalSet
of the same frame. The flags and the peer's own vectors: test_ros2_config.py.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest


@pytest.mark.zenoh
@pytest.mark.timeout(240)
def test_image_frames_answered_as_detection2darray(image_daemon, ros):
    from sonar_proposals.runtime.replay import synth_config
    from sonar_proposals.runtime.synth import synth_frame

    daemon, peer, session = image_daemon
    sf = synth_frame(7, synth_config(192, 240))
    tokens = ros.service_tokens(session, 7, "sonar_proposald")
    assert set(tokens) == {"NN", "MS", "MP"}, tokens
    nn, ms, mp = (tokens[k].split("/") for k in ("NN", "MS", "MP"))
    assert nn[1:3] == ms[1:3] == mp[1:3] and nn[3] == nn[4] == ms[3] == mp[3]  # domain, zid, node id
    assert nn[5:] == ["NN", "%", "%", "sonar_proposald"]
    assert ms[5:] == [
        "MS",
        "%",
        "%",
        "sonar_proposald",
        "%sonar%image",
        ros.dds(ros.IMAGE_T),
        ros.HASHES[ros.IMAGE_T],
        "2::,5:,:,:,,",
    ]
    assert mp[5:] == [
        "MP",
        "%",
        "%",
        "sonar_proposald",
        "%sonar%detections",
        ros.dds(ros.DET_T),
        ros.HASHES[ros.DET_T],
        "::,10:,:,:,,",
    ]
    gid = ros.gid(tokens["MP"])

    image = sf.image
    frames = {  # stamp (s) -> (payload, key); mono8, mono16, 32FC1, and a Humble publisher's key
        101: (peer.image_cdr(image, "mono8", 101, 5), peer.key),
        102: (peer.image_cdr(image.astype(np.uint16) * 257, "mono16", 102, 5), peer.key),
        103: (peer.image_cdr(image.astype(np.float32) / 255, "32FC1", 103, 5), peer.key),
        104: (peer.image_cdr(image, "mono8", 104, 5), peer.key.rsplit("/", 1)[0] + "/TypeHashNotSupported"),
    }
    for sec, (payload, key) in frames.items():
        stamp = sec * 10**9 + 5

        def answered(stamp=stamp):
            return daemon.pset_at("sonar.image", stamp) and any(
                m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == stamp for m, _ in peer.detections()
            )

        ros.wait(
            answered, 60, f"the answers to the frame at {sec} s", poke=lambda p=payload, k=key: peer.put(p, k)
        )
        msg, att = next(
            (m, a)
            for m, a in peer.detections()
            if m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == stamp
        )
        ros.check_against_native(msg, att, daemon.pset_at("sonar.image", stamp), stamp, gid)
        # --ros-geometry: range and bearing of the box centre (cx, cy), as PROTOCOL.md defines them
        pset, c = daemon.pset_at("sonar.image", stamp), msg.detections[0].bbox.center.position
        dx, dy = (c.x - sf.apex_x) * sf.metres_per_pixel, (sf.apex_y - c.y) * sf.metres_per_pixel
        assert float(pset.range_m[0]) == pytest.approx(math.hypot(dx, dy), rel=1e-5)
        assert float(pset.bearing_deg[0]) == pytest.approx(math.degrees(math.atan2(dx, dy)), abs=1e-4)
    seqs = [struct.unpack_from("<q", a)[0] for _, a in peer.detections()]
    assert seqs == list(range(1, len(seqs) + 1))
    st = daemon.idle_status()
    assert st.frames_in >= len(frames) and st.processed >= len(frames) and st.rejected == 0
    # seq counts the ROS frames accepted from 0 (some replaced in their slot by a newer one: dropped)
    seqs = [p.seq for p in daemon.psets if p.sonar_id == "sonar.image"]
    assert seqs == sorted(set(seqs)) and seqs[-1] == st.frames_in - 1 and len(seqs) == st.processed


@pytest.mark.zenoh
@pytest.mark.timeout(180)
def test_bad_ros_input_is_counted_with_its_reason(image_daemon, ros):
    from sonar_proposals.runtime.replay import synth_config
    from sonar_proposals.runtime.synth import synth_frame

    daemon, peer, _ = image_daemon
    ros.service_tokens(peer.session, 7, "sonar_proposald")
    image = synth_frame(8, synth_config(192, 240)).image
    good = peer.image_cdr(image, "mono8", 300)
    ros.wait(
        lambda: daemon.pset_at("sonar.image", 300 * 10**9), 60, "a first frame", poke=lambda: peer.put(good)
    )
    rgb = peer.image_cdr(np.repeat(image[:, :, None], 3, 2), "rgb8", 301)
    nan = image.astype(np.float32) / 255
    nan[5, 7] = np.nan
    nan_cdr = peer.image_cdr(nan, "32FC1", 303)
    cases = [
        (lambda: peer.put(rgb), "unsupported encoding 'rgb8'"),
        (lambda: peer.put(nan_cdr), "NaN"),
        (lambda: peer.put(good[:60]), "truncated or malformed CDR (60 bytes)"),
        (lambda: peer.put(good, attachment=None), "sample has no attachment"),
        (lambda: peer.put(good, attachment=b"\x00" * 20), "sample attachment is 20 bytes, expected 33"),
        (
            lambda: peer.put(good, key=peer.key.rsplit("/", 1)[0] + "/RIHS01_" + "0" * 64),
            "type hash 'RIHS01_000",
        ),
    ]
    for send, reason in cases:
        before = daemon.idle_status()
        send()

        def counted(before=before, reason=reason):
            s = daemon.statuses[-1]
            return (
                s.rejected == before.rejected + 1
                and s.frames_in == before.frames_in + 1
                and reason in s.last_error
            )

        ros.wait(counted, 20, f"a reject {reason!r}")
        assert daemon.proc.alive()
        assert daemon.statuses[-1].last_error.startswith("ROS /sonar/image: ")
    # a sender whose clock is not set (a stamp before the epoch): answered, the ROS header echoed as is
    early = peer.image_cdr(image, "mono8", -5)
    ros.wait(
        lambda: any(m.header.stamp.sec == -5 for m, _ in peer.detections()),
        30,
        "the answer to a frame stamped before the epoch",
        poke=lambda: peer.put(early),
    )
    err = daemon.proc.err()
    assert '"reason": "message"' in err and '"reason": "attachment"' in err and '"reason": "type_hash"' in err
    assert '"reason": "unusable"' in err
    # still serving
    again = peer.image_cdr(image, "mono8", 302)
    ros.wait(
        lambda: daemon.pset_at("sonar.image", 302 * 10**9),
        60,
        "a frame after the rejects",
        poke=lambda: peer.put(again),
    )


@pytest.mark.zenoh
@pytest.mark.timeout(240)
def test_projected_sonar_image_answered_with_range_and_bearing(ros_stack, ros):
    sp, endpoint, session = ros_stack
    flags = "--ros-domain 9 --ros-namespace /auv --ros-node fls_props --ros-input /auv/fls --ros-input-type projected"
    flags += " --ros-output /auv/fls/proposals --ros-sonar-id oculus"
    daemon = ros.Daemon(sp, endpoint, session, "ros-fan", flags.split())
    peer = ros.RosPeer(session, 9, "/auv/fls", ros.SONAR_T, "/auv/fls/proposals")
    try:
        tokens = ros.service_tokens(session, 9, "fls_props")
        assert set(tokens) == {"NN", "MS", "MP"}, tokens
        assert tokens["NN"].endswith("/NN/%/%auv/fls_props")
        assert tokens["MS"].split("/")[9:12] == ["%auv%fls", ros.dds(ros.SONAR_T), ros.HASHES[ros.SONAR_T]]
        assert tokens["MP"].split("/")[9:11] == ["%auv%fls%proposals", ros.dds(ros.DET_T)]
        rng = np.random.default_rng(3)
        samples = (rng.random((200, 64)) * 60).astype(np.uint8)
        samples[80:95, 20:30] = 250  # a bright target
        bearings = np.linspace(-20.0, 20.0, 64)
        ranges = np.linspace(1.0, 20.0, 200)
        payload = peer.sonar_cdr(samples, bearings, ranges, 500)
        stamp = 500 * 10**9

        def answered():
            return daemon.pset_at("oculus", stamp) and any(
                m.header.stamp.sec == 500 for m, _ in peer.detections()
            )

        ros.wait(answered, 90, "the answer to a ProjectedSonarImage", poke=lambda: peer.put(payload))
        pset = daemon.pset_at("oculus", stamp)
        msg, att = next((m, a) for m, a in peer.detections() if m.header.stamp.sec == 500)
        ros.check_against_native(msg, att, pset, stamp, ros.gid(tokens["MP"]))
        assert (np.abs(pset.bearing_deg) <= 20.5).all() and (pset.range_m <= 20.1).all()
    finally:
        peer.close()
        daemon.close()
        assert daemon.proc.stop() == 0
    err = daemon.proc.err()
    assert '"ros_frames"' in err
    assert '"message": "ROS 2 frames counted"' in err  # the periodic ros status line (the first one)
