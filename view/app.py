"""The viewer: what happens to each frame, ProposalSet and Status received (on Zenoh's threads).

A frame is kept for pairing (pairing.py) and logged to the Foxglove channels (foxglove.py: the
Foxglove server and the recording); a ProposalSet is paired with its frame and handed to the page
(page.py) and logged; a Status goes to the page's counters and is logged. Nothing here queues: the
page keeps the newest set per sonar, the channels write through.
"""

from __future__ import annotations

import threading
import time
from importlib import resources
from typing import Any

from ..protocol import Frame, ProposalSet, Status
from .config import ViewConfig
from .pairing import PAIR_WAIT_S, Paired, Pairer


def page_html() -> bytes:
    """The page (view/static/index.html, package data)."""
    return (resources.files("sonar_proposals.view") / "static" / "index.html").read_bytes()


class Viewer:
    """Wires the receivers to the page, the Foxglove channels and the recorder (each optional)."""

    def __init__(self, cfg: ViewConfig) -> None:
        self.cfg = cfg
        self.pairer = Pairer()
        self.page: Any = None
        self.channels: Any = None
        self.recorder: Any = None
        self.foxglove_server: Any = None
        self.statuses = 0
        self.subscribers: list[Any] = []
        self._stop = threading.Event()
        self._expiry = threading.Thread(target=self._expire_loop, name="sonar-view-pairing", daemon=True)
        if cfg.foxglove is not None or cfg.record is not None:
            from .foxglove import FoxgloveChannels

            self.channels = FoxgloveChannels(cfg.prefix, cfg.show)
        if cfg.record is not None:
            from .record import Recorder

            self.recorder = Recorder(
                cfg.record, self.channels.context, cfg.record_max_mb, cfg.record_chunk_kb
            )
            self.channels.after_frame = self.recorder.check
        if cfg.http is not None:
            from .page import PageServer

            self.page = PageServer(cfg, page_html(), self.counters)

    def start(self) -> list[str]:
        """Start the servers; returns the lines that say where they are."""
        lines = []
        self._expiry.start()
        if self.page is not None:
            port = self.page.start()
            lines.append(f"page at http://{self.cfg.http_host}:{port}/")
        if self.cfg.foxglove is not None:
            import foxglove

            self.foxglove_server = foxglove.start_server(
                name="sonar-view",
                host=self.cfg.foxglove_host,
                port=self.cfg.foxglove,
                context=self.channels.context,
            )
            lines.append(f"foxglove at ws://{self.cfg.foxglove_host}:{self.foxglove_server.port}")
        if self.recorder is not None:
            lines.append(f"recording to {self.recorder.current}")
        return lines

    def on_frame(self, frame: Frame) -> None:
        paired = self.pairer.add_frame(frame)
        if self.channels is not None:
            self.channels.log_frame(frame, time.time_ns())
        self._show(paired)

    def on_proposals(self, ps: ProposalSet) -> None:
        now = time.time_ns()
        if self.channels is not None:
            self.channels.log_proposals(ps, now)
        self._show(self.pairer.add_proposals(ps, now))

    def _show(self, items: list[Paired]) -> None:
        if self.page is not None:
            for item in items:
                self.page.publish(item)

    def _expire_loop(self) -> None:
        while not self._stop.wait(PAIR_WAIT_S / 4):
            self._show(self.pairer.expire())

    def on_status(self, status: Status) -> None:
        self.statuses += 1
        if self.page is not None:
            self.page.set_status(status)
        if self.channels is not None:
            self.channels.log_status(status, time.time_ns())

    def counters(self) -> dict[str, Any]:
        c: dict[str, Any] = dict(
            self.pairer.counters(), statuses=self.statuses, waiting=self.pairer.waiting()
        )
        c["malformed"] = sum(s.errors for s in self.subscribers)
        if self.channels is not None:
            c["logged"] = self.channels.logged
        if self.recorder is not None:
            c["files"] = [str(p) for p in self.recorder.files]
        return c

    def close(self) -> None:
        self._stop.set()
        if self._expiry.is_alive():
            self._expiry.join(2.0)
        if self.page is not None:
            self.page.stop()
        if self.foxglove_server is not None:
            self.foxglove_server.stop()
        if self.recorder is not None:
            with self.channels.lock:
                self.recorder.close()
