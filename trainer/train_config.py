"""``sonar-train``'s configuration: :class:`TrainConfig` (frozen, its fields exactly the command line's
destinations) and :func:`parse_args`, the command line, 1:1. The training loop is trainer/train.py."""

from __future__ import annotations

import argparse
from dataclasses import dataclass

from ..runtime.argtypes import positive_int
from ..runtime.contract import INTENSITY_FRAMES, INTENSITY_TAIL
from .copypaste import add_paste_arguments
from .sonars import CHANGES, add_sonar_arguments


@dataclass(frozen=True)
class TrainConfig:
    data: str | None = None  # watertank folder (default: $SONAR_DATA or ../shared/data/watertank)
    train_split: str = "train"
    val_split: str = "val"
    synthetic: int = 0  # >0: train on this many synthetic frames instead (val: a quarter as many)
    arch: str = "tiny"
    channels: tuple[int, ...] | None = None  # override the architecture's widths
    windows: str = "grid21"  # preset, JSON file or model carrying a window configuration
    input: str = "frames"  # "frames": backbone over whole levels, loss at sampled cells; "crops": 96x96 crops
    hidden: int | None = None  # fast: the head's hidden size (default FAST_HIDDEN)
    head: str = "full"  # fast: "full" Conv(H, 24x24) or "separable" Conv(rank, 24x1) Conv(H, 1x24)
    rank: int = 0  # separable head: channels of the vertical pass
    stem: str = "pool"  # fast: "pool" (Conv 3x3, Conv 1x1, MaxPool) or "stride" (Conv 3x3 stride 2, Conv 1x1)
    smooth: float = 0.0  # tiny, fast: the input smoothed by a fixed Gaussian of this sigma (export/smooth.py)
    hard_cells: int = 0  # frames, arch fast: also train the N cells with the largest error (trainer/hard.py)
    init: str | None = None  # start from this checkpoint's weights (a warm start with a fresh optimiser)
    keep_epochs: bool = False  # also save every epoch's weights as epoch<N>.pt
    frames_per_step: int = 1
    epochs: int = 30
    batch_size: int = 64
    lr: float = 0.001  # the paper used 0.01; here Adam at 0.01 collapses to a constant output
    patience: int = 3
    num_negatives: int = 10
    max_positives: int = 64
    flip: bool = True
    gain: float = 0.2
    exclude_classes: tuple[str, ...] = ()  # boxes of these classes are removed from training frames
    paste: int = 0  # frames input: paste 0..N made objects into each (trainer/copypaste.py)
    sonars: float = 0.0  # frames input: this share of training frames as another sonar (trainer/sonars.py)
    sonar_changes: tuple[str, ...] = CHANGES  # the changes --sonars draws (trainer/sonars.py)
    intensity: bool = False  # frames input: normalise every frame as the runtime does (trainer/sonars.py)
    intensity_frames: int = (
        INTENSITY_FRAMES  # --intensity: a stream of this many frames (1: each frame's own)
    )
    intensity_tail: float = INTENSITY_TAIL  # --intensity: a saturated pixel this far up (0: version 1 or 2)
    max_frames: int = 0  # >0: use only the first N training frames (quick runs)
    seed: int = 0
    threads: int = 1
    out: str = "runs/tiny"
    resume: bool = False
    model_id: str = ""


def parse_args(argv=None) -> TrainConfig:
    p = argparse.ArgumentParser(prog="sonar-train", description=__doc__.splitlines()[0])
    d = TrainConfig()
    p.add_argument("--data", default=d.data, help="watertank data folder")
    p.add_argument("--train-split", default=d.train_split)
    p.add_argument("--val-split", default=d.val_split)
    p.add_argument("--synthetic", type=int, default=d.synthetic, help="train on N synthetic frames")
    p.add_argument("--arch", choices=("tiny", "lenet", "fast"), default=d.arch)
    p.add_argument("--hidden", type=int, default=d.hidden, help="fast: hidden size of the head")
    p.add_argument(
        "--head",
        choices=("full", "separable"),
        default=d.head,
        help="fast: full Conv(H, 24x24) head, or separable Conv(rank, 24x1) Conv(H, 1x24)",
    )
    p.add_argument(
        "--rank", type=positive_int, default=None, help="separable head: channels of its vertical pass"
    )
    p.add_argument(
        "--stem",
        choices=("pool", "stride"),
        default=d.stem,
        help="fast: first downsampling by a 2x max pooling, or by a stride-2 first convolution",
    )
    p.add_argument(
        "--smooth",
        type=float,
        default=d.smooth,
        metavar="SIGMA",
        help="tiny, fast: smooth the input by a fixed Gaussian of SIGMA pixels before the first "
        "convolution (0: none; export/smooth.py)",
    )
    p.add_argument(
        "--hard-cells", type=int, default=d.hard_cells, help="frames: also train the N worst cells per frame"
    )
    p.add_argument("--init", default=d.init, help="initial weights from this checkpoint")
    p.add_argument("--keep-epochs", action="store_true", help="also save epoch<N>.pt every epoch")
    p.add_argument("--channels", type=lambda s: tuple(int(x) for x in s.split(",")), default=d.channels)
    p.add_argument("--windows", default=d.windows, help="window preset, .json, .pt or .onnx")
    p.add_argument(
        "--input",
        choices=("frames", "crops"),
        default=d.input,
        help="frames: run the backbone over whole pyramid levels and train the sampled cells "
        "(fast, the runtime's computation); crops: the paper's 96x96 crops",
    )
    p.add_argument("--frames-per-step", type=int, default=d.frames_per_step)
    p.add_argument("--epochs", type=int, default=d.epochs)
    p.add_argument("--batch-size", type=int, default=d.batch_size)
    p.add_argument("--lr", type=float, default=d.lr)
    p.add_argument("--patience", type=int, default=d.patience)
    p.add_argument("--num-negatives", type=int, default=d.num_negatives)
    p.add_argument("--max-positives", type=int, default=d.max_positives)
    p.add_argument("--no-flip", dest="flip", action="store_false")
    p.add_argument("--gain", type=float, default=d.gain, help="log-gain augmentation range")
    p.add_argument("--exclude-classes", type=lambda s: tuple(x for x in s.split(",") if x), default=())
    add_paste_arguments(p, d.paste, "frames input: ")
    add_sonar_arguments(p, d.sonars, "frames input: ")
    p.add_argument("--max-frames", type=int, default=d.max_frames)
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--threads", type=int, default=d.threads)
    p.add_argument("--out", default=d.out, help="output folder (best.pt, last.pt, history.csv)")
    p.add_argument("--resume", action="store_true")
    p.add_argument("--model-id", default=d.model_id)
    a = vars(p.parse_args(argv))
    if (a["head"] == "separable") != (a["rank"] is not None):
        p.error("--rank goes with --head separable, and --head separable needs --rank")
    a["rank"] = a["rank"] or 0
    return TrainConfig(**a)
