"""A Zenoh router in its own process, for the service tests: ``python svc_zenoh_router.py PORT``.

Listens on tcp/127.0.0.1:PORT (no multicast scouting), prints ``ready`` once the session is open and
runs until SIGTERM/SIGINT (or until killed).
"""

from __future__ import annotations

import signal
import sys
import threading

import zenoh


def main() -> int:
    port = int(sys.argv[1])
    conf = zenoh.Config()
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("listen/endpoints", f'["tcp/127.0.0.1:{port}"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    stop = threading.Event()
    for s in (signal.SIGTERM, signal.SIGINT):
        signal.signal(s, lambda *_: stop.set())
    session = zenoh.open(conf)
    print("ready", flush=True)
    while not stop.wait(0.5):
        pass
    session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
