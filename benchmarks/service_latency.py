"""End-to-end latency and throughput of sonar-proposald over Zenoh on 127.0.0.1.

    python benchmarks/service_latency.py [--frames 150] [--rate 15] [--size 320x480] [--threads 1]
                                         [--flood-seconds 10] [--flood-rate 50] [--via-router]

Starts the daemon as its own process (peer mode, listening on a free port; with ``--via-router``
a router process sits between it and this script, both in client mode). This process publishes
synthetic frames and subscribes to the ProposalSets, so one clock measures
``latency = receipt of the ProposalSet - Frame.stamp_ns`` (stamp taken just before the put).

1. ``--frames`` frames at ``--rate`` Hz: end-to-end latency p50/p90/p99/max, frames dropped.
2. A flood (``--flood-rate`` Hz, far above what the daemon's workers handle, congestion control BLOCK;
   not back to back, which would take the CPU from the engine) for ``--flood-seconds``: the
   processed frames per second of its ``--threads`` workers = the highest sustainable rate; then
   ``--frames`` frames at 90 % of that rate, to check that nothing is dropped there.
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import zenoh
from sonar_proposals.protocol import FramePublisher, ProposalSubscriber, StatusSubscriber
from sonar_proposals.protocol.session import DEFAULT_CONNECT_RETRY, make_config
from sonar_proposals.runtime import argtypes
from sonar_proposals.runtime.replay import synth_config
from sonar_proposals.runtime.synth import synth_frame

SERVICE = "bench"
ROUTER = Path(__file__).resolve().parents[1] / "tests" / "runtime" / "svc_zenoh_router.py"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(cond, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while not (v := cond()):
        if time.monotonic() > deadline:
            raise SystemExit(f"timed out waiting for {what}")
        time.sleep(0.02)
    return v


class Bench:
    """The daemon process (and optional router) plus this process's session, publisher and subscribers."""

    def __init__(self, threads: int = 1, via_router: bool = False, extra: tuple[str, ...] = ()):
        port = free_port()
        endpoint = f"tcp/127.0.0.1:{port}"
        self.procs: list[subprocess.Popen] = []
        if via_router:
            self.procs.append(
                subprocess.Popen([sys.executable, str(ROUTER), str(port)], stdout=subprocess.DEVNULL)
            )
            time.sleep(1.0)
            zargs, mine = ["-m", "client", "-e", endpoint], dict(mode="client", connect=[endpoint])
        else:
            zargs, mine = ["-l", endpoint], dict(mode="peer", connect=[endpoint])
        cmd = [sys.executable, "-m", "sonar_proposals.runtime.service", *zargs, "--no-multicast-scouting"]
        cmd += [
            "--service-id",
            SERVICE,
            "--status-period",
            "0.25",
            "--threads",
            str(threads),
            "--log-level",
            "WARNING",
        ]
        self.daemon = subprocess.Popen(cmd + list(extra), env=dict(os.environ, PYTHONUNBUFFERED="1"))
        self.procs.append(self.daemon)
        conf = make_config(no_multicast_scouting=True, connect_retry=DEFAULT_CONNECT_RETRY, **mine)
        self.session = zenoh.open(conf)
        self.statuses: list = []
        self.latencies: dict[int, float] = {}  # seq -> ms
        self._subs = [
            StatusSubscriber(self.session, SERVICE, callback=self.statuses.append),
            ProposalSubscriber(self.session, "bench", callback=self._on_proposals),
        ]
        self.pub = FramePublisher(self.session, "bench", congestion_control=zenoh.CongestionControl.BLOCK)
        wait_for(lambda: self.statuses and self.pub.matching, 60, "the daemon")
        self.seq = 0

    def _on_proposals(self, p) -> None:
        self.latencies[p.seq] = (time.time_ns() - p.stamp_ns) / 1e6

    def send(self, image: np.ndarray) -> int:
        seq, self.seq = self.seq, self.seq + 1
        self.pub.publish(image, seq=seq)
        return seq

    def idle(self, timeout: float = 30.0):
        def done():
            s = self.statuses[-2:]
            return len(s) == 2 and s[0].processed == s[1].processed and s[1].frames_in == self.seq and s[1]

        return wait_for(done, timeout, "the daemon to go idle")

    def at_rate(self, images: list[np.ndarray], n: int, rate: float) -> tuple[list[int], object, object]:
        before = self.idle()
        seqs, period, t_next = [], 1.0 / rate, time.monotonic()
        for i in range(n):
            time.sleep(max(0.0, t_next - time.monotonic()))
            t_next += period
            seqs.append(self.send(images[i % len(images)]))
        return seqs, before, self.idle()

    def close(self) -> None:
        for s in self._subs:
            s.close()
        self.pub.close()
        self.session.close()
        for p in reversed(self.procs):
            p.terminate()
            p.wait(10)


def pct(values, qs=(50, 90, 99)) -> str:
    v = np.asarray(values, np.float64)
    if v.size == 0:
        return "no data"
    return "  ".join(f"p{q} {np.percentile(v, q):7.1f} ms" for q in qs) + f"  max {v.max():7.1f} ms"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--frames",
        type=argtypes.positive_int,
        default=150,
        help="frames per paced run (default 150: 10 s at 15 Hz)",
    )
    ap.add_argument(
        "--rate", type=argtypes.positive_float, default=15.0, help="paced rate in Hz (default 15)"
    )
    ap.add_argument(
        "--size",
        type=argtypes.frame_size,
        default=(320, 480),
        metavar="WxH",
        help="synthetic frame WIDTHxHEIGHT (default 320x480)",
    )
    ap.add_argument("--threads", type=argtypes.positive_int, default=1, help="daemon --threads (default 1)")
    ap.add_argument(
        "--flood-seconds", type=argtypes.non_negative_float, default=10.0, help="flood duration (0: skip)"
    )
    ap.add_argument(
        "--flood-rate",
        type=argtypes.positive_float,
        default=50.0,
        help="flood publishing rate in Hz (default 50)",
    )
    ap.add_argument("--via-router", action="store_true", help="route through a Zenoh router process")
    args = ap.parse_args(argv)
    w, h = args.size
    cfg = synth_config(w, h)
    images = [synth_frame(s, cfg).image for s in range(16)]
    print(
        f"frames {w}x{h} uint8, daemon --threads {args.threads}, {'via a router' if args.via_router else 'peer to peer'}"
    )
    print(f"host: {os.cpu_count()} CPUs, load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    b = Bench(args.threads, args.via_router)
    try:
        b.send(images[0])  # warm-up
        seqs, s0, s1 = b.at_rate(images, args.frames, args.rate)
        lat = [b.latencies[s] for s in seqs if s in b.latencies]
        print(
            f"\n{args.frames} frames at {args.rate:g} Hz: answered {len(lat)}, dropped {s1.dropped - s0.dropped}"
        )
        print(f"  end-to-end latency  {pct(lat)}")
        print(
            f"  service latency (Status, receipt -> publication)  p50 {s1.latency_p50_ms:.1f}  p99 {s1.latency_p99_ms:.1f} ms"
        )
        if args.flood_seconds > 0:
            before = b.idle()
            t0 = time.monotonic()
            t_next = t0
            while time.monotonic() - t0 < args.flood_seconds:
                b.send(images[b.seq % len(images)])
                t_next += 1.0 / args.flood_rate
                time.sleep(max(0.0, t_next - time.monotonic()))
            after = b.idle()
            done = after.processed - before.processed
            sent = after.frames_in - before.frames_in
            fps = done / args.flood_seconds
            print(
                f"\nflood {args.flood_seconds:g} s: {sent} frames in, {done} processed, {after.dropped - before.dropped} dropped"
            )
            print(f"  throughput ({args.threads} worker(s), one engine each): {fps:.2f} frames/s")
            safe = 0.9 * fps
            seqs, s0, s1 = b.at_rate(images, min(args.frames, max(20, int(safe * 8))), safe)
            lat = [b.latencies[s] for s in seqs if s in b.latencies]
            print(f"\n{len(seqs)} frames at {safe:.2f} Hz (90 % of it): dropped {s1.dropped - s0.dropped}")
            print(f"  end-to-end latency  {pct(lat)}")
    finally:
        b.close()


if __name__ == "__main__":
    main()
