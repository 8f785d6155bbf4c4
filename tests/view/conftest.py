"""Fixtures of the sonar-view tests: real processes (sonar-view, sonar-proposald), real Zenoh on 127.0.0.1.

``view_hub`` is this test's own Zenoh peer, listening; the processes connect to it (the one everything
connects to, so no sample is lost to a half-built peer mesh). It publishes frames, ProposalSets and
Status with the protocol's publishers.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

sys.path.insert(0, str(Path(__file__).parent))  # view_helpers.py, the helpers the tests share
from view_helpers import free_port, wait_for  # noqa: E402

pytest.importorskip("foxglove", reason="the view extra (foxglove-sdk) is not installed")
pytest.importorskip("websockets", reason="the view extra (websockets) is not installed")


class Proc:
    """A child process, stdout/stderr to files."""

    def __init__(self, args: list[str], folder: Path, name: str):
        self.name = name
        self.out_path, self.err_path = folder / f"{name}.out", folder / f"{name}.err"
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        with open(self.out_path, "wb") as out, open(self.err_path, "wb") as err:
            self.popen = subprocess.Popen(args, stdout=out, stderr=err, env=env)

    def out(self) -> str:
        return self.out_path.read_text(errors="replace")

    def err(self) -> str:
        return self.err_path.read_text(errors="replace")

    def alive(self) -> bool:
        return self.popen.poll() is None

    def line(self, start: str, timeout: float = 30.0) -> str:
        """The first stdout line starting with ``start`` (waiting for it)."""

        def find() -> str | None:
            assert self.alive(), f"{self.name} exited {self.popen.returncode}: {self.err()[-2000:]}"
            return next((ln for ln in self.out().splitlines() if ln.startswith(start)), None)

        return wait_for(find, timeout, f"{self.name}: a line {start!r}")

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 10.0) -> int:
        if self.alive():
            self.popen.send_signal(sig)
            try:
                self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(5)
        return self.popen.returncode


class View:
    """A running ``sonar-view``; ``url`` is its page (when it has one), ``foxglove`` its server's port."""

    def __init__(self, proc: Proc, http: bool, foxglove: bool, record: bool):
        self.proc = proc
        self.url = proc.line("sonar-view: page at ").split()[-1] if http else None
        self.foxglove = int(proc.line("sonar-view: foxglove at ").rsplit(":", 1)[1]) if foxglove else None
        if record:
            proc.line("sonar-view: recording to ")

    def stats(self) -> dict[str, Any]:
        assert self.url is not None
        with urllib.request.urlopen(self.url + "stats", timeout=10) as r:
            return json.load(r)

    def counters(self) -> dict[str, Any]:
        """The counters of the last line, after the process stopped."""
        return json.loads(self.proc.out().splitlines()[-1].split(": ", 1)[1])


class Spawner:
    def __init__(self, folder: Path):
        self.folder, self.procs, self._n = folder, [], 0

    def __call__(self, args: list[str], name: str) -> Proc:
        self._n += 1
        p = Proc(args, self.folder, f"{self._n:02d}-{name}")
        self.procs.append(p)
        return p

    def view(self, endpoint: str, *args: str) -> View:
        argv = [sys.executable, "-m", "sonar_proposals.view.cli", "-e", endpoint, "--no-multicast-scouting"]
        p = self(argv + list(args), "view")
        return View(p, "--no-http" not in args, "--foxglove" in args, "--record" in args)

    def service(self, *args: str) -> Proc:
        argv = [sys.executable, "-m", "sonar_proposals.runtime.service", "--no-multicast-scouting"]
        return self(argv + list(args), "proposald")

    def close(self) -> None:
        for p in self.procs:
            p.stop(timeout=5)


@pytest.fixture
def view_spawn(tmp_path: Path) -> Iterator[Spawner]:
    s = Spawner(tmp_path)
    yield s
    s.close()


class Hub:
    """This test's Zenoh peer (listening on ``endpoint``) with publishers of every message type."""

    def __init__(self) -> None:
        import zenoh
        from sonar_proposals.protocol.client import ProposalPublisher, StatusPublisher
        from sonar_proposals.protocol.session import make_config

        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        conf = make_config(mode="peer", listen=[self.endpoint], no_multicast_scouting=True)
        self.session = zenoh.open(conf)
        self.proposals = ProposalPublisher(self.session)
        self.status = StatusPublisher(self.session)
        self._frames: dict[str, Any] = {}

    def frames(self, sonar: str) -> Any:
        import zenoh
        from sonar_proposals.protocol.client import FramePublisher

        if sonar not in self._frames:
            block = zenoh.CongestionControl.BLOCK
            self._frames[sonar] = FramePublisher(self.session, sonar, congestion_control=block)
        return self._frames[sonar]

    def close(self) -> None:
        for p in self._frames.values():
            p.close()
        self.proposals.close()
        self.status.close()
        self.session.close()


@pytest.fixture
def view_hub() -> Iterator[Hub]:
    h = Hub()
    yield h
    h.close()
