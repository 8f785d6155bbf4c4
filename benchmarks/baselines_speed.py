"""Seconds per frame of each proposal baseline, on one thread.

    python benchmarks/baselines_speed.py [--data DIR] [--frames 3] [--count 100] [--methods template,...]

Times ``propose`` on the first ``--frames`` validation frames of the watertank data (the template
baseline is fitted on ``--count`` boxes drawn from the first ``--train-frames`` training frames), or on
synthetic frames (runtime/synth.py) when no data folder is found. OpenCV runs on one thread (the baselines
call ``cv2.setNumThreads(1)``); numpy work in them is single-threaded element-wise code.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from sonar_proposals.runtime.listfile import read_stems
from sonar_proposals.runtime.synth import synth_frame
from sonar_proposals.trainer.data import Sample, load_sample, resolve_root
from sonar_proposals.trainer.errors import DataError
from sonar_proposals.trainer.eval.baselines import BASELINES, make_baseline


def frames(args) -> tuple[str, list[Sample], list[Sample]]:
    try:
        root = resolve_root(args.data)
    except DataError as exc:
        print(f"no real data ({exc}); using synthetic frames")
        synth = []
        for s in range(args.frames + 50):
            f = synth_frame(s)
            synth.append(Sample(f"synth{s}", f.image, f.boxes, ("obj",) * len(f.boxes)))
        return "synthetic", synth[args.frames :], synth[: args.frames]
    train = [load_sample(root, n) for n in read_stems(root / "splits" / "train.txt")[: args.train_frames]]
    val = [load_sample(root, n) for n in read_stems(root / "splits" / "val.txt")[: args.frames]]
    return f"{root} (val)", train, val


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=None, help="watertank folder (default: $SONAR_DATA or ../shared/data)")
    ap.add_argument("--frames", type=int, default=3, help="frames to time each baseline on")
    ap.add_argument("--train-frames", type=int, default=300, help="training frames to draw templates from")
    ap.add_argument("--count", type=int, default=100, help="templates for the template baseline")
    ap.add_argument("--methods", default=",".join(BASELINES), help="comma-separated baseline names")
    args = ap.parse_args(argv)
    source, train, val = frames(args)
    print(f"frames: {len(val)} from {source}, {val[0].image.shape[1]}x{val[0].image.shape[0]} px")
    print(f"{'baseline':<12} {'s/frame':>8} {'min s':>7} {'boxes':>7}  setup")
    for name in args.methods.split(","):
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
