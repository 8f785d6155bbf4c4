"""``sonar-detect``: proposals for PNG frames, an ARIS recording or a ROS bag, as JSON lines (offline).

    sonar-detect --images DIR [--list FILE]    # PNG files, named by their stem
    sonar-detect --aris FILE.aris               # frames named <file stem>#<frame index>
    sonar-detect --bag PATH --topic TOPIC       # messages named <bag stem>#<message index>
    sonar-detect --mcap FILE.mcap [--topic T]   # a sonar-view recording: <file stem>#<frame index>

One line per frame, best proposal first::

    {"image": "<name>", "width": W, "height": H, "proposals": [[x, y, w, h, score], ...]}

x, y is the top-left corner in pixels (COCO results convention). A frame whose fan geometry is
known (ARIS frames, ProjectedSonarImage messages) also gets ``"range_bearing": [[range_m,
bearing_deg], ...]``, one pair per proposal (its box centre, FanGeometry.boxes_range_bearing). A
frame that cannot be read gives ``{"image": "<name>", "error": "<reason>"}`` instead, a message on
stderr, and exit code 1 at the end; a truncated or corrupt recording ends with such a line for the
bad frame. Exit code 2: the model, the folder, the recording or the topic cannot be used at all.
A model whose intensity normalisation takes its stream's statistics (runtime/normalize.py, versions 2, 3)
sees the input as one sonar's stream, in the order above; with ``--threads N`` the frames take their
turns in it in that order, so the lines are those of one engine.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .argtypes import add_precision_argument, non_negative_int, positive_int, top_k, unit_float
from .contract import DEFAULT_NMS, DEFAULT_TOP_K
from .engine import Engine, ProposalConfig
from .errors import ImageError, SonarRuntimeError, SourceError
from .listfile import read_stems
from .normalize import StreamTurn
from .pool import EnginePool
from .sources.frames import ArisFrames, BagFrames, FrameSource, PngFrames, SourceFrame


@dataclass(frozen=True)
class DetectConfig:
    images: str | None = None
    list: str | None = None
    model: str | None = None
    top_k: int | None = None  # None: the model's recommended value (else DEFAULT_TOP_K)
    threshold: float | None = None
    nms: float | None = None  # None: the model's recommended value (else DEFAULT_NMS)
    out: str | None = None
    threads: int = 1
    rescore: int | None = None  # None: the model's recommended value (0 without a rescorer)
    max_side: int | None = None  # None: the model's working size; 0: never resample
    aris: str | None = None
    bag: str | None = None
    topic: str | None = None
    precision: str = "auto"  # the model's kernels: auto (a trial at load), fp32 or int8 (runtime/loader.py)
    mcap: str | None = None  # a sonar-view recording (runtime/sources/mcap.py)
    fan_only: bool | None = None  # None: the model's default (off unless its metadata says so)
    range_down: bool | None = None  # None: as each frame's geometry says (no geometry: range runs up)
    min_side: int | None = None  # None: the model's working size; 0: never upsample


def parse_args(argv=None) -> DetectConfig:
    p = argparse.ArgumentParser(prog="sonar-detect", description=__doc__.splitlines()[0])
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--images", help="folder of PNG frames")
    src.add_argument("--aris", metavar="FILE", help="ARIS recording (.aris)")
    src.add_argument(
        "--bag", metavar="PATH", help="ROS 1 .bag, ROS 2 bag folder, .db3 or .mcap (with --topic)"
    )
    src.add_argument("--mcap", metavar="FILE", help="a sonar-view recording (.mcap; --topic picks the image)")
    p.add_argument(
        "--topic", help="with --bag: the topic (Image or ProjectedSonarImage); with --mcap: the image topic"
    )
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
    p.add_argument(
        "--threads",
        type=positive_int,
        default=1,
        metavar="N",
        help="cores to use: N engines, N frames at once, output in order (runtime/pool.py; default 1)",
    )
    p.add_argument(
        "--rescore", type=non_negative_int, help="best proposals re-ranked by the model's rescorer (0: off)"
    )
    p.add_argument(
        "--max-side",
        type=non_negative_int,
        metavar="PX",
        help="frames with a longer side are downscaled before the network (default: the model's; 0: never)",
    )
    p.add_argument(
        "--min-side",
        type=non_negative_int,
        metavar="PX",
        help="frames whose longer side is below PX have their pixels repeated (default: the model's; 0: never)",
    )
    p.add_argument(
        "--fan-only",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="no proposal centred outside the frame's fan (runtime/valid.py; default: the model's, off)",
    )
    p.add_argument(
        "--range-down",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="frames drawn with range running down: flipped for the network (default: as the geometry says)",
    )
    add_precision_argument(p)
    a = p.parse_args(argv)
    if a.list is not None and a.images is None:
        p.error("--list needs --images")
    if a.bag is not None and a.topic is None or a.topic is not None and a.bag is None and a.mcap is None:
        p.error("--bag and --topic go together")
    return DetectConfig(
        a.images,
        a.list,
        a.model,
        a.top_k,
        a.threshold,
        a.nms,
        a.out,
        a.threads,
        a.rescore,
        a.max_side,
        a.aris,
        a.bag,
        a.topic,
        a.precision,
        a.mcap,
        a.fan_only,
        a.range_down,
        a.min_side,
    )


def image_paths(folder: Path, list_file: str | None) -> list[Path]:
    if list_file:
        return [folder / f"{n}.png" for n in read_stems(list_file)]
    return sorted(folder.glob("*.png"))


def open_source(cfg: DetectConfig) -> FrameSource:
    """The frames ``cfg`` names (SourceError / ConfigError when they cannot be opened)."""
    if cfg.aris is not None:
        return ArisFrames(cfg.aris)
    if cfg.bag is not None:
        return BagFrames(cfg.bag, cfg.topic or "")
    if cfg.mcap is not None:
        from .sources.mcap import McapFrames

        return McapFrames(cfg.mcap, cfg.topic)
    folder = Path(cfg.images or "")
    if not folder.is_dir():
        raise SourceError(f"{folder}: not a folder")
    return PngFrames(image_paths(folder, cfg.list))


def coco_values(boxes, scores, geometry=None) -> tuple[np.ndarray, np.ndarray | None]:
    """One frame's proposals as sonar-detect writes them, as float64 arrays: (N, 5) ``[x, y, w, h,
    score]`` (COCO, 0.01 px, score to 1e-5) and, where ``geometry`` is known, (N, 2) ``[range_m,
    bearing_deg]`` of each box centre (1 mm, 0.001 deg), else None. Every value is a float32 (boxes, their
    w and h, scores, range and bearing), so scaling it by 10^k (k <= 5) is exact in float64 and
    ``np.round`` rounds exactly as Python's ``round(v, k)`` does: the same values, a frame at a time."""
    b = np.asarray(boxes, np.float32).reshape(-1, 4)
    out = np.empty((b.shape[0], 5), np.float64)
    out[:, 0:2] = np.round(b[:, :2].astype(np.float64), 2)
    out[:, 2:4] = np.round((b[:, 2:4] - b[:, :2]).astype(np.float64), 2)  # w, h in float32
    out[:, 4] = np.round(np.asarray(scores, np.float32).astype(np.float64), 5)
    if geometry is None:
        return out, None
    rng, bearing = geometry.boxes_range_bearing(b)
    rb = np.stack([np.asarray(rng, np.float32), np.asarray(bearing, np.float32)], axis=1).astype(np.float64)
    return out, np.round(rb, 3)


def coco_proposals(boxes, scores, geometry=None) -> tuple[list[list[float]], list[list[float]] | None]:
    """:func:`coco_values` as lists (sonar-detect's JSON; sonar-batch stores the arrays)."""
    props, range_bearing = coco_values(boxes, scores, geometry)
    return props.tolist(), None if range_bearing is None else range_bearing.tolist()


def proposals_json(stem: str, width: int, height: int, boxes, scores, geometry=None) -> str:
    props, range_bearing = coco_proposals(boxes, scores, geometry)
    rec = {"image": stem, "width": width, "height": height, "proposals": props}
    if range_bearing is not None:
        rec["range_bearing"] = range_bearing
    return json.dumps(rec)


def detect_line(
    engine: Engine, frame: SourceFrame, pcfg: ProposalConfig, turn: StreamTurn | None = None
) -> tuple[str, str | None]:
    """One frame's JSON line, and its error (None if it was read and proposed). ``turn``: the frame's
    turn in its source's intensity stream (runtime/normalize.py), closed here either way."""
    error = frame.error
    with turn or nullcontext():
        if frame.image is not None and error is None:
            try:
                props = engine.propose(frame.image, pcfg, frame.geometry, stream=turn)
            except ImageError as exc:
                error = str(exc)
    if error is not None or frame.image is None:
        error = error or "no image"
        return json.dumps({"image": frame.name, "error": error}), error
    h, w = frame.image.shape
    return proposals_json(frame.name, w, h, props.boxes, props.scores, frame.geometry), None


def run(cfg: DetectConfig) -> int:
    try:
        source = open_source(cfg)
        pool = EnginePool(cfg.model, workers=cfg.threads, precision=cfg.precision)
        engine = pool.engine
        pcfg = engine.default_config(
            top_k=cfg.top_k,
            threshold=cfg.threshold,
            nms_iou=cfg.nms,
            rescore=cfg.rescore,
            max_side=cfg.max_side,
            min_side=cfg.min_side,
            fan_only=cfg.fan_only,
            range_down=cfg.range_down,
        )
    except SonarRuntimeError as exc:
        print(f"sonar-detect: error: {exc}", file=sys.stderr)
        return 2
    try:
        out = open(cfg.out, "w") if cfg.out else sys.stdout
    except OSError as exc:
        print(f"sonar-detect: error: {cfg.out}: cannot write ({exc.strerror or exc})", file=sys.stderr)
        return 2
    frames, failed, t0 = 0, 0, time.perf_counter()
    try:
        stream = engine.stream()  # the source is one sonar's stream: its frames' turns in order
        turns = ((f, stream.turn() if stream.ordered else None) for f in source)  # none kept: no turns
        for line, error in pool.map(lambda e, ft: detect_line(e, ft[0], pcfg, ft[1]), turns):
            frames += 1
            if error is not None:
                failed += 1
                print(f"sonar-detect: {error}", file=sys.stderr)
            out.write(line + "\n")
    finally:
        pool.close()
        if out is not sys.stdout:
            out.close()
    secs = time.perf_counter() - t0
    print(
        f"sonar-detect: {frames - failed} frames, {failed} failed, "
        f"{secs / max(frames, 1) * 1000:.1f} ms per frame ({engine.model_id})",
        file=sys.stderr,
    )
    return 1 if failed else 0


def main(argv=None) -> int:
    return run(parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
