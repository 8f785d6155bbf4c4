"""Zenoh configuration of protocol/session.py: the receive limit derived from MAX_MESSAGE_BYTES."""

from __future__ import annotations

import json

from sonar_proposals.protocol.session import RX_MAX_MESSAGE_KEY, RX_MAX_MESSAGE_SIZE, make_config


def test_rx_limit_is_the_protocols_unless_the_user_set_one(tmp_path):
    assert RX_MAX_MESSAGE_SIZE == 64 * 1024 * 1024 + 4096 + 65536  # MAX_MESSAGE_BYTES + 64 KiB framing
    assert json.loads(make_config().get_json(RX_MAX_MESSAGE_KEY)) == 67178496
    assert json.loads(make_config(rx_max_message_size=None).get_json(RX_MAX_MESSAGE_KEY)) == 1 << 30
    mine = make_config(cfg=[f"{RX_MAX_MESSAGE_KEY}:1000000"])
    assert json.loads(mine.get_json(RX_MAX_MESSAGE_KEY)) == 1000000
    f = tmp_path / "z.json5"
    f.write_text("{transport: {link: {rx: {max_message_size: 2000000}}}}")
    assert json.loads(make_config(config_file=str(f)).get_json(RX_MAX_MESSAGE_KEY)) == 2000000
