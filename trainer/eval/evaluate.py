"""``sonar-eval``: recall against proposals per frame and against the threshold, per class, on a split.

Methods: exported ONNX models (``--model LABEL=PATH``; the bundled FCN by default), baselines
(``--baseline template|edgeboxes|ss-fast|ss-quality``) and ``sonar-detect`` output files
(``--detections LABEL=FILE``). Writes CSV files, PNG plots and a Markdown table like the paper's Table I.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ...runtime.argtypes import add_precision_argument, non_negative_int, positive_int, unit_float
from ...runtime.boxes import nms, xywh_to_xyxy
from ...runtime.engine import Engine
from ...runtime.errors import ConfigError, ImageError, ModelError
from ..data import load_split, resolve_root
from ..errors import CheckpointError, DataError
from .baselines import make_baseline
from .metrics import first_hit, first_hits, hit_scores
from .report import combine, write_report

TEMPLATE_NMS = 0.8  # the template baseline's own NMS (the paper's T_s), unless --nms is given


@dataclass(frozen=True)
class EvalConfig:
    data: str | None = None
    split: str = "val"
    models: tuple[str, ...] = ()  # LABEL=PATH.onnx
    baselines: tuple[str, ...] = ()
    detections: tuple[str, ...] = ()  # LABEL=FILE.jsonl
    iou: float = 0.5
    nms: float | None = None  # NMS IoU (None: each model's own default; TEMPLATE_NMS for template)
    kmax: int = 1000
    pre_nms: int | None = None  # candidates entering NMS (None: the model's default)
    rescore: int | None = None  # proposals re-ranked by the model's rescorer (None: the model's default)
    max_side: int | None = None  # working size (None: the model's default; 0: never downscale)
    min_side: int | None = None  # working size (None: the model's default; 0: never upsample)
    max_frames: int = 0
    threads: int = 1
    precision: str = "auto"  # each model's kernels: auto (a trial at load), fp32 or int8 (runtime/loader.py)
    out: str = "eval"
    classes: tuple[str, ...] = ()  # restrict ground truth to these classes (e.g. held-out ones)


@dataclass
class MethodResult:
    name: str
    ranks: list = field(default_factory=list)  # per frame (G,) first-hit ranks
    tight: list = field(default_factory=list)  # per frame (len(AR_IOUS), G) first-hit ranks per IoU
    hits: list = field(default_factory=list)  # per frame (G,) best hitting score
    scores: list = field(default_factory=list)  # per frame (P,) kept scores
    seconds: list = field(default_factory=list)
    settings: str = ""  # the ranking settings it ran with, for the report


def _split_label(spec: str, default: str) -> tuple[str, str]:
    return tuple(spec.split("=", 1)) if "=" in spec else (default, spec)  # type: ignore[return-value]


def model_config(engine: Engine, cfg: EvalConfig):
    """The ProposalConfig sonar-eval ranks a model with: the model's defaults (its metadata), then the
    flags that were given; always the first ``kmax`` proposals."""
    return engine.default_config(
        top_k=cfg.kmax,
        nms_iou=cfg.nms,
        pre_nms=cfg.pre_nms,
        rescore=cfg.rescore,
        max_side=cfg.max_side,
        min_side=cfg.min_side,
    )


class _ModelMethod:
    def __init__(self, path: str | None, cfg: EvalConfig):
        self.engine = Engine(path or None, threads=cfg.threads, precision=cfg.precision)
        # The engine's own ranking path: the best pre_nms windows, NMS, the first kmax kept.
        self.proposal = model_config(self.engine, cfg)
        p = self.proposal
        rescore = p.rescore if self.engine.second is not None else 0
        self.settings = f"NMS {p.nms_iou}, pre-NMS {p.pre_nms}, rescore {rescore}"
        self.stream = self.engine.stream()  # the split's frames, in its order, as one sonar's stream

    def __call__(self, image):
        p = self.engine.propose(image, self.proposal, stream=self.stream)
        return p.boxes, p.scores


class _BaselineMethod:
    def __init__(self, name: str, train, cfg: EvalConfig):
        self.method = make_baseline(name, train_samples=train)
        # Template matching scores every window, so it gets NMS like the CNN: its own 0.8 unless --nms.
        self.nms = (TEMPLATE_NMS if cfg.nms is None else cfg.nms) if name == "template" else None
        self.kmax = cfg.kmax
        self.settings = f"NMS {self.nms}" if self.nms is not None else "its own ranking, no NMS"

    def __call__(self, image):
        boxes, scores = self.method.propose(image)
        if self.nms is not None:
            keep = nms(boxes, scores, self.nms, max_output=self.kmax)
            return boxes[keep], scores[keep]
        return boxes[: self.kmax], scores[: self.kmax]


def _read_detections(path: str) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    out = {}
    for n, line in enumerate(Path(path).read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            if not isinstance(rec, dict) or not isinstance(rec.get("image"), str):
                raise TypeError("no image name")
            props = np.asarray(rec.get("proposals", []), np.float32).reshape(-1, 5)
        except (ValueError, TypeError) as exc:
            raise DataError(f"{path}:{n}: not a sonar-detect line ({exc})") from None
        out[rec["image"]] = (xywh_to_xyxy(props[:, :4]), props[:, 4])
    return out


def evaluate(cfg: EvalConfig) -> tuple[dict[str, MethodResult], list]:
    root = resolve_root(cfg.data)
    samples = load_split(root, cfg.split, progress=True)
    if cfg.max_frames:
        samples = samples[: cfg.max_frames]
    methods = {}
    default = () if (cfg.baselines or cfg.detections) else ("FCN=",)
    for spec in cfg.models or default:
        label, path = _split_label(spec, Path(spec).stem)
        methods[label] = _ModelMethod(path, cfg)
    if cfg.baselines:
        train = load_split(root, "train")
        for name in cfg.baselines:
            methods[name] = _BaselineMethod(name, train, cfg)
    for spec in cfg.detections:
        label, path = _split_label(spec, Path(spec).stem)
        dets = _read_detections(path)
        methods[label] = ("detections", dets)
    results = {}
    for label, method in methods.items():
        res = MethodResult(label, settings=getattr(method, "settings", "read from file"))
        for s in tqdm(samples, desc=label, leave=False, disable=None):
            gt = s.boxes if not cfg.classes else s.boxes[[lab in cfg.classes for lab in s.labels]]
            t = time.perf_counter()
            if isinstance(method, tuple):
                if s.name not in method[1]:
                    raise DataError(f"detections for {label} lack image {s.name}")
                boxes, scores = method[1][s.name]
            else:
                boxes, scores = method(s.image)
            res.seconds.append(time.perf_counter() - t)
            res.ranks.append(first_hit(gt, boxes, cfg.iou))
            res.tight.append(first_hits(gt, boxes))
            res.hits.append(hit_scores(gt, boxes, scores, cfg.iou))
            res.scores.append(np.asarray(scores, np.float64))
        results[label] = res
    return results, samples


def parse_args(argv=None) -> EvalConfig:
    p = argparse.ArgumentParser(prog="sonar-eval", description=__doc__.splitlines()[0])
    d = EvalConfig()
    p.add_argument("--data", help="watertank data folder (default: $SONAR_DATA or ../shared/data/watertank)")
    p.add_argument("--split", default=d.split)
    p.add_argument(
        "--model",
        dest="models",
        action="append",
        default=[],
        help="LABEL=PATH.onnx (repeatable; default: FCN = the bundled model)",
    )
    p.add_argument(
        "--baseline",
        dest="baselines",
        action="append",
        default=[],
        choices=("template", "edgeboxes", "ss-fast", "ss-quality"),
    )
    p.add_argument("--detections", action="append", default=[], help="LABEL=FILE.jsonl from sonar-detect")
    p.add_argument("--iou", type=unit_float, default=d.iou)
    p.add_argument(
        "--nms",
        type=unit_float,
        help=f"NMS IoU of window scorers (default: each model's own; template {TEMPLATE_NMS}, the paper's)",
    )
    p.add_argument("--kmax", type=positive_int, default=d.kmax, help="proposals per frame ranked")
    p.add_argument("--pre-nms", type=positive_int, help="candidates entering NMS (default: the model's)")
    p.add_argument(
        "--rescore",
        type=non_negative_int,
        help="proposals re-ranked by a model's rescorer (default: its own)",
    )
    p.add_argument(
        "--max-side",
        type=non_negative_int,
        metavar="PX",
        help="frames with a longer side are downscaled before a model (default: the model's; 0: never)",
    )
    p.add_argument(
        "--min-side",
        type=non_negative_int,
        metavar="PX",
        help="frames whose longer side is below PX have their pixels repeated (default: the model's; 0: never)",
    )
    p.add_argument("--max-frames", type=non_negative_int, default=0, help="first N frames only (0: all)")
    p.add_argument("--threads", type=positive_int, default=1)
    add_precision_argument(p)
    p.add_argument("--classes", type=lambda s: tuple(x for x in s.split(",") if x), default=())
    p.add_argument("--out", default=d.out, help="output folder for CSV, PNG and table1.md")
    a = vars(p.parse_args(argv))
    for k in ("models", "baselines", "detections"):
        a[k] = tuple(a[k])
    return EvalConfig(**a)


def main(argv=None) -> int:
    if argv is None:
        argv = sys.argv[1:]
    if argv and argv[0] == "combine":
        p = argparse.ArgumentParser(prog="sonar-eval combine", description="merge earlier sonar-eval outputs")
        p.add_argument("dirs", nargs="+", help="output folders of earlier sonar-eval runs")
        p.add_argument("--out", required=True)
        a = p.parse_args(argv[1:])
        try:
            print(combine(a.dirs, a.out))
        except (DataError, OSError) as exc:
            print(f"sonar-eval combine: error: {exc}", file=sys.stderr)
            return 2
        return 0
    cfg = parse_args(argv)
    try:
        results, samples = evaluate(cfg)
        table = write_report(results, samples, cfg)
    except (DataError, ModelError, ImageError, ConfigError, CheckpointError, OSError) as exc:
        print(f"sonar-eval: error: {exc}", file=sys.stderr)
        return 2
    print(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
