"""The page's server: HTTP for the page and ``/stats``, one WebSocket (``/ws``) per open page.

Built on the ``websockets`` package (asyncio; its ``process_request`` serves the plain HTTP requests
on the same port), in a thread of its own with its own event loop. Why not the stdlib alone: the
WebSocket framing, masking, ping/pong and closing handshake are what that package is for, and it
is small and pure Python.

Flow control, per page: the newest paired set of the page's sonar is kept (one slot per sonar, each
publish replaces it); a page gets the next one only after it said it drew the last (``{"op":
"drawn"}``, or 2 s without it) and at most ``--max-rate`` per second. Sets that arrive meanwhile are
skipped (``skipped`` counts them), never queued. Each slot is encoded once (picture.py), off the
event loop, whichever number of pages asks for it. A Status summary goes to every page once a second.
"""

from __future__ import annotations

import asyncio
import json
import math
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from ..protocol import Status
from .config import MAX_SONARS, ViewConfig
from .pairing import Paired
from .picture import page_message

ACK_TIMEOUT_S = 2.0  # a page that never says "drawn" still gets a frame this often
STATUS_PERIOD_S = 1.0
MAX_SERVICES = 16  # Status of this many services kept (the oldest forgotten)
MAX_INCOMING = 4096  # bytes: a page only ever sends small JSON


@dataclass
class _Slot:
    item: Paired
    version: int  # across all sonars: a page has seen this slot when its version is not newer
    count: int  # this sonar's sets published so far, this one included
    encoded: bytes | None = None


@dataclass(eq=False)  # hashed by identity: pages are kept in a set
class _Page:
    wake: asyncio.Event = field(default_factory=asyncio.Event)
    selected: str | None = None
    seen: dict[str, int] = field(default_factory=dict)  # sonar -> version of the last set sent
    counts: dict[str, int] = field(default_factory=dict)  # sonar -> count of the last set sent
    waiting_since: float | None = None  # monotonic time of the last send not yet acknowledged
    last_sent: float = -math.inf


def status_summary(s: Status) -> dict[str, Any]:
    def ms(v: float) -> float | None:
        return None if math.isnan(v) else round(v, 2)

    return {
        "service_id": s.service_id,
        "model_id": s.model_id,
        "frames_in": s.frames_in,
        "processed": s.processed,
        "dropped": s.dropped,
        "rejected": s.rejected,
        "latency_p50_ms": ms(s.latency_p50_ms),
        "latency_p99_ms": ms(s.latency_p99_ms),
        "last_error": s.last_error,
        "uptime_s": round(s.uptime_s, 1),
    }


class PageServer:
    """Serves ``html`` at ``/``, counters at ``/stats`` and the paired sets over ``/ws``."""

    def __init__(self, cfg: ViewConfig, html: bytes, counters: Callable[[], dict[str, Any]]):
        self.cfg, self._html, self._counters = cfg, html, counters
        self._slots: OrderedDict[str, _Slot] = OrderedDict()
        self._statuses: OrderedDict[str, dict[str, Any]] = OrderedDict()
        self._pages: set[_Page] = set()
        self._lock = threading.Lock()
        self._version = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._stop: asyncio.Event | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self.port: int | None = None
        self.pages_opened = 0
        self.disconnects = 0  # pages gone without a closing handshake, or while a frame was on its way
        self.sent = 0
        self.skipped = 0

    # --------------------------------------------------------------- called from Zenoh's threads
    def publish(self, item: Paired) -> None:
        with self._lock:
            self._version += 1
            old = self._slots.get(item.sonar_id)
            self._slots[item.sonar_id] = _Slot(item, self._version, 1 if old is None else old.count + 1)
            self._slots.move_to_end(item.sonar_id)
            if len(self._slots) > MAX_SONARS:
                self._slots.popitem(last=False)
        self._wake_all()

    def set_status(self, status: Status) -> None:
        with self._lock:
            self._statuses[status.service_id] = status_summary(status)
            self._statuses.move_to_end(status.service_id)
            if len(self._statuses) > MAX_SERVICES:
                self._statuses.popitem(last=False)

    def _wake_all(self) -> None:
        loop = self._loop
        if loop is not None and not loop.is_closed():
            try:
                loop.call_soon_threadsafe(self._wake_pages)
            except RuntimeError:  # the loop closed meanwhile
                pass

    def _wake_pages(self) -> None:
        for page in self._pages:
            page.wake.set()

    # --------------------------------------------------------------- life
    def start(self) -> int:
        """Start serving (a thread); returns the port. Raises OSError if the port cannot be bound."""
        self._thread = threading.Thread(target=self._run, name="sonar-view-page", daemon=True)
        self._thread.start()
        self._ready.wait(10.0)
        if self._error is not None:
            raise self._error
        assert self.port is not None
        return self.port

    def stop(self) -> None:
        loop, stop = self._loop, self._stop
        if loop is not None and stop is not None and not loop.is_closed():
            loop.call_soon_threadsafe(stop.set)
        if self._thread is not None:
            self._thread.join(5.0)

    def _run(self) -> None:
        try:
            asyncio.run(self._serve())
        except BaseException as exc:  # noqa: BLE001 - handed to start() (e.g. the port is taken)
            self._error = exc
            self._ready.set()

    async def _serve(self) -> None:
        from websockets.asyncio.server import serve

        self._loop, self._stop = asyncio.get_running_loop(), asyncio.Event()
        async with serve(
            self._handle,
            self.cfg.http_host,
            self.cfg.http,
            process_request=self._http,
            compression=None,  # PNG is compressed already
            max_size=MAX_INCOMING,
        ) as server:
            self.port = int(next(iter(server.sockets)).getsockname()[1])
            self._ready.set()
            await self._stop.wait()

    # --------------------------------------------------------------- HTTP
    def _response(self, status: int, reason: str, body: bytes, ctype: str) -> Any:
        from websockets.datastructures import Headers
        from websockets.http11 import Response

        headers = Headers(
            [("Content-Type", ctype), ("Content-Length", str(len(body))), ("Cache-Control", "no-store")]
        )
        return Response(status, reason, headers, body)

    def _http(self, connection: Any, request: Any) -> Any:
        path = request.path.split("?", 1)[0]
        if path == "/ws":
            return None  # go on with the WebSocket handshake
        if path in ("/", "/index.html"):
            return self._response(200, "OK", self._html, "text/html; charset=utf-8")
        if path == "/stats":
            body = json.dumps(self.stats()).encode()
            return self._response(200, "OK", body, "application/json")
        return self._response(404, "Not Found", b"not found\n", "text/plain")

    def stats(self) -> dict[str, Any]:
        with self._lock:
            sonars = list(self._slots)
            services = list(self._statuses.values())
        return {
            "pages": len(self._pages),
            "pages_opened": self.pages_opened,
            "disconnects": self.disconnects,
            "sent": self.sent,
            "skipped": self.skipped,
            "sonars": sonars,
            "services": services,
            **self._counters(),
        }

    # --------------------------------------------------------------- one page
    async def _read(self, ws: Any, page: _Page) -> None:
        async for text in ws:
            try:
                op = json.loads(text)
            except (ValueError, TypeError):
                continue
            if not isinstance(op, dict):
                continue
            if op.get("op") == "drawn":
                page.waiting_since = None
            elif op.get("op") == "select" and isinstance(op.get("sonar"), str):
                page.selected = op["sonar"]
            page.wake.set()

    def _pick(self, page: _Page) -> _Slot | None:
        with self._lock:
            if not self._slots:
                return None
            sonar = page.selected if page.selected in self._slots else next(iter(self._slots))
            slot = self._slots[sonar]
        if slot.version <= page.seen.get(sonar, 0):
            return None
        last = page.counts.get(sonar)
        if last is not None and slot.count > last + 1:
            self.skipped += slot.count - last - 1
        page.seen[sonar], page.counts[sonar] = slot.version, slot.count
        return slot

    async def _encoded(self, slot: _Slot) -> bytes:
        if slot.encoded is None:
            slot.encoded = await asyncio.to_thread(
                page_message, slot.item, self.cfg.show, self.cfg.page_max_side
            )
        return slot.encoded

    def _status_text(self) -> str:
        st = self.stats()
        return json.dumps({"type": "status", "show": self.cfg.show, **st})

    async def _handle(self, ws: Any) -> None:
        from websockets.exceptions import ConnectionClosed

        page = _Page()
        self._pages.add(page)
        self.pages_opened += 1
        reader = asyncio.create_task(self._read(ws, page))
        period = 1.0 / self.cfg.max_rate
        next_status = 0.0
        try:
            while not reader.done():
                page.wake.clear()
                now = time.monotonic()
                if now >= next_status:
                    await ws.send(self._status_text())
                    next_status = now + STATUS_PERIOD_S
                if page.waiting_since is not None and now - page.waiting_since >= ACK_TIMEOUT_S:
                    page.waiting_since = None
                wait_until = next_status
                if page.waiting_since is not None:
                    wait_until = min(wait_until, page.waiting_since + ACK_TIMEOUT_S)
                elif now < page.last_sent + period:
                    wait_until = min(wait_until, page.last_sent + period)
                else:
                    slot = self._pick(page)
                    if slot is not None:
                        data = await self._encoded(slot)
                        page.waiting_since = page.last_sent = time.monotonic()
                        await ws.send(data)
                        self.sent += 1
                        continue
                try:
                    await asyncio.wait_for(page.wake.wait(), max(0.001, wait_until - time.monotonic()))
                except asyncio.TimeoutError:
                    pass
        except ConnectionClosed:
            pass
        finally:
            reader.cancel()
            if ws.protocol.close_rcvd is None:  # gone without a closing handshake (mid-frame, say)
                self.disconnects += 1
            self._pages.discard(page)
