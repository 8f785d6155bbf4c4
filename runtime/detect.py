"""``sonar-detect``: proposals for a folder of PNG frames, as JSON lines (the offline interface).

One line per image, best proposal first::

    {"image": "<file stem>", "width": W, "height": H, "proposals": [[x, y, w, h, score], ...]}

x, y is the top-left corner in pixels (COCO results convention). An image that cannot be read gives
``{"image": "<stem>", "error": "<reason>"}`` instead, a message on stderr, and exit code 1 at the end.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from .argtypes import non_negative_int, positive_int, top_k, unit_float
from .contract import DEFAULT_NMS, DEFAULT_TOP_K
from .engine import Engine
from .errors import ImageError, SonarRuntimeError
from .listfile import read_stems
from .png import read_png


@dataclass(frozen=True)
class DetectConfig:
    images: str
    list: str | None = None
    model: str | None = None
    top_k: int | None = None  # None: the model's recommended value (else DEFAULT_TOP_K)
    threshold: float | None = None
    nms: float | None = None  # None: the model's recommended value (else DEFAULT_NMS)
    out: str | None = None
    threads: int = 1
    rescore: int | None = None  # None: the model's recommended value (0 without a rescorer)


def parse_args(argv=None) -> DetectConfig:
    p = argparse.ArgumentParser(prog="sonar-detect", description=__doc__.splitlines()[0])
    p.add_argument("--images", required=True, help="folder of PNG frames")
    p.add_argument("--list", help="file of image names (stems), one a line; default: every *.png")
    p.add_argument("--model", help="exported ONNX model (default: the bundled one, or $SONAR_MODEL)")
    p.add_argument(
        "--top-k",
        type=top_k,
        help=f"proposals per frame, ranked (default {DEFAULT_TOP_K} unless --threshold is given)",
    )
    p.add_argument("--threshold", type=unit_float, help="keep windows with objectness >= T (no top-k limit)")
    p.add_argument(
        "--nms", type=unit_float, help=f"NMS IoU (default: the model's recommendation, else {DEFAULT_NMS})"
    )
    p.add_argument("--out", help="output file (default: stdout)")
    p.add_argument("--threads", type=positive_int, default=1)
    p.add_argument(
        "--rescore", type=non_negative_int, help="best proposals re-ranked by the model's rescorer (0: off)"
    )
    a = p.parse_args(argv)
    return DetectConfig(a.images, a.list, a.model, a.top_k, a.threshold, a.nms, a.out, a.threads, a.rescore)


def image_paths(folder: Path, list_file: str | None) -> list[Path]:
    if list_file:
        return [folder / f"{n}.png" for n in read_stems(list_file)]
    return sorted(folder.glob("*.png"))


def proposals_json(stem: str, width: int, height: int, boxes, scores) -> str:
    props = [
        [
            round(float(b[0]), 2),
            round(float(b[1]), 2),
            round(float(b[2] - b[0]), 2),
            round(float(b[3] - b[1]), 2),
            round(float(s), 5),
        ]
        for b, s in zip(boxes, scores)
    ]
    return json.dumps({"image": stem, "width": width, "height": height, "proposals": props})


def run(cfg: DetectConfig) -> int:
    folder = Path(cfg.images)
    if not folder.is_dir():
        print(f"sonar-detect: error: {folder}: not a folder", file=sys.stderr)
        return 2
    try:
        paths = image_paths(folder, cfg.list)
        engine = Engine(cfg.model, threads=cfg.threads)
        pcfg = engine.default_config(
            top_k=cfg.top_k, threshold=cfg.threshold, nms_iou=cfg.nms, rescore=cfg.rescore
        )
    except SonarRuntimeError as exc:
        print(f"sonar-detect: error: {exc}", file=sys.stderr)
        return 2
    try:
        out = open(cfg.out, "w") if cfg.out else sys.stdout
    except OSError as exc:
        print(f"sonar-detect: error: {cfg.out}: cannot write ({exc.strerror or exc})", file=sys.stderr)
        return 2
    failed, t0 = 0, time.perf_counter()
    try:
        for path in paths:
            try:
                image = read_png(path)
                props = engine.propose(image, pcfg)
            except ImageError as exc:
                failed += 1
                print(f"sonar-detect: {exc}", file=sys.stderr)
                out.write(json.dumps({"image": path.stem, "error": str(exc)}) + "\n")
                continue
            h, w = image.shape
            out.write(proposals_json(path.stem, w, h, props.boxes, props.scores) + "\n")
    finally:
        if out is not sys.stdout:
            out.close()
    secs = time.perf_counter() - t0
    print(
        f"sonar-detect: {len(paths) - failed} frames, {failed} failed, "
        f"{secs / max(len(paths), 1) * 1000:.1f} ms per frame ({engine.model_id})",
        file=sys.stderr,
    )
    return 1 if failed else 0


def main(argv=None) -> int:
    return run(parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
