"""Where the benchmarks' frames come from (shared by speed.py, baselines_speed.py, parallel_frames.py).

``--data DIR`` names the watertank folder (one line and exit status 2 where it is not one); without it
``$SONAR_DATA``, else ../shared/data/watertank, else synthetic frames (runtime/synth.py), said in one
line; ``--synthetic`` takes synthetic frames even where the data is present.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sonar_proposals.runtime.synth import synth_frame
from sonar_proposals.trainer.data import Sample, default_root, load_sample, read_split, resolve_root
from sonar_proposals.trainer.errors import DataError


def add_data_flags(ap: argparse.ArgumentParser) -> None:
    ap.add_argument(
        "--data",
        default=None,
        help="watertank folder (default: $SONAR_DATA, else ../shared/data/watertank, else synthetic frames)",
    )
    ap.add_argument(
        "--synthetic",
        action="store_true",
        help="synthetic frames (runtime/synth.py) even where data is present",
    )


def data_root(args: argparse.Namespace) -> Path | None:
    """The data folder, or None for synthetic frames; a ``--data`` that is no data folder ends the run."""
    if args.synthetic:
        return None
    if args.data is None and default_root() is None:
        print("no watertank data (pass --data DIR or set SONAR_DATA): synthetic frames")
        return None
    try:
        return resolve_root(args.data)
    except DataError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None


def samples(root: Path, split: str, count: int) -> list[Sample]:
    """The first ``count`` frames of ``splits/<split>.txt``."""
    try:
        return [load_sample(root, n) for n in read_split(root, split)[:count]]
    except DataError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None


def synthetic(count: int, start: int = 0) -> list[Sample]:
    """``count`` synthetic 320x480 frames with their objects' boxes, seeds ``start``, ``start + 1``, ..."""
    out = []
    for s in range(start, start + count):
        f = synth_frame(s)
        out.append(Sample(f"synth{s}", f.image, f.boxes, ("obj",) * len(f.boxes)))
    return out
