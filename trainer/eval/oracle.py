"""``sonar-oracle``: the best recall any scoring of a window set could reach on a split.

A ground-truth box counts as reachable when some window of its frame overlaps it with IoU >= the
threshold. This is the ceiling of every model that scores these windows.
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from dataclasses import dataclass

import numpy as np

from ...runtime.argtypes import unit_float
from ...runtime.boxes import box_iou
from ...runtime.errors import ConfigError, ImageError, ModelError
from ...runtime.windows import WindowConfig
from ..data import load_split, resolve_root
from ..errors import CheckpointError, DataError
from ..window_presets import resolve_windows


@dataclass(frozen=True)
class OracleConfig:
    data: str | None = None
    split: str = "val"
    windows: str = "grid21"
    iou: tuple[float, ...] = (0.5, 0.7)


def best_ious(samples, cfg: WindowConfig) -> np.ndarray:
    """For every ground-truth box (in sample order) the best IoU of any window: float32 (G,)."""
    out, cache = [], {}
    for s in samples:
        h, w = s.image.shape
        if (h, w) not in cache:
            cache[(h, w)] = cfg.all_windows(h, w)
        if s.boxes.shape[0]:
            out.append(box_iou(s.boxes, cache[(h, w)]).max(axis=1))  # (G, N) -> (G,)
    return np.concatenate(out) if out else np.zeros(0, np.float32)


def oracle_table(samples, cfg: WindowConfig, thresholds=(0.5, 0.7)) -> dict[str, dict[float, float]]:
    best = best_ious(samples, cfg)
    labels = [lab for s in samples for lab in s.labels]
    groups = defaultdict(list)
    for i, lab in enumerate(labels):
        groups[lab].append(i)
    table = {"all": {t: float((best >= t).mean()) for t in thresholds}}
    for lab in sorted(groups):
        idx = np.asarray(groups[lab])
        table[lab] = {t: float((best[idx] >= t).mean()) for t in thresholds}
    return table


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="sonar-oracle", description=__doc__.splitlines()[0])
    p.add_argument("--data", help="watertank data folder (default: $SONAR_DATA or ../shared/data/watertank)")
    p.add_argument("--split", default="val")
    p.add_argument("--windows", default="grid21", help="window preset, .json, or a .pt/.onnx model")
    p.add_argument("--iou", type=unit_float, nargs="+", default=[0.5, 0.7])
    a = p.parse_args(argv)
    cfg = OracleConfig(a.data, a.split, a.windows, tuple(a.iou))
    try:
        windows = resolve_windows(cfg.windows)
        samples = load_split(resolve_root(cfg.data), cfg.split)
    except (DataError, ConfigError, ModelError, ImageError, CheckpointError, OSError) as exc:
        print(f"sonar-oracle: error: {exc}", file=sys.stderr)
        return 2
    if not samples:
        print(f"sonar-oracle: error: split {cfg.split} lists no frames", file=sys.stderr)
        return 2
    table = oracle_table(samples, windows, cfg.iou)
    h, w = samples[0].image.shape
    n_boxes = sum(s.boxes.shape[0] for s in samples)
    print(
        f"window set: {windows.num_shapes} shapes x {len(windows.scales)} levels, "
        f"{windows.all_windows(h, w).shape[0]} windows per {w}x{h} frame; "
        f"{len(samples)} frames, {n_boxes} boxes of split {cfg.split}"
    )
    print("| class | " + " | ".join(f"oracle recall @IoU {t}" for t in cfg.iou) + " |")
    print("|---|" + "---|" * len(cfg.iou))
    for name, row in table.items():
        print(f"| {name} | " + " | ".join(f"{row[t]:.3f}" for t in cfg.iou) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
