"""The --demo publisher (runtime/service/demo.py) into a real Zenoh session on 127.0.0.1."""

from __future__ import annotations

import socket
import threading

import pytest
from sonar_proposals.protocol import FanGeometry, Frame
from sonar_proposals.runtime.synth import synth_frame


@pytest.mark.zenoh
@pytest.mark.timeout(60)
def test_demo_loop_publishes_synthetic_frames_with_geometry(svc_spawn):
    from sonar_proposals.protocol import FrameSubscriber, open_session
    from sonar_proposals.runtime.service.demo import demo_loop

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    a = open_session(mode="peer", listen=[endpoint], no_multicast_scouting=True)
    b = open_session(mode="peer", connect=[endpoint], no_multicast_scouting=True)
    got: list[Frame] = []
    stop = threading.Event()
    sub = FrameSubscriber(b, "demo", prefix="lab", callback=got.append)
    t = threading.Thread(target=demo_loop, args=(a, "lab", 50.0, stop))
    try:
        t.start()
        svc_spawn.wait_for(lambda: len(got) >= 10, 30, "10 demo frames")
    finally:
        stop.set()
        t.join(5)
        sub.close()
        b.close()
        a.close()
    assert not t.is_alive()
    seqs = [f.seq for f in got]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(
        seqs
    )  # counts up (early ones may precede the route)
    for f in got:
        sf = synth_frame(f.seq % 8)  # eight seeds, cycled
        assert f.sonar_id == "demo" and (f.image == sf.image).all()
        assert f.geometry == FanGeometry(sf.apex_x, sf.apex_y, sf.metres_per_pixel)
