"""Milliseconds per frame and peak memory of ``Engine.propose`` by frame size and pixel type.

    python benchmarks/frame_sizes.py [--model fast] [--repeats 3] [--max-side N|none]
                                     [--sizes 320x480,1024x1024,...] [--dtypes uint8,float32]

Each (size, dtype) runs in a fresh Python process (so its peak RSS, ``ru_maxrss``, is its own), pinned
to one CPU core with one onnxruntime thread and BLAS/OpenMP pools of one thread: it loads the engine
(RSS "loaded"), builds the frame (a synthetic 320x480 scene tiled to the size; float32 frames are the
same scene at full scale 1.0), runs one warm-up call and then ``--repeats`` timed calls at the model's
default settings, and reports the peak RSS over all of it (frame, engine, onnxruntime's arena and the
window table included), besides the RSS with the engine loaded and with the frame built (MiB).
``--max-side`` overrides the working size (``none``: every frame at its own
size). Prints a Markdown table, one row per (size, dtype); its "x first" column is the time over that
of the first row.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402

import numpy as np  # noqa: E402
from sonar_proposals.runtime import argtypes  # noqa: E402
from sonar_proposals.runtime.engine import Engine  # noqa: E402
from sonar_proposals.runtime.errors import SonarRuntimeError, first_line  # noqa: E402
from sonar_proposals.runtime.synth import synth_frame  # noqa: E402

SIZES = "320x480,1024x1024,2048x2048,4096x4096,8192x2048"  # WIDTHxHEIGHT
DTYPES = ("uint8", "float32")


def sizes(text: str) -> list[tuple[int, int]]:
    """``--sizes``: comma-separated WIDTHxHEIGHT."""
    return [argtypes.frame_size(t) for t in text.split(",")]


def dtypes(text: str) -> list[str]:
    """``--dtypes``: comma-separated pixel types of DTYPES."""
    out = text.split(",")
    bad = [d for d in out if d not in DTYPES]
    if bad:
        raise argparse.ArgumentTypeError(f"unknown {', '.join(bad)} (known: {', '.join(DTYPES)})")
    return out


def max_side(text: str) -> str:
    """``--max-side``: a positive integer or ``none`` (kept as text: the child parses it)."""
    if text != "none":
        argtypes.positive_int(text)
    return text


def rss_mib() -> float:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS:")) / 1024


def make_frame(w: int, h: int, dtype: str) -> np.ndarray:
    scene = synth_frame(0).image  # (480, 320) uint8
    img = np.ascontiguousarray(np.tile(scene, (-(-h // scene.shape[0]), -(-w // scene.shape[1])))[:h, :w])
    if dtype == "uint8":
        return img
    x = img.astype(np.float32)  # no float64 temporary: float32(v) / 255 is the same scene exactly
    x /= np.float32(255)
    return x


def child(args) -> None:
    try:
        core = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {core})
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        pass
    engine = Engine(args.model)
    cfg = engine.default_config()
    if args.max_side is not None:
        cfg = replace(cfg, max_side=None if args.max_side == "none" else int(args.max_side))
    loaded = rss_mib()
    w, h = (int(v) for v in args.child.split("x"))
    frame = make_frame(w, h, args.dtype)
    with_frame = rss_mib()
    n = len(engine.propose(frame, cfg))  # warm-up: onnxruntime's arena, the window table
    t0 = time.perf_counter()
    for _ in range(args.repeats):
        engine.propose(frame, cfg)
    ms = (time.perf_counter() - t0) / args.repeats * 1000
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(
        json.dumps(
            {
                "ms": ms,
                "peak": peak,
                "loaded": loaded,
                "frame": with_frame,
                "factor": engine.factor(h, w, cfg),
                "sees": list(engine.working(frame, cfg)[0].shape),  # (H, W): downscaled or upsampled
                "n": n,
            }
        )
    )


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--model", default=None, help="ONNX file or bundled model name (default: the bundled one)"
    )
    ap.add_argument(
        "--repeats",
        type=argtypes.positive_int,
        default=3,
        help="timed calls per size after one warm-up (default 3)",
    )
    ap.add_argument(
        "--max-side", type=max_side, default=None, help="working size override (an integer, or none)"
    )
    ap.add_argument(
        "--sizes", type=sizes, default=sizes(SIZES), help=f"comma-separated WIDTHxHEIGHT (default {SIZES})"
    )
    ap.add_argument(
        "--dtypes",
        type=dtypes,
        default=DTYPES,
        help="comma-separated pixel types: uint8, float32 (default both)",
    )
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--dtype", default="uint8", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        return child(args)
    print(
        f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}; max_side {args.max_side or 'model default'}"
    )
    print(
        "| frame (W x H) | dtype | factor | network sees | ms / frame | x first | peak RSS MiB | loaded | + frame |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    first = None
    for w, h in args.sizes:
        for dtype in args.dtypes:
            cmd = [
                sys.executable,
                __file__,
                "--child",
                f"{w}x{h}",
                "--dtype",
                dtype,
                "--repeats",
                str(args.repeats),
            ]
            cmd += ["--model", args.model] if args.model else []
            cmd += ["--max-side", args.max_side] if args.max_side else []
            done = subprocess.run(cmd, capture_output=True, text=True)
            if done.returncode != 0:  # the child's own message (a missing model: one line)
                sys.stderr.write(done.stderr)
                raise SystemExit(done.returncode)
            r = json.loads(done.stdout)
            first = first or r["ms"]
            f, (sh, sw) = r["factor"], r["sees"]
            f = f if f >= 1 else f"1/{round(1 / f)}"  # 1/2: pixels repeated (min_side)
            print(
                f"| {w} x {h} | {dtype} | {f} | {sw} x {sh} | {r['ms']:.1f} | {r['ms'] / first:.1f} "
                f"| {r['peak']:.0f} | {r['loaded']:.0f} | {r['frame']:.0f} |",
                flush=True,
            )


if __name__ == "__main__":
    try:
        main()
    except SonarRuntimeError as exc:  # a missing or invalid model: one line
        print(f"error: {first_line(exc)}", file=sys.stderr)
        sys.exit(2)
