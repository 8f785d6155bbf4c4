"""Resident memory of sonar-proposald (VmRSS from /proc/PID/status) at start and after many frames.

    python benchmarks/service_rss.py [--frames 10000] [--rate 100] [--size 192x192] [--every 1000]

Starts the daemon as its own process (peer mode on 127.0.0.1) and publishes ``--frames`` synthetic
frames from this process at ``--rate`` Hz (0: as fast as Zenoh takes them; congestion control BLOCK,
so every frame reaches the daemon). The default 192x192 frames are the smallest the bundled model
handles without padding (~30-50 ms each on one thread), so at 100 Hz the daemon processes a good
share of them and drops the rest (latest frame wins): both paths run thousands of times. Prints VmRSS
at start (after the first Status), every ``--every`` frames, and once the daemon is idle.
"""

from __future__ import annotations

import argparse
import os
import time

from service_latency import Bench
from sonar_proposals.runtime import argtypes
from sonar_proposals.runtime.replay import synth_config
from sonar_proposals.runtime.synth import synth_frame


def rss_mib(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS:")) / 1024


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--frames", type=argtypes.positive_int, default=10000, help="frames to publish (default 10000)"
    )
    ap.add_argument(
        "--rate", type=argtypes.rate, default=100.0, help="publishing rate in Hz (default 100; 0: flood)"
    )
    ap.add_argument(
        "--size",
        type=argtypes.frame_size,
        default=(192, 192),
        metavar="WxH",
        help="synthetic frame WIDTHxHEIGHT (default 192x192)",
    )
    ap.add_argument(
        "--every",
        type=argtypes.positive_int,
        default=1000,
        help="print VmRSS every this many frames (default 1000)",
    )
    args = ap.parse_args(argv)
    w, h = args.size
    cfg = synth_config(w, h)
    images = [synth_frame(s, cfg).image for s in range(16)]
    print(
        f"{args.frames} frames {w}x{h} uint8 at {args.rate:g} Hz; {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}"
    )
    b = Bench()
    try:
        pid = b.daemon.pid
        start = rss_mib(pid)
        print(f"start (model loaded, session open): VmRSS {start:7.1f} MiB")
        t0 = time.monotonic()
        t_next = t0
        for i in range(1, args.frames + 1):
            b.send(images[i % len(images)])
            if args.rate > 0:
                t_next += 1.0 / args.rate
                time.sleep(max(0.0, t_next - time.monotonic()))
            if i % args.every == 0:
                st = b.statuses[-1]
                print(
                    f"{i:6d} frames sent: VmRSS {rss_mib(pid):7.1f} MiB  (processed {st.processed}, "
                    f"dropped {st.dropped}, {time.monotonic() - t0:.0f} s)"
                )
        st = b.idle(60)
        end = rss_mib(pid)
        print(
            f"end, idle: VmRSS {end:7.1f} MiB (+{end - start:.1f} MiB); frames in {st.frames_in}, processed "
            f"{st.processed}, dropped {st.dropped}, rejected {st.rejected}; p50 {st.latency_p50_ms:.1f} ms"
        )
    finally:
        b.close()


if __name__ == "__main__":
    main()
