"""The page's WebSocket and bad input: a set without its frame, a frame of 8192 px, a page gone mid-frame.

A real sonar-view fed over real Zenoh by this test; the page's side is a plain WebSocket client
reading what the browser would (view/picture.py's message), or a raw socket that leaves mid-message.
"""

from __future__ import annotations

import base64
import json
import os
import socket
import struct
import time

import numpy as np
import pytest
from sonar_proposals.protocol import ProposalSet
from sonar_proposals.runtime.png import decode_png
from sonar_proposals.view.picture import split_message
from view_helpers import image, proposal_set, wait_for

pytestmark = pytest.mark.zenoh
WIDE = (2048, 8192)  # H, W: the widest frame the protocol allows, 16 Mpx


def frames_of(ws, sonars: list[str], timeout: float = 20.0) -> dict[str, tuple[dict, bytes]]:
    """The first page message of each of ``sonars`` (selecting each in turn), each acknowledged as drawn."""
    got: dict[str, tuple[dict, bytes]] = {}
    deadline = time.monotonic() + timeout
    while len(got) < len(sonars):
        todo = [s for s in sonars if s not in got]
        ws.send(json.dumps({"op": "select", "sonar": todo[0]}))
        assert time.monotonic() < deadline, f"no frame of {todo}"
        msg = ws.recv(timeout=timeout)
        if isinstance(msg, bytes):
            head, png = split_message(msg)
            ws.send(json.dumps({"op": "drawn", "seq": head["seq"]}))
            got.setdefault(head["sonar"], (head, png))
    return got


def test_set_without_frame_and_a_frame_of_8192_px(view_spawn, view_hub, tmp_path):
    from websockets.sync.client import connect

    rec = tmp_path / "wide.mcap"
    view = view_spawn.view(view_hub.endpoint, "--http", "0", "--show", "3", "--record", str(rec))
    assert view_hub.frames("wide").wait_for_subscriber(15)
    time.sleep(0.5)
    view_hub.proposals.publish(proposal_set("lonely", 7))  # its frame never comes
    wide = image(1, WIDE, np.uint16)
    view_hub.frames("wide").publish(wide, seq=1, stamp_ns=9)
    boxes = np.array([[8000, 2000, 8190, 2046], [0, 0, 10, 10]], np.float32)
    view_hub.proposals.publish(ProposalSet(1, 9, "wide", "m", 0, boxes, np.array([0.9, 0.5], np.float32)))
    with connect(view.url.replace("http", "ws") + "ws", max_size=None) as ws:
        got = frames_of(ws, ["lonely", "wide"])
        head, png = got["lonely"]
        assert (head["seq"], head["has_frame"], head["has_image"], png) == (7, False, False, b"")
        assert head["boxes"] == proposal_set("lonely", 7).boxes[:3].astype(np.float64).tolist()
        head, png = got["wide"]
        small = decode_png(png)
        assert (head["width"], head["height"], head["scale"], head["pixel_type"]) == (
            8192,
            2048,
            0.125,
            "uint16",
        )
        assert small.shape == (256, 1024) and small.dtype == np.uint8
        assert head["boxes"][0] == [8000.0, 2000.0, 8190.0, 2046.0]  # frame pixels: the page scales them
    stats = view.stats()
    assert (stats["unpaired"], stats["paired"]) == (1, 1)
    assert view.proc.stop() == 0
    from mcap.reader import make_reader
    from sonar_proposals.runtime.sources.mcap import decode_raw_image

    with open(rec, "rb") as f:
        images = [m for _, c, m in make_reader(f).iter_messages() if c.topic == "/sonar/wide/image"]
    full, stamp = decode_raw_image(images[0].data)
    assert stamp == 9 and full.dtype == np.uint16 and np.array_equal(full, wide)  # full size, lossless


def handshake(port: int) -> socket.socket:
    """A WebSocket opened by hand on a raw socket (so it can leave in the middle of a message)."""
    s = socket.create_connection(("127.0.0.1", port), timeout=10)
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall(
        (
            f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
        ).encode()
    )
    reply = b""
    while b"\r\n\r\n" not in reply:
        reply += s.recv(4096)
    assert reply.startswith(b"HTTP/1.1 101"), reply[:200]
    return s


def test_page_leaving_mid_frame(view_spawn, view_hub):
    from websockets.sync.client import connect

    view = view_spawn.view(view_hub.endpoint, "--http", "0", "--show", "3")
    port = int(view.url.rsplit(":", 1)[1].strip("/"))
    pub = view_hub.frames("wide")
    assert pub.wait_for_subscriber(15)
    time.sleep(0.5)
    s = handshake(port)
    for seq in range(2):
        pub.publish(image(seq, WIDE, np.uint16), seq=seq)
        view_hub.proposals.publish(proposal_set("wide", seq))
    got = b""
    while len(got) < 5000:  # the status text, then part of the frame's message
        got += s.recv(5000)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))  # reset, no close frame
    s.close()
    wait_for(lambda: view.stats()["pages"] == 0, 20, "the page's end noticed")
    assert view.stats()["disconnects"] == 1
    with connect(view.url.replace("http", "ws") + "ws", max_size=None) as ws:  # the next page is served
        pub.publish(image(5, WIDE, np.uint16), seq=5)
        view_hub.proposals.publish(proposal_set("wide", 5))
        head, png = frames_of(ws, ["wide"])["wide"]
        assert head["seq"] in (1, 5) and decode_png(png).shape == (256, 1024)
    assert view.proc.alive()
