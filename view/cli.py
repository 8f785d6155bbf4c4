"""``sonar-view``: the proposals over the fan in a browser page, in Foxglove, and recorded to MCAP.

    sonar-view [--sonar ID] [--http PORT | --no-http] [--show N] [--max-rate HZ]
               [--foxglove PORT] [--record FILE.mcap [--record-max-mb MB]] [zenoh flags]

Subscribes (the standard Zenoh flags, as sonar-proposald) to the frames, ProposalSets and Status of
one sonar or all; prints where the page, the Foxglove server and the recording are; runs until
SIGINT/SIGTERM, then closes the recording (its summary written) and prints the counters. Exit 2: a
bad flag, a recording that exists, a port in use, the ``view`` extra missing.
"""

from __future__ import annotations

import json
import sys

from ..protocol.session import DEFAULT_CONNECT_RETRY, cli_config, stop_on_signals
from .config import parse_config
from .errors import MissingExtraError, ViewError


def _check_extra(cfg) -> None:
    need = []
    if cfg.http is not None:
        need.append("websockets")
    if cfg.foxglove is not None or cfg.record is not None:
        need.append("foxglove")
    for name in need:
        try:
            __import__(name)
        except ImportError:
            raise MissingExtraError(
                f"the {name} package is missing: pip install 'sonar-proposals-tools[view]'"
            ) from None


def main(argv: list[str] | None = None) -> int:
    try:
        cfg = parse_config(argv)
        _check_extra(cfg)
    except ViewError as exc:
        print(f"sonar-view: error: {exc}", file=sys.stderr)
        return 2
    import zenoh

    from ..protocol.client import FrameSubscriber, ProposalSubscriber, StatusSubscriber
    from .app import Viewer

    conf = cli_config(cfg, "sonar-view", DEFAULT_CONNECT_RETRY)
    if conf is None:
        return 2
    stop = stop_on_signals()
    try:
        viewer = Viewer(cfg)
    except ViewError as exc:
        print(f"sonar-view: error: {exc}", file=sys.stderr)
        return 2
    try:
        try:
            lines = viewer.start()
        except OSError as exc:
            print(f"sonar-view: error: cannot serve on the port: {exc.strerror or exc}", file=sys.stderr)
            return 2
        try:
            session = zenoh.open(conf)
        except zenoh.ZError as exc:
            print(f"sonar-view: error: cannot open the Zenoh session: {exc}", file=sys.stderr)
            return 1
        try:
            viewer.subscribers = [
                FrameSubscriber(session, cfg.sonar, cfg.prefix, callback=viewer.on_frame),
                ProposalSubscriber(session, cfg.sonar, cfg.prefix, callback=viewer.on_proposals),
                StatusSubscriber(session, "*", cfg.prefix, callback=viewer.on_status),
            ]
            for line in lines:
                print(f"sonar-view: {line}", flush=True)
            stop.wait()
            for sub in viewer.subscribers:
                sub.close()
        finally:
            session.close()
    finally:
        viewer.close()
    print(f"sonar-view: {json.dumps(viewer.counters())}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
