"""``sonar-view --foxglove``: a WebSocket client speaking Foxglove's protocol (``foxglove.sdk.v1``) reads
the channels a real sonar-view serves and decodes them with the protobuf schemas the server advertises."""

from __future__ import annotations

import base64
import itertools
import json
import struct
import threading
import time

import numpy as np
import pytest
from view_helpers import GEOMETRY, corners, image, proposal_set, protobuf_class

pytestmark = pytest.mark.zenoh
SHOW = 3


def publish_until(hub, stop: threading.Event) -> None:
    pub = hub.frames("a")
    seq = 0
    while not stop.is_set():
        pub.publish(image(seq), seq=seq, stamp_ns=5_000 + seq, geometry=GEOMETRY)
        hub.proposals.publish(proposal_set("a", seq, stamp_ns=5_000 + seq))
        seq += 1
        stop.wait(0.05)


def test_foxglove_client_decodes_the_proposals_and_the_image(view_spawn, view_hub):
    from websockets.sync.client import connect

    view = view_spawn.view(view_hub.endpoint, "--no-http", "--foxglove", "0", "--show", str(SHOW))
    assert view_hub.frames("a").wait_for_subscriber(15)
    stop = threading.Event()
    sender = threading.Thread(target=publish_until, args=(view_hub, stop), daemon=True)
    sender.start()
    channels, subs, got, ids = {}, {}, {}, itertools.count(1)
    try:
        with connect(
            f"ws://127.0.0.1:{view.foxglove}", subprotocols=["foxglove.sdk.v1"], max_size=None
        ) as ws:
            assert ws.subprotocol == "foxglove.sdk.v1"
            deadline = time.monotonic() + 30
            wanted = ("/sonar/a/image", "/sonar/a/proposals")
            while len(got) < 2:
                assert time.monotonic() < deadline, f"advertised {sorted(channels)}, got {sorted(got)}"
                msg = ws.recv(timeout=10)
                if isinstance(msg, str):
                    op = json.loads(msg)
                    if op["op"] == "advertise":
                        channels.update({ch["topic"]: ch for ch in op["channels"]})
                    elif op["op"] == "status":  # a subscribe sent as the advertise arrives may be refused
                        subs = {i: t for i, t in subs.items() if t in got}
                    todo = [t for t in wanted if t in channels and t not in subs.values()]
                    if todo:
                        new = {next(ids): t for t in todo}
                        subs.update(new)
                        req = [{"id": i, "channelId": channels[t]["id"]} for i, t in new.items()]
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": req}))
                    continue
                opcode, sub_id, _log_time = struct.unpack_from("<BIQ", msg)
                assert opcode == 1
                if sub_id in subs:
                    got.setdefault(subs[sub_id], msg[13:])
    finally:
        stop.set()
        sender.join(5)
    ann_ch, img_ch = channels["/sonar/a/proposals"], channels["/sonar/a/image"]
    assert (ann_ch["schemaName"], ann_ch["encoding"]) == ("foxglove.ImageAnnotations", "protobuf")
    Annotations = protobuf_class(ann_ch["schemaName"], base64.b64decode(ann_ch["schema"]))
    ann = Annotations.FromString(got["/sonar/a/proposals"])
    seq = int({kv.key: kv.value for kv in ann.metadata}["seq"])
    ps = proposal_set("a", seq)
    assert [[(p.x, p.y) for p in pa.points] for pa in ann.points] == corners(ps.boxes[:SHOW])
    assert ann.timestamp.seconds * 10**9 + ann.timestamp.nanos == 5_000 + seq
    assert [t.text for t in ann.texts] == ["1 0.90", "2 0.80", "3 0.70"]
    RawImage = protobuf_class(img_ch["schemaName"], base64.b64decode(img_ch["schema"]))
    im = RawImage.FromString(got["/sonar/a/image"])
    seq = im.timestamp.nanos - 5_000
    assert (im.width, im.height, im.encoding) == (32, 48, "mono8")
    assert np.array_equal(np.frombuffer(im.data, np.uint8).reshape(48, 32), image(seq))
