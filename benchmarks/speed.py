"""Milliseconds per frame of the whole proposal pipeline on one core, fp32 and int8, against EdgeBoxes.

    python benchmarks/speed.py [--model runs/fast/best.onnx] [--int8 PATH] [--frames 20] [--repeats 3]

Times ``Engine.propose(frame)`` with the model's default settings (its recommended top-k, NMS and
pre-NMS count, see ``export-onnx --default-*``): validation, one onnxruntime run with one intra-op
thread, the ranking over every window of every shape and level, box refinement, NMS. The process is
pinned to one CPU core and BLAS/OpenMP pools are limited to one thread. The int8 model defaults to the
fp32 model's ``NAME.int8.onnx`` when it exists. Frames: the first ``--frames`` of ``splits/val.txt``
of the watertank data, or synthetic frames (runtime/synth.py) when no data folder is found. EdgeBoxes
(trainer/baselines.py) is timed on the same frames, and the ratio printed.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from sonar_proposals.runtime.engine import Engine  # noqa: E402
from sonar_proposals.runtime.synth import synth_frame  # noqa: E402


def pin_one_core() -> str:
    try:
        core = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {core})
        return f"pinned to CPU {core}"
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return "not pinned"


def load_frames(data: str | None, count: int) -> tuple[str, list[np.ndarray]]:
    from sonar_proposals.trainer.data import load_sample, read_split, resolve_root
    from sonar_proposals.trainer.errors import DataError

    try:
        root = resolve_root(data)
    except DataError as exc:
        print(f"no real data ({exc}); using synthetic frames")
        return "synthetic", [synth_frame(s).image for s in range(count)]
    names = read_split(root, "val")[:count]
    return f"{root} (val)", [load_sample(root, n).image for n in names]


def time_calls(fn, frames, repeats: int) -> np.ndarray:
    """Per-frame seconds: the best of ``repeats`` passes for each frame (after one warm-up call)."""
    fn(frames[0])
    best = np.full(len(frames), np.inf)
    for _ in range(repeats):
        for i, f in enumerate(frames):
            t = time.perf_counter()
            fn(f)
            best[i] = min(best[i], time.perf_counter() - t)
    return best


def bench_model(path: Path, frames, repeats: int, **overrides) -> dict:
    engine = Engine(path, threads=1)
    cfg = engine.default_config(**overrides)
    total = time_calls(lambda f: engine.propose(f, cfg), frames, repeats)
    net = time_calls(engine._run, frames, repeats)  # the onnxruntime part alone
    n = np.mean([len(engine.propose(f, cfg)) for f in frames[:3]])
    kib = (
        path.stat().st_size
        + (engine.info.rescorer.stat().st_size if engine.second is not None and engine.info.rescorer else 0)
    ) / 1024
    return {
        "ms": total.mean() * 1000,
        "median": np.median(total) * 1000,
        "net_ms": net.mean() * 1000,
        "proposals": n,
        "cfg": cfg,
        "kib": kib,
    }


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=None, help="fp32 ONNX model (default: the bundled one)")
    ap.add_argument("--int8", default=None, help="int8 ONNX model (default: NAME.int8.onnx beside --model)")
    ap.add_argument("--data", default=None, help="watertank folder (default: $SONAR_DATA or ../shared/data)")
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-edgeboxes", dest="edgeboxes", action="store_false")
    ap.add_argument("--top-k", type=int, default=None, help="proposals per frame (default: the model's)")
    ap.add_argument(
        "--pre-nms", type=int, default=None, help="candidates entering NMS (default: the model's)"
    )
    ap.add_argument("--rescore", type=int, default=None, help="proposals re-ranked (default: the model's)")
    args = ap.parse_args(argv)
    pinned = pin_one_core()
    source, frames = load_frames(args.data, args.frames)
    from sonar_proposals.runtime.model import default_model_path

    fp32 = Path(args.model) if args.model else default_model_path()
    int8 = Path(args.int8) if args.int8 else fp32.with_name(fp32.stem + ".int8.onnx")
    h, w = frames[0].shape
    print(
        f"{len(frames)} frames {w}x{h} from {source}; {pinned}; onnxruntime 1 intra-op thread; "
        f"best of {args.repeats} passes per frame"
    )
    rows = [("fp32", fp32)] + ([("int8", int8)] if int8.is_file() else [])
    results = {}
    for label, path in rows:
        r = results[label] = bench_model(
            path, frames, args.repeats, top_k=args.top_k, pre_nms=args.pre_nms, rescore=args.rescore
        )
        c = r["cfg"]
        print(
            f"{label}: {path} ({r['kib']:.0f} KiB): {r['ms']:.1f} ms/frame (median {r['median']:.1f}), "
            f"{1000 / r['ms']:.1f} frames/s; network {r['net_ms']:.1f} ms, rest {r['ms'] - r['net_ms']:.1f} ms; "
            f"top_k={c.top_k} nms={c.nms_iou} pre_nms={c.pre_nms} rescore={c.rescore}, "
            f"{r['proposals']:.0f} proposals (KiB: model + rescorer)"
        )
    if args.edgeboxes:
        from sonar_proposals.trainer.eval.baselines import make_baseline

        eb = make_baseline("edgeboxes")
        t = time_calls(eb.propose, frames, 1).mean() * 1000
        ratios = ", ".join(f"{label} {t / r['ms']:.1f}x faster" for label, r in results.items())
        print(f"edgeboxes: {t:.1f} ms/frame, {1000 / t:.1f} frames/s; {ratios}")


if __name__ == "__main__":
    main()
