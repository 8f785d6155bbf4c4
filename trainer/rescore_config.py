"""``sonar-train-rescore``'s configuration: :class:`RescoreTrainConfig` (frozen, its fields exactly the
command line's destinations) and :func:`parse_args`, the command line, 1:1. What each field does:
trainer/rescore_train.py (training) and trainer/rescore_crops.py (the examples)."""

from __future__ import annotations

import argparse
from dataclasses import asdict, dataclass

from ..runtime.errors import ConfigError
from ..runtime.loader import LAYOUTS
from .copypaste import check_paste
from .sonars import CHANGES, check_changes, check_sonars

DESCRIPTION = "train the rescoring stage on a proposal model's own proposals"


@dataclass(frozen=True)
class RescoreTrainConfig:
    model: str = "fast"  # the proposal model (ONNX path or bundled name) whose proposals are learned
    layout: str = "auto"  # its onnxruntime kernels (runtime/loader.py): auto = a timed trial at load
    data: str | None = None
    train_split: str = "train"
    val_split: str = "val"
    synthetic: int = 0  # >0: this many synthetic frames instead (val: a quarter as many)
    max_frames: int = 0
    per_frame: int = 150  # proposals per frame to learn from
    rerank: int = 50  # validation: proposals re-ranked when measuring recall
    nms: float = 0.5
    pre_nms: int = 6000
    flip: bool = True
    epochs: int = 6
    lr: float = 0.003
    batch_size: int = 256
    size: int = 24
    context: float = 1.5
    channels: tuple[int, ...] = (8, 16, 16)
    hidden: int = 16
    box_deltas: bool = True  # also learn to refine each proposal (4 deltas, smooth L1)
    size_cue: bool = True  # False: the box's log width and height (extras 0, 1) are not used
    reg_iou: float = 0.3  # proposals with at least this IoU learn deltas towards their box
    reg_weight: float = 1.0
    jitter: int = 0  # jittered copies of each box per training frame, for the deltas only
    paste: int = 0  # training frames: paste 0..N made objects into each first (trainer/copypaste.py)
    sonars: float = 0.0  # training frames: this share shown as another sonar or setting (trainer/sonars.py)
    sonar_changes: tuple[str, ...] = CHANGES  # the changes --sonars draws (trainer/sonars.py)
    seed: int = 0
    threads: int = 1
    out: str = "runs/rescore"
    model_id: str = ""

    def __post_init__(self):
        check_paste(self.paste)
        check_sonars(self.sonars)
        check_changes(self.sonar_changes)


def parse_args(argv=None) -> RescoreTrainConfig:
    d = RescoreTrainConfig()
    p = argparse.ArgumentParser(prog="sonar-train-rescore", description=DESCRIPTION)
    for name, v in asdict(d).items():
        flag = "--" + name.replace("_", "-")
        if name == "flip":
            p.add_argument("--no-flip", dest="flip", action="store_false")
        elif name == "box_deltas":
            p.add_argument("--no-box-deltas", dest="box_deltas", action="store_false")
        elif name == "size_cue":
            p.add_argument("--no-size-cue", dest="size_cue", action="store_false")
        elif name == "channels":
            p.add_argument(flag, type=lambda s: tuple(int(x) for x in s.split(",")), default=v)
        elif name == "sonar_changes":
            p.add_argument(flag, type=lambda s: tuple(x for x in s.split(",") if x), default=v)
        elif name == "layout":
            p.add_argument(
                flag, choices=LAYOUTS, default=v, help="the proposal model's kernels (auto: a trial)"
            )
        else:
            p.add_argument(flag, type=type(v) if v is not None else str, default=v)
    try:
        return RescoreTrainConfig(**vars(p.parse_args(argv)))
    except ConfigError as exc:
        p.error(str(exc))
