"""Fuzz sonar-proposald over Zenoh: mutated frames, class by class, then the counts from its Status.

    python benchmarks/fuzz_service.py [--count 300] [--seconds 240] [--seed 0] [--classes truncated,...]

Starts the daemon as its own process (peer mode, listening on 127.0.0.1 only) and sends it, from
this process's session, ``--count`` frames of each mutation class (congestion control BLOCK, so
every one reaches it), each class on its own sonar id. After each class it waits for the daemon to
go idle and reads the class's share of the Status counters. Bounded by ``--count`` and by
``--seconds`` (classes not started by then are skipped). Prints, per class: sent, frames_in,
answered (processed), dropped, rejected, and the last error; then crashes (the daemon's exit
before the end, or an exit status other than 0 after SIGTERM). Malformed classes must be all
rejected; "oversize" (80 MiB, above the Zenoh receive limit) must never reach the service; a class
that does otherwise is printed as FAILED and makes the exit status 1.
"""

from __future__ import annotations

import argparse
import os
import struct
import subprocess
import sys
import time
from collections.abc import Callable

import numpy as np
import zenoh
from service_latency import free_port, wait_for
from sonar_proposals.protocol import FanGeometry, Frame, StatusSubscriber, encode_frame, frame_key
from sonar_proposals.protocol.session import DEFAULT_CONNECT_RETRY, make_config
from sonar_proposals.runtime import argtypes

SERVICE = "fuzz"
W, H = 192, 192
Mutation = Callable[[np.random.Generator, str, int], tuple[str, bytes]]


def _valid(rng: np.random.Generator, sonar: str, seq: int, float_pixels: bool = False) -> bytes:
    image = rng.integers(0, 255, (H, W)).astype(np.float32 if float_pixels else np.uint8)
    return encode_frame(Frame(seq, time.time_ns(), sonar, image, FanGeometry(96.0, 200.0, 0.05)))


def truncated(rng, sonar, seq):
    good = _valid(rng, sonar, seq)
    return frame_key(sonar), good[: int(rng.integers(0, len(good)))]


def extended(rng, sonar, seq):
    return frame_key(sonar), _valid(rng, sonar, seq) + rng.bytes(int(rng.integers(1, 64)))


def header_bitflip(rng, sonar, seq):  # 1-4 bits flipped in the header and fixed fields (bytes 0..35)
    b = bytearray(_valid(rng, sonar, seq))
    for _ in range(int(rng.integers(1, 5))):
        i = int(rng.integers(0, 36))
        b[i] ^= 1 << int(rng.integers(0, 8))
    return frame_key(sonar), bytes(b)


def bad_header(rng, sonar, seq):  # magic, version, type or flags replaced by random bytes
    b = bytearray(_valid(rng, sonar, seq))
    field = [(0, 4), (4, 1), (5, 1), (6, 2)][int(rng.integers(0, 4))]
    old = bytes(b[field[0] : field[0] + field[1]])
    new = old
    while new == old:
        new = rng.bytes(field[1])
    b[field[0] : field[0] + field[1]] = new
    return frame_key(sonar), bytes(b)


def huge_claim(rng, sonar, seq):  # width/height claim up to 2^32-1 with the same small body
    b = bytearray(_valid(rng, sonar, seq))
    w, h = (int(v) for v in rng.integers(1, 2**32, 2))
    b[24:32] = struct.pack("<II", w, h)
    return frame_key(sonar), bytes(b)


def nan_pixels(rng, sonar, seq):
    image = rng.random((H, W), np.float32)
    image.flat[rng.integers(0, image.size, int(rng.integers(1, 10)))] = [np.nan, np.inf, -np.inf][seq % 3]
    return frame_key(sonar), encode_frame(Frame(seq, time.time_ns(), sonar, image))


def bad_geometry(rng, sonar, seq):  # ranges beyond float32, NaN / inf fields, metres_per_pixel <= 0
    b = bytearray(_valid(rng, sonar, seq))
    kind = seq % 4
    if kind == 0:
        b[52:60] = struct.pack("<d", float(10.0 ** rng.uniform(37, 300)))  # metres_per_pixel 1e37..1e300
    elif kind in (1, 2):
        at = 36 + 8 * int(rng.integers(0, 4))  # apex_x, apex_y, metres_per_pixel or orientation_deg
        b[at : at + 8] = struct.pack("<d", np.nan if kind == 1 else -np.inf)
    else:
        b[52:60] = struct.pack("<d", -float(rng.random()))  # -1 < metres_per_pixel <= 0
    return frame_key(sonar), bytes(b)


def bad_id(rng, sonar, seq):  # payload id differs from the key's, or is not a valid id at all
    if seq % 2:
        return frame_key(sonar), _valid(rng, sonar + "x", seq)
    b = bytearray(_valid(rng, sonar, seq))
    b[68] = ord("/*?#$ "[seq % 6])  # the id's first byte: a forbidden character
    return frame_key(sonar), bytes(b)


def garbage(rng, sonar, seq):
    return frame_key(sonar), rng.bytes(int(rng.integers(0, 4096)))


def valid_float(rng, sonar, seq):
    return frame_key(sonar), _valid(rng, sonar, seq, float_pixels=True)


def oversize(rng, sonar, seq):  # 80 MiB: above the service's Zenoh receive limit
    return frame_key(sonar), bytes(80 * 1024 * 1024)


# class -> (mutation, how many of --count, what every frame of it must become)
CLASSES: dict[str, tuple[Mutation, float, str]] = {
    "truncated": (truncated, 1.0, "rejected"),
    "extended": (extended, 1.0, "rejected"),
    "header_bitflip": (header_bitflip, 1.0, "any"),  # a flip in seq/stamp/pixel_type can stay valid
    "bad_header": (bad_header, 1.0, "rejected"),
    "huge_claim": (huge_claim, 1.0, "rejected"),
    "nan_pixels": (nan_pixels, 1.0, "rejected"),
    "bad_geometry": (bad_geometry, 1.0, "rejected"),
    "bad_id": (bad_id, 1.0, "rejected"),
    "garbage": (garbage, 1.0, "rejected"),
    "valid_float": (valid_float, 0.1, "answered or dropped"),
    "oversize": (oversize, 0.01, "never received"),
}


def class_names(text: str) -> list[str]:
    """``--classes``: comma-separated names of CLASSES."""
    out = text.split(",")
    bad = [c for c in out if c not in CLASSES]
    if bad:
        raise argparse.ArgumentTypeError(f"unknown {', '.join(bad)} (known: {', '.join(CLASSES)})")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--count", type=argtypes.positive_int, default=300, help="frames per mutation class (default 300)"
    )
    ap.add_argument("--seconds", type=argtypes.positive_float, default=240.0, help="time bound (default 240)")
    ap.add_argument("--seed", type=int, default=0, help="random seed of the mutations (default 0)")
    ap.add_argument(
        "--classes",
        type=class_names,
        default=list(CLASSES),
        help=f"comma-separated (default all: {', '.join(CLASSES)})",
    )
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cmd = [sys.executable, "-m", "sonar_proposals.runtime.service", "-l", endpoint, "--no-multicast-scouting"]
    cmd += ["--service-id", SERVICE, "--status-period", "0.25", "--log-level", "ERROR"]
    daemon = subprocess.Popen(cmd, env=dict(os.environ, PYTHONUNBUFFERED="1"))
    conf = make_config(
        mode="peer", connect=[endpoint], no_multicast_scouting=True, connect_retry=DEFAULT_CONNECT_RETRY
    )
    session = zenoh.open(conf)
    statuses: list = []
    sub = StatusSubscriber(session, SERVICE, callback=statuses.append)
    t_end = time.monotonic() + args.seconds
    crashes, sent_total, failures = 0, 0, []
    try:
        wait_for(lambda: statuses, 60, "the daemon's first Status")
        time.sleep(0.5)
        print(
            f"{'class':<15} {'sent':>6} {'in':>6} {'answered':>8} {'dropped':>7} {'rejected':>8}  last error"
        )

        def idle():
            s = statuses[-3:]
            return (
                len(s) == 3
                and s[0].frames_in == s[2].frames_in == s[2].processed + s[2].dropped + s[2].rejected
                and s[2]
            )

        for name in args.classes:
            mutate, share, expect = CLASSES[name]
            if time.monotonic() > t_end or daemon.poll() is not None:
                print(f"{name:<15} skipped (time bound or daemon gone)")
                continue
            before = wait_for(idle, 60, "idle")
            n = max(1, int(args.count * share))
            for seq in range(n):
                key, payload = mutate(rng, f"fz-{name}", seq)
                session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
            time.sleep(0.3)
            after = wait_for(idle, 120, "idle after the class")
            sent_total += n
            d = {
                f: getattr(after, f) - getattr(before, f)
                for f in ("frames_in", "processed", "dropped", "rejected")
            }
            err = after.last_error[:70] if d["rejected"] else ""
            print(
                f"{name:<15} {n:>6} {d['frames_in']:>6} {d['processed']:>8} {d['dropped']:>7} {d['rejected']:>8}  {err}"
            )
            ok = {
                "rejected": d["rejected"] == n == d["frames_in"],
                "any": d["frames_in"] == n,
                "answered or dropped": d["processed"] + d["dropped"] == n and d["rejected"] == 0,
                "never received": d["frames_in"] == 0,
            }[expect]
            if not ok:
                failures.append(f"{name}: expected {expect}, got {d}")
        if daemon.poll() is not None:
            crashes += 1
    finally:
        sub.close()
        session.close()
        if daemon.poll() is None:
            daemon.send_signal(15)
        rc = daemon.wait(20)
    crashes += rc != 0
    print(f"sent {sent_total} frames; daemon exit status {rc}; crashes {crashes}")
    for f in failures:
        print(f"FAILED {f}")
    return 1 if crashes or failures else 0


if __name__ == "__main__":
    sys.exit(main())
