"""``sonar-visualize``: frame | objectness map | top-10 proposals with ground truth, as PNG
(like the paper's Figures 6 and 7)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from ...runtime.argtypes import non_negative_int, positive_int, unit_float
from ...runtime.engine import Engine
from ...runtime.errors import ConfigError, ImageError, ModelError
from ...runtime.listfile import read_stems
from ...runtime.synth import synth_frame
from ..data import load_sample, resolve_root
from ..errors import DataError


def figure(image, objectness, proposals, gt_boxes, title: str, path: Path) -> None:
    fig = Figure(figsize=(9.6, 4.8), dpi=110)  # no pyplot: no global figure state, no GUI backend
    axes = fig.subplots(1, 3)
    axes[0].imshow(image, cmap="gray", vmin=0, vmax=255)
    axes[0].set_title("frame")
    im = axes[1].imshow(objectness, cmap="jet", vmin=0, vmax=1)
    axes[1].set_title("objectness")
    fig.colorbar(im, ax=axes[1], fraction=0.046, pad=0.02)
    axes[2].imshow(image, cmap="gray", vmin=0, vmax=255)
    for x1, y1, x2, y2 in gt_boxes:
        axes[2].add_patch(Rectangle((x1, y1), x2 - x1, y2 - y1, fill=False, ec="lime", lw=1.8))
    for rank, (x1, y1, x2, y2) in enumerate(proposals):
        axes[2].add_patch(Rectangle((x1, y1), x2 - x1, y2 - y1, fill=False, ec="red", lw=0.9, alpha=0.9))
        axes[2].text(x1 + 1, y1 + 8, str(rank + 1), color="yellow", fontsize=6)
    axes[2].set_title(f"top {len(proposals)} (red), ground truth (green)")
    for ax in axes:
        ax.set_axis_off()
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path)


def split_names(root: Path, split: str) -> list[str]:
    """Frame names of ``splits/<split>.txt``, or of any list file given as ``split``."""
    path = Path(split)
    return read_stems(path if path.is_file() else root / "splits" / f"{split}.txt")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="sonar-visualize", description=__doc__.splitlines()[0])
    p.add_argument("--data", help="watertank data folder (default: $SONAR_DATA or ../shared/data/watertank)")
    p.add_argument("--split", default="val", help="split name or list file (default: val)")
    p.add_argument("--names", nargs="*", help="frame names (default: the first --count of the split)")
    p.add_argument("--count", type=positive_int, default=4)
    p.add_argument("--model", help="ONNX model (default: bundled)")
    p.add_argument("--top-k", type=positive_int, default=10)
    p.add_argument("--nms", type=unit_float, default=None, help="NMS IoU (default: the model's)")
    p.add_argument("--rescore", type=non_negative_int, help="proposals re-ranked (default: the model's)")
    p.add_argument("--synthetic", type=non_negative_int, default=0, help="use N synthetic frames instead")
    p.add_argument("--out", default="figures")
    a = p.parse_args(argv)
    try:
        engine = Engine(a.model)
        cfg = engine.default_config(top_k=a.top_k, nms_iou=a.nms, rescore=a.rescore)
        if a.synthetic:
            frames = [
                (f"synthetic-{i}", f.image, f.boxes)
                for i, f in enumerate(map(synth_frame, range(a.synthetic)))
            ]
        else:
            root = resolve_root(a.data)
            names = a.names or split_names(root, a.split)[: a.count]
            frames = [(n, s.image, s.boxes) for n in names for s in [load_sample(root, n)]]
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        for name, image, boxes in frames:
            props = engine.propose(image, cfg)
            path = out / f"{name}.png"
            figure(
                image, engine.objectness_map(image), props.boxes, boxes, f"{name} - {engine.model_id}", path
            )
            print(path)
    except (DataError, ModelError, ImageError, ConfigError, OSError) as exc:
        print(f"sonar-visualize: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
