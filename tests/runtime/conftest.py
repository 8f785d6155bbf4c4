"""Fixtures of the service tests (tests/runtime/service/, test_replay.py): real processes, real Zenoh on 127.0.0.1.

Every service fixture here is named ``svc_*`` so it cannot clash with fixtures of other runtime tests;
``reference_nms`` is the loop NMS that test_boxes.py and test_suppress.py check against.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

ROUTER_SCRIPT = Path(__file__).with_name("svc_zenoh_router.py")


def _loop_nms(boxes, scores, thr):
    """Loop-based greedy NMS, written independently of the vectorised one."""
    order = sorted(range(len(scores)), key=lambda i: (-scores[i], i))
    keep = []
    for i in order:
        ok = True
        for j in keep:
            b, c = boxes[i], boxes[j]
            iw = max(0.0, min(b[2], c[2]) - max(b[0], c[0]))
            ih = max(0.0, min(b[3], c[3]) - max(b[1], c[1]))
            inter = iw * ih
            union = (b[2] - b[0]) * (b[3] - b[1]) + (c[2] - c[0]) * (c[3] - c[1]) - inter
            if union > 0 and inter / union > thr:
                ok = False
                break
        if ok:
            keep.append(i)
    return keep


@pytest.fixture(scope="session")
def reference_nms():
    return _loop_nms


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Proc:
    """A child process whose stdout/stderr go to files (no pipe can fill up and block it)."""

    def __init__(self, args: list[str], folder: Path, name: str):
        self.args, self.name = args, name
        self.out_path, self.err_path = folder / f"{name}.out", folder / f"{name}.err"
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        with open(self.out_path, "wb") as out, open(self.err_path, "wb") as err:
            self.popen = subprocess.Popen(args, stdout=out, stderr=err, env=env)
        self.pid = self.popen.pid

    def out(self) -> str:
        return self.out_path.read_text(errors="replace")

    def err(self) -> str:
        return self.err_path.read_text(errors="replace")

    def wait(self, timeout: float) -> int:
        return self.popen.wait(timeout)

    def alive(self) -> bool:
        return self.popen.poll() is None

    def wait_output(self, text: str, timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        while text not in self.out():
            assert self.alive(), f"{self.name} exited {self.popen.returncode}: {self.err()[-2000:]}"
            assert time.monotonic() < deadline, f"{self.name}: no {text!r} after {timeout} s"
            time.sleep(0.05)

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 5.0) -> int | None:
        if self.alive():
            self.popen.send_signal(sig)
            try:
                self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(5)
        return self.popen.returncode


class Spawner:
    """Starts processes; at teardown stops (then kills) the ones still running, by their own pid."""

    def __init__(self, folder: Path):
        self.folder = folder
        self.procs: list[Proc] = []
        self._n = 0

    def __call__(self, args: list[str], name: str) -> Proc:
        self._n += 1
        p = Proc(args, self.folder, f"{self._n:02d}-{name}")
        self.procs.append(p)
        return p

    def python(self, module_or_script: str, *args: str, name: str) -> Proc:
        head = (
            [sys.executable, module_or_script]
            if module_or_script.endswith(".py")
            else [sys.executable, "-m", module_or_script]
        )
        return self(head + list(args), name)

    def router(self, port: int) -> Proc:
        p = self.python(str(ROUTER_SCRIPT), str(port), name="router")
        p.wait_output("ready", 20)
        return p

    free_port = staticmethod(_free_port)

    @staticmethod
    def wait_for(
        cond: Callable[[], object], timeout: float, what: str, poke: Callable[[], object] | None = None
    ):
        """Poll ``cond`` every 50 ms (calling ``poke`` each round) until truthy; fail after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while True:
            v = cond()
            if v:
                return v
            assert time.monotonic() < deadline, f"timed out after {timeout} s waiting for {what}"
            if poke is not None:
                poke()
            time.sleep(0.05)

    def close(self) -> None:
        for p in self.procs:
            p.stop(signal.SIGKILL if p.name.endswith("router") else signal.SIGTERM, timeout=3)


@pytest.fixture
def svc_spawn(tmp_path: Path) -> Iterator[Spawner]:
    """Starts processes for one test (output files in tmp_path); stops them afterwards."""
    s = Spawner(tmp_path)
    yield s
    s.close()


@pytest.fixture(scope="module")
def svc_module_spawn(tmp_path_factory) -> Iterator[Spawner]:
    """Like ``svc_spawn`` for processes shared by the tests of a module."""
    s = Spawner(tmp_path_factory.mktemp("svc"))
    yield s
    s.close()
