"""Soak sonar-proposald: small frames at a rate for a while, a few largest legal frames among them; RSS.

    python benchmarks/soak_service.py [--seconds 120] [--rate 10] [--warmup 20] [--large 2] [--large-size 4096x4096]

Starts the daemon as its own process (peer mode, listening on 127.0.0.1 only) and publishes
192x192 uint8 frames on sonar ``soak`` at ``--rate`` Hz for ``--seconds`` s, plus ``--large``
float32 frames of ``--large-size`` (default 4096x4096, the largest legal frame: 64 MiB) on sonar
``big``, evenly spread after the warm-up. Samples the daemon's VmRSS and VmHWM from /proc every
0.5 s. Prints: frames sent / processed / dropped / rejected, VmRSS at the end of the warm-up and at
the end (the growth, on the small frames only, is measured before the first large frame when there
is one), the largest VmHWM (with the large frames), the small frames' latency (publication to the
ProposalSet's arrival) p50 and max, and the longest a small frame waited behind a large one.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import threading
import time

import numpy as np
import zenoh
from service_latency import free_port, wait_for
from sonar_proposals.protocol import FramePublisher, ProposalSubscriber, StatusSubscriber
from sonar_proposals.protocol.session import DEFAULT_CONNECT_RETRY, make_config
from sonar_proposals.runtime import argtypes

SERVICE = "soak"


def vm_mib(pid: int) -> tuple[float, float]:
    """(VmRSS, VmHWM) of ``pid`` in MiB."""
    with open(f"/proc/{pid}/status") as f:
        v = {line.split(":")[0]: int(line.split()[1]) for line in f if line.startswith(("VmRSS", "VmHWM"))}
    return v["VmRSS"] / 1024, v["VmHWM"] / 1024


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--seconds", type=argtypes.positive_float, default=120.0, help="soak duration (default 120)"
    )
    ap.add_argument(
        "--rate", type=argtypes.positive_float, default=10.0, help="small frames per second (default 10)"
    )
    ap.add_argument(
        "--warmup",
        type=argtypes.non_negative_float,
        default=20.0,
        help="seconds before the RSS baseline (default 20)",
    )
    ap.add_argument(
        "--large",
        type=argtypes.non_negative_int,
        default=2,
        help="large frames among the small ones (default 2)",
    )
    ap.add_argument(
        "--large-size",
        type=argtypes.frame_size,
        default=(4096, 4096),
        metavar="WxH",
        help="size of the float32 large frames (default 4096x4096)",
    )
    args = ap.parse_args(argv)
    lw, lh = args.large_size
    rng = np.random.default_rng(0)
    small = [rng.integers(0, 255, (192, 192), dtype=np.uint8) for _ in range(8)]
    large = rng.random((lh, lw), dtype=np.float32)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cmd = [sys.executable, "-m", "sonar_proposals.runtime.service", "-l", endpoint, "--no-multicast-scouting"]
    cmd += ["--service-id", SERVICE, "--status-period", "0.5", "--log-level", "WARNING"]
    daemon = subprocess.Popen(cmd, env=dict(os.environ, PYTHONUNBUFFERED="1"))
    conf = make_config(
        mode="peer", connect=[endpoint], no_multicast_scouting=True, connect_retry=DEFAULT_CONNECT_RETRY
    )
    session = zenoh.open(conf)
    statuses: list = []
    arrivals: dict[tuple[str, int], float] = {}
    subs = [
        StatusSubscriber(session, SERVICE, callback=statuses.append),
        ProposalSubscriber(
            session, callback=lambda p: arrivals.setdefault((p.sonar_id, p.seq), time.monotonic())
        ),
    ]
    block = zenoh.CongestionControl.BLOCK
    pub_small = FramePublisher(session, "soak", congestion_control=block)
    pub_large = FramePublisher(session, "big", congestion_control=block)
    sent: dict[int, float] = {}  # small seq -> monotonic publication time
    large_at: list[float] = []
    samples: list[tuple[float, float, float]] = []  # (t, rss, hwm)
    try:
        wait_for(lambda: statuses and pub_small.matching and pub_large.matching, 60, "the daemon")
        pid = daemon.pid
        print(
            f"{args.seconds:g} s of 192x192 frames at {args.rate:g} Hz, {args.large} float32 {lw}x{lh} frames; "
            f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}"
        )
        t0 = time.monotonic()
        span = max(1.0, args.seconds - args.warmup)
        large_due = [t0 + args.warmup + span * (i + 0.5) / args.large for i in range(args.large)]
        next_small, next_sample, seq = t0, t0, 0
        while (now := time.monotonic()) < t0 + args.seconds and daemon.poll() is None:
            if large_due and now >= large_due[0]:
                large_due.pop(0)
                large_at.append(time.monotonic())
                # from its own thread: encoding and sending 64 MiB must not stall the small frames
                kw = {"seq": len(large_at) - 1}
                threading.Thread(target=pub_large.publish, args=(large,), kwargs=kw, daemon=True).start()
            if now >= next_small:
                sent[seq] = time.monotonic()
                pub_small.publish(small[seq % len(small)], seq=seq)
                seq += 1
                next_small += 1.0 / args.rate
            if now >= next_sample:
                samples.append((time.monotonic() - t0, *vm_mib(pid)))
                next_sample += 0.5
            time.sleep(max(0.0, min(next_small, next_sample) - time.monotonic()))
        time.sleep(2.0)
        st = statuses[-1]
        samples.append((time.monotonic() - t0, *vm_mib(pid)))
    finally:
        for s in subs:
            s.close()
        pub_small.close()
        pub_large.close()
        session.close()
        if daemon.poll() is None:
            daemon.send_signal(15)
        rc = daemon.wait(30)
    first_large = (large_at[0] - t0) if large_at else float("inf")
    base = [r for t, r, _ in samples if t >= args.warmup and t < first_large]
    small_only = [r for t, r, _ in samples if t < first_large]
    lat = {q: (arrivals[("soak", q)] - t) * 1e3 for q, t in sent.items() if ("soak", q) in arrivals}
    waits = []
    for i, t_big in enumerate(
        large_at
    ):  # the longest latency of a small frame sent while it was in the service
        t_done = arrivals.get(("big", i), time.monotonic())
        behind = [lat[q] for q, t in sent.items() if t_big <= t <= t_done and q in lat]
        later = [lat[q] for q, t in sent.items() if t > t_done and q in lat][:1]
        waits.append(max(behind + later, default=float("nan")))
    growth = (small_only[-1] - base[0]) if base else float("nan")
    lat_v = np.array(list(lat.values())) if lat else np.array([np.nan])
    print(
        f"sent {len(sent)} small + {len(large_at)} large; Status: in {st.frames_in}, processed {st.processed}, "
        f"dropped {st.dropped}, rejected {st.rejected}; daemon exit status {rc}, crashes {int(rc != 0)}"
    )
    print(
        f"VmRSS after warm-up {base[0] if base else float('nan'):.1f} MiB, before the first large frame "
        f"{small_only[-1]:.1f} MiB: growth {growth:+.1f} MiB over {min(first_large, args.seconds) - args.warmup:.0f} s"
    )
    print(
        f"largest VmHWM {max(h for _, _, h in samples):.1f} MiB (before the large frames "
        f"{max([h for t, _, h in samples if t < first_large] or [0]):.1f}); VmRSS at the end {samples[-1][1]:.1f} MiB"
    )
    big_ms = [
        f"{(arrivals[('big', i)] - t) * 1e3:.0f}" for i, t in enumerate(large_at) if ("big", i) in arrivals
    ]
    print(
        f"small frames answered {len(lat)}/{len(sent)}: latency p50 {np.nanmedian(lat_v):.0f} ms, max {np.nanmax(lat_v):.0f} ms; "
        f"longest wait behind each large frame {', '.join(f'{w:.0f}' for w in waits) or '-'} ms; large frames "
        f"answered after {', '.join(big_ms) or '-'} ms"
    )
    return 0 if rc == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
