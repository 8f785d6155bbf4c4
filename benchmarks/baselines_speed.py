"""Seconds per frame of each proposal baseline, on one thread.

    python benchmarks/baselines_speed.py [--data DIR | --synthetic] [--frames 3] [--count 100] [--methods template,...]

Times ``propose`` on the first ``--frames`` validation frames of the watertank data (the template
baseline is fitted on ``--count`` boxes drawn from the first ``--train-frames`` training frames), or on
synthetic frames (runtime/synth.py) with ``--synthetic`` or where no data folder is found. OpenCV
runs on one thread (the baselines call ``cv2.setNumThreads(1)``); numpy work in them is
single-threaded element-wise code. Prints one row per baseline: mean and least seconds per frame,
mean boxes per frame, and its setup time (the template baseline's fitting).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
from bench_data import add_data_flags, data_root, samples, synthetic
from sonar_proposals.runtime import argtypes
from sonar_proposals.trainer.data import Sample
from sonar_proposals.trainer.eval.baselines import BASELINES, make_baseline


def frames(args) -> tuple[str, list[Sample], list[Sample]]:
    """(where the frames come from, the template baseline's training frames, the timed frames)."""
    root = data_root(args)
    if root is None:
        return "synthetic", synthetic(50, start=args.frames), synthetic(args.frames)
    return f"{root} (val)", samples(root, "train", args.train_frames), samples(root, "val", args.frames)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_data_flags(ap)
    ap.add_argument(
        "--frames", type=argtypes.positive_int, default=3, help="frames to time each baseline on (default 3)"
    )
    ap.add_argument(
        "--train-frames",
        type=argtypes.positive_int,
        default=300,
        help="training frames to draw templates from (default 300)",
    )
    ap.add_argument(
        "--count",
        type=argtypes.positive_int,
        default=100,
        help="templates for the template baseline (default 100)",
    )
    ap.add_argument(
        "--methods",
        default=",".join(BASELINES),
        help=f"comma-separated baseline names (default {','.join(BASELINES)})",
    )
    args = ap.parse_args(argv)
    methods = args.methods.split(",")
    unknown = [m for m in methods if m not in BASELINES]
    if unknown:
        print(
            f"error: --methods: unknown {', '.join(unknown)} (known: {', '.join(BASELINES)})", file=sys.stderr
        )
        raise SystemExit(2)
    source, train, val = frames(args)
    print(f"frames: {len(val)} from {source}, {val[0].image.shape[1]}x{val[0].image.shape[0]} px")
    print(f"{'baseline':<12} {'s/frame':>8} {'min s':>7} {'boxes':>7}  setup")
    for name in methods:
        t0 = time.perf_counter()
        kw = {"count": args.count} if name == "template" else {}
        method = make_baseline(name, train, **kw)
        setup = time.perf_counter() - t0
        method.propose(val[0].image)  # warm-up (allocations, OpenCV's lazy init)
        times, counts = [], []
        for s in val:
            t = time.perf_counter()
            boxes, _ = method.propose(s.image)
            times.append(time.perf_counter() - t)
            counts.append(len(boxes))
        print(
            f"{name:<12} {np.mean(times):8.3f} {np.min(times):7.3f} {np.mean(counts):7.0f}  {setup:.2f} s",
            flush=True,
        )


if __name__ == "__main__":
    main()
