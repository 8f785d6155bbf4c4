"""sonar-view's figures: arrival-to-drawn latency in a real browser, 4 sonars while recording, the service's rate.

    python benchmarks/view_latency.py [--part latency|sonars|service|all] [--seconds 20]
                                      [--soak-seconds 600] [--cpu 0]

Every process is real and on 127.0.0.1; this script's Zenoh peer is the one the others connect to.

- ``latency``: this script publishes 320x480 synthetic frames and a 100-proposal ProposalSet for each
  at 15 Hz straight to ``sonar-view`` (pinned to one core, ``--cpu``); headless Chromium shows the
  page; the page's own figures (``window.sonarView.latencies``: from the set's arrival at the viewer
  to the page having drawn it, both on this machine's clock) give p50 / p99.
- ``sonars``: 4 sonars at 15 Hz each into ``sonar-view --record`` (rotating at 256 MB; closed files
  are deleted as they appear, so disk use stays bounded) with the page open, for ``--soak-seconds``:
  the viewer's VmRSS and CPU share every 10 % of the run, and how many frames it received.
- ``service``: ``sonar-proposald --threads 1`` fed frames faster than it can process them; its
  processed frames per second (from its Status) for ``--seconds`` each: without a viewer, with
  ``sonar-view`` subscribed, with it recording and its page open in Chromium, and without again. The
  service is pinned to the CPU after ``--cpu``, sonar-view and Chromium to ``--cpu`` (other
  processes of the machine still run on both).

Prints figures only; nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
from sonar_proposals.protocol import FanGeometry, ProposalSet
from sonar_proposals.runtime.synth import synth_frame
from sonar_proposals.view.headless import Browser, find_chromium

RATE = 15.0
PROPOSALS = 100


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rss_mib(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS:")) / 1024


def cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def tree_cpu_s(pid: int) -> float:
    """CPU seconds of ``pid`` and its descendants (Chromium is a dozen processes)."""
    parents: dict[int, int] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                parents[int(d.name)] = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                pass
    todo, total = [pid], 0.0
    while todo:
        p = todo.pop()
        try:
            total += cpu_s(p)
        except OSError:
            pass
        todo += [c for c, pp in parents.items() if pp == p]
    return total


class Hub:
    """This script's Zenoh peer, listening; publishes frames and ProposalSets."""

    def __init__(self) -> None:
        import zenoh
        from sonar_proposals.protocol.client import ProposalPublisher
        from sonar_proposals.protocol.session import make_config

        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.session = zenoh.open(
            make_config(mode="peer", listen=[self.endpoint], no_multicast_scouting=True)
        )
        self.proposals = ProposalPublisher(self.session)
        self.pubs: dict[str, object] = {}
        first = synth_frame(0)
        self.geometry = FanGeometry(first.apex_x, first.apex_y, first.metres_per_pixel)
        self.images = [first.image] + [synth_frame(s).image for s in range(1, 8)]
        rng = np.random.default_rng(0)
        xy = rng.uniform(0, 280, (PROPOSALS, 2)).astype(np.float32)
        self.boxes = np.concatenate([xy, xy + rng.uniform(8, 40, (PROPOSALS, 2)).astype(np.float32)], 1)
        self.scores = np.sort(rng.uniform(0, 1, PROPOSALS).astype(np.float32))[::-1].copy()

    def frames(self, sonar: str):
        from sonar_proposals.protocol.client import FramePublisher

        if sonar not in self.pubs:
            self.pubs[sonar] = FramePublisher(self.session, sonar)
        return self.pubs[sonar]

    def send(self, sonar: str, seq: int, with_set: bool = True) -> None:
        self.frames(sonar).publish(self.images[seq % 8], seq=seq, geometry=self.geometry)
        if with_set:
            ps = ProposalSet(seq, time.time_ns(), sonar, "bench", 0, self.boxes, self.scores)
            self.proposals.publish(ps)

    def run(self, sonars: list[str], rate: float, seconds: float, with_set: bool = True) -> int:
        """Publish to every sonar at ``rate`` Hz for ``seconds``; returns the frames sent per sonar."""
        t0 = time.monotonic()
        n = 0
        while time.monotonic() - t0 < seconds:
            for s in sonars:
                self.send(s, n, with_set)
            n += 1
            time.sleep(max(0.0, t0 + n / rate - time.monotonic()))
        return n

    def close(self) -> None:
        self.session.close()


def start(args: list[str], out: Path, cpu: int | None = None) -> subprocess.Popen:
    """A process (``cpu``: pinned to that CPU, it and what it starts)."""
    pin = None if cpu is None else (lambda: os.sched_setaffinity(0, {cpu}))
    return subprocess.Popen(args, stdout=open(out, "wb"), stderr=subprocess.STDOUT, preexec_fn=pin)


def start_view(hub: Hub, tmp: Path, cpu: int | None, *extra: str) -> tuple[subprocess.Popen, str]:
    argv = [sys.executable, "-m", "sonar_proposals.view.cli", "-e", hub.endpoint, "--no-multicast-scouting"]
    log = tmp / "view.out"
    p = start(argv + ["--http", "0", *extra], log, cpu)
    deadline = time.monotonic() + 30
    while "page at " not in log.read_text():
        if p.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"sonar-view did not start: {log.read_text()[-2000:]}")
        time.sleep(0.05)
    url = log.read_text().split("page at ", 1)[1].split()[0]
    hub.frames("s0").wait_for_subscriber(10)
    time.sleep(0.5)
    return p, url


def stats(url: str) -> dict:
    with urllib.request.urlopen(url + "stats", timeout=10) as r:
        return json.load(r)


def stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(15)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)


def open_page(url: str, cpu: int | None = None) -> Browser | None:
    exe = find_chromium()
    if exe is None:
        print("  (no chromium: the page is not open)")
        return None
    b = Browser(exe, cpu=cpu)
    b.navigate(url)
    b.wait_for("window.sonarView && sonarView.connected", 30)
    return b


def part_latency(hub: Hub, tmp: Path, seconds: float, cpu: int | None) -> None:
    view, url = start_view(hub, tmp, cpu)
    browser = open_page(url)
    try:
        if browser is None:
            return
        hub.run(["s0"], 1.0, 2.0)  # warm-up, not counted
        browser.evaluate("sonarView.latencies.length = 0; sonarView.transit.length = 0")
        sent = hub.run(["s0"], RATE, seconds)
        time.sleep(0.5)
        lat = np.array(browser.evaluate("sonarView.latencies"), np.float64)
        transit = np.array(browser.evaluate("sonarView.transit"), np.float64)
        st = stats(url)
        p50, p99 = np.percentile(lat, [50, 99]) if len(lat) else (float("nan"),) * 2
        print(
            f"latency: {sent} sets at {RATE:g} Hz over {seconds:g} s, {len(lat)} drawn, "
            f"{st['skipped']} skipped for the page; arrival to drawn p50 {p50:.1f} ms, p99 {p99:.1f} ms, "
            f"max {lat.max() if len(lat) else float('nan'):.1f} ms (sonar-view on CPU {cpu}); of which "
            f"arrival to the page's message received p50 {np.percentile(transit, 50) if len(transit) else 0:.1f} ms"
        )
    finally:
        if browser is not None:
            browser.close()
        stop(view)


def part_sonars(hub: Hub, tmp: Path, seconds: float, cpu: int | None) -> None:
    rec = tmp / "soak.mcap"
    view, url = start_view(hub, tmp, cpu, "--record", str(rec), "--record-max-mb", "256")
    browser = open_page(url)
    sonars = [f"s{i}" for i in range(4)]
    done = threading.Event()
    sent = [0]

    def feed() -> None:
        sent[0] = hub.run(sonars, RATE, seconds)
        done.set()

    threading.Thread(target=feed, daemon=True).start()
    try:
        t0, c0 = time.monotonic(), cpu_s(view.pid)
        step = max(1.0, seconds / 10)
        print(f"sonars: 4 x {RATE:g} Hz, 320x480 + {PROPOSALS} proposals each, recording, {seconds:g} s")
        while not done.wait(step):
            for f in tmp.glob("soak-*.mcap"):  # closed files: deleted, disk use bounded
                if str(f) != stats(url).get("files", [""])[-1]:
                    f.unlink()
            t, c = time.monotonic(), cpu_s(view.pid)
            st = stats(url)
            print(
                f"  {t - t0:6.0f} s: VmRSS {rss_mib(view.pid):7.1f} MiB, CPU {100 * (c - c0) / (t - t0):5.1f} % "
                f"of a core, {st['frames']} frames / {st['proposals']} sets received, waiting {st['waiting']}, "
                f"{len(st['files'])} files"
            )
        time.sleep(1.0)
        st = stats(url)
        print(
            f"  sent {4 * sent[0]} frames and sets; viewer received {st['frames']} frames, {st['proposals']} sets "
            f"({st['paired']} paired); page drawn {st['sent']}"
        )
    finally:
        if browser is not None:
            browser.close()
        stop(view)


def service_rate(hub: Hub, statuses: list, seconds: float, pids: dict[str, int]) -> str:
    """The service's processed frames per second while frames are offered at 60 Hz, and the CPU share
    (% of a core) of each process in ``pids`` (with its children) meanwhile."""
    first, c0 = statuses[-1], {k: tree_cpu_s(p) for k, p in pids.items()}
    t0 = time.monotonic()
    hub.run(["s0"], 60.0, seconds, with_set=False)
    dt = time.monotonic() - t0
    rate = (statuses[-1].processed - first.processed) / dt
    arrived = (statuses[-1].frames_in - first.frames_in) / dt
    used = {k: tree_cpu_s(p) - c0[k] for k, p in pids.items()}
    cpu = ", ".join(f"{k} {100 * u / dt:.0f} %" for k, u in used.items())
    per_frame = 1000 * used["service"] / max(1, statuses[-1].processed - first.processed)
    return (
        f"{rate:5.1f} of {arrived:4.1f} received, service CPU {per_frame:5.1f} ms a processed frame ({cpu})"
    )


def part_service(hub: Hub, tmp: Path, seconds: float, cpu: int | None) -> None:
    from sonar_proposals.protocol.client import StatusSubscriber

    statuses: list = []
    sub = StatusSubscriber(hub.session, callback=statuses.append)
    argv = [sys.executable, "-m", "sonar_proposals.runtime.service", "-e", hub.endpoint]
    svc_cpu = None if cpu is None else (cpu + 1) % (os.cpu_count() or 1)
    svc_args = ["--no-multicast-scouting", "--threads", "1", "--status-period", "0.5"]
    svc = start(argv + svc_args, tmp / "svc.out", svc_cpu)
    try:
        deadline = time.monotonic() + 60
        while not statuses:
            if svc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError((tmp / "svc.out").read_text()[-2000:])
            time.sleep(0.1)
        hub.run(["s0"], 60.0, 3.0, with_set=False)  # warm-up
        pids = {"service": svc.pid}
        rates = [service_rate(hub, statuses, seconds, pids)]
        view, url = start_view(hub, tmp, cpu)
        try:
            rates.append(service_rate(hub, statuses, seconds, dict(pids, viewer=view.pid)))
        finally:
            stop(view)
        view, url = start_view(hub, tmp, cpu, "--record", str(tmp / "svc.mcap"))
        browser = open_page(url, cpu)
        try:
            with_page = dict(pids, viewer=view.pid)
            if browser is not None:
                with_page["chromium"] = browser.pid
            rates.append(service_rate(hub, statuses, seconds, with_page))
        finally:
            if browser is not None:
                browser.close()
            stop(view)
        rates.append(service_rate(hub, statuses, seconds, pids))
        print(
            f"service: frames offered at 60 Hz; processed per second (CPU, % of a core); service on CPU {svc_cpu}, "
        )
        print(f"  sonar-view and Chromium on CPU {cpu}")
        for name, r in zip(
            (
                "without a viewer",
                "sonar-view subscribed, no page",
                "sonar-view recording, page open",
                "without again",
            ),
            rates,
        ):
            print(f"  {name:34s} {r}")
    finally:
        sub.close()
        stop(svc)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", choices=["latency", "sonars", "service", "all"], default="all")
    ap.add_argument("--seconds", type=float, default=20.0, help="latency run and each service phase (20)")
    ap.add_argument("--soak-seconds", type=float, default=600.0, help="4-sonar run (default 600)")
    ap.add_argument("--cpu", type=int, default=0, help="the CPU sonar-view is pinned to (-1: not pinned)")
    args = ap.parse_args(argv)
    cpu = None if args.cpu < 0 else args.cpu
    print(f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}")
    tmp = Path(tempfile.mkdtemp(prefix="view-bench-"))
    hub = Hub()
    try:
        if args.part in ("latency", "all"):
            part_latency(hub, tmp, args.seconds, cpu)
        if args.part in ("sonars", "all"):
            part_sonars(hub, tmp, args.soak_seconds, cpu)
        if args.part in ("service", "all"):
            part_service(hub, tmp, args.seconds, cpu)
    finally:
        hub.close()
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
