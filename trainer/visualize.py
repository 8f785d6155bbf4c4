"""``sonar-visualize``: frame | objectness map | top-10 proposals with ground truth, as PNG
(like the paper's Figures 6 and 7)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .errors import DataError


def figure(image, objectness, proposals, gt_boxes, title: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    fig, axes = plt.subplots(1, 3, figsize=(9.6, 4.8), dpi=110)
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
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="sonar-visualize", description=__doc__.splitlines()[0])
    p.add_argument("--data", help="watertank data folder (default: $SONAR_DATA or ../shared/data/watertank)")
    p.add_argument("--split", default="val")
    p.add_argument("--names", nargs="*", help="frame names (default: the first --count of the split)")
    p.add_argument("--count", type=int, default=4)
    p.add_argument("--model", help="ONNX model (default: bundled)")
    p.add_argument("--top-k", type=int, default=10)
    p.add_argument("--nms", type=float, default=None, help="NMS IoU (default: the engine's)")
    p.add_argument("--synthetic", type=int, default=0, help="use N synthetic frames instead of data")
    p.add_argument("--out", default="figures")
    a = p.parse_args(argv)
    from ..runtime.engine import Engine, ProposalConfig
    from ..runtime.errors import ModelError

    try:
        engine = Engine(a.model)
        if a.synthetic:
            from ..runtime.synth import synth_frame

            frames = [
                (f"synthetic-{i}", f.image, f.boxes)
                for i, f in enumerate(map(synth_frame, range(a.synthetic)))
            ]
        else:
            from .data import load_sample, read_split, resolve_root

            root = resolve_root(a.data)
            names = a.names or read_split(root, a.split)[: a.count]
            frames = [(n, s.image, s.boxes) for n in names for s in [load_sample(root, n)]]
    except (DataError, ModelError, ValueError) as exc:
        print(f"sonar-visualize: {exc}", file=sys.stderr)
        return 2
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    kw = {} if a.nms is None else {"nms_iou": a.nms}
    cfg = ProposalConfig(top_k=a.top_k, **kw)
    for name, image, boxes in frames:
        props = engine.propose(image, cfg)
        path = out / f"{name}.png"
        figure(image, engine.objectness_map(image), props.boxes, boxes, f"{name} - {engine.model_id}", path)
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
