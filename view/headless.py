"""A headless Chromium driven over the Chrome DevTools Protocol, for the page's test and benchmark.

No npm, no WebDriver: Debian's ``chromium`` is started with ``--remote-debugging-port=0``; the port
it picked is read from ``DevToolsActivePort`` in its profile folder, and the page target is driven
over one WebSocket (the ``websockets`` package's synchronous client): navigate, evaluate an
expression, take a screenshot. Chromium reaches for outside hosts on its own, so every request goes
to a proxy that is not there (``127.0.0.1:9``) except loopback, which Chromium never proxies.
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import subprocess
import tempfile
import time
import urllib.request
from pathlib import Path
from typing import Any

CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome")
FLAGS = [
    "--headless=new",
    "--no-sandbox",  # CI runs as root
    "--disable-gpu",
    "--no-first-run",
    "--no-default-browser-check",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-default-apps",
    "--disable-extensions",
    "--proxy-server=http://127.0.0.1:9",  # nothing there: no request leaves the machine
    "--remote-debugging-port=0",
]


def find_chromium() -> str | None:
    for name in CHROMIUM_NAMES:
        path = shutil.which(name)
        if path:
            return path
    return None


class Browser:
    """One headless Chromium with one page; ``close()`` stops it (its own process, by pid)."""

    def __init__(
        self, executable: str | None = None, size: tuple[int, int] = (1280, 800), cpu: int | None = None
    ) -> None:
        """Start Chromium (``cpu``: pinned, with every process it starts, to that CPU)."""
        exe = executable or find_chromium()
        if exe is None:
            raise FileNotFoundError("no chromium on PATH")
        self._profile = tempfile.mkdtemp(prefix="sonar-view-chromium-")
        args = [exe, *FLAGS, f"--user-data-dir={self._profile}", f"--window-size={size[0]},{size[1]}"]
        pin = None if cpu is None else (lambda: os.sched_setaffinity(0, {cpu}))
        self._proc = subprocess.Popen(
            args + ["about:blank"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, preexec_fn=pin
        )
        self._id = 0
        self._ws: Any = None
        self._conn: Any = None
        try:
            port = self._port(30.0)
            self._ws = self._connect(port, 30.0)
        except BaseException:
            self.close()
            raise

    def _port(self, timeout: float) -> int:
        marker = Path(self._profile) / "DevToolsActivePort"
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self._proc.poll() is not None:
                raise RuntimeError(f"chromium exited with {self._proc.returncode}")
            try:
                return int(marker.read_text().split()[0])
            except (OSError, ValueError, IndexError):
                time.sleep(0.05)
        raise TimeoutError("chromium did not open its DevTools port")

    def _connect(self, port: int, timeout: float) -> Any:
        from websockets.sync.client import connect

        deadline = time.monotonic() + timeout
        while True:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=5) as r:
                pages = [t for t in json.load(r) if t.get("type") == "page"]
            if pages:
                self._conn = connect(pages[0]["webSocketDebuggerUrl"], max_size=None, open_timeout=10)
                return self._conn.__enter__()  # the connection, as ``with connect(...) as ws`` gives it
            if time.monotonic() > deadline:
                raise TimeoutError("chromium has no page target")
            time.sleep(0.05)

    @property
    def pid(self) -> int:
        return self._proc.pid

    def call(self, method: str, **params: Any) -> dict[str, Any]:
        """One DevTools command; returns its result (events meanwhile are dropped)."""
        self._id += 1
        self._ws.send(json.dumps({"id": self._id, "method": method, "params": params}))
        while True:
            msg = json.loads(self._ws.recv(timeout=30))
            if msg.get("id") == self._id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})

    def navigate(self, url: str) -> None:
        self.call("Page.navigate", url=url)

    def evaluate(self, expression: str) -> Any:
        """The value of a JavaScript expression in the page (JSON-serialisable; promises awaited)."""
        res = self.call("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in res:
            raise RuntimeError(f"{expression}: {res['exceptionDetails'].get('text')}")
        return res.get("result", {}).get("value")

    def wait_for(self, expression: str, timeout: float) -> Any:
        """Evaluate ``expression`` every 50 ms until it is truthy; its value (TimeoutError after ``timeout``)."""
        deadline = time.monotonic() + timeout
        while True:
            value = self.evaluate(expression)
            if value:
                return value
            if time.monotonic() > deadline:
                raise TimeoutError(f"{expression!r} still false after {timeout} s")
            time.sleep(0.05)

    def screenshot(self, path: str | Path) -> None:
        data = base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])
        tmp = Path(f"{path}.tmp")
        tmp.write_bytes(data)
        os.replace(tmp, path)

    def close(self) -> None:
        if self._ws is not None:
            try:
                self._conn.__exit__(None, None, None)
            except Exception:  # noqa: BLE001 - the browser may be gone already
                pass
        if self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(5)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait(5)
        shutil.rmtree(self._profile, ignore_errors=True)

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
