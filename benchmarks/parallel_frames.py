"""Frames per second of one engine against two engines working at once, in threads and in processes.

    python benchmarks/parallel_frames.py [--model fast] [--frames 40] [--repeats 3] [--data DIR | --synthetic]

One onnxruntime session with two intra-op threads gains little on a narrow network (benchmarks/speed.py
``--threads 2``); this measures the other way a computer with two cores can use them: two frames in
flight (one per sonar, say), each engine on one thread. Cases, each the best of ``--repeats``: one
engine doing all frames; two engines in two Python threads of one process, each half the frames; the
same through runtime/pool.py (``EnginePool`` with two workers, frames handed out in order as
``sonar-detect --threads 2`` does); two processes, each an engine doing half the frames (after a
barrier, so the loads are not timed). Prints frames/s per case and its ratio to one engine. Frames: the
first ``--frames`` of the watertank data's ``splits/val.txt``, or synthetic frames (runtime/synth.py)
with ``--synthetic`` or where no data folder is found.
"""

import argparse
import multiprocessing as mp
import sys
import threading
import time

from bench_data import add_data_flags, data_root, samples, synthetic
from sonar_proposals.runtime import argtypes
from sonar_proposals.runtime.engine import Engine
from sonar_proposals.runtime.errors import SonarRuntimeError, first_line
from sonar_proposals.runtime.pool import EnginePool

CASES = (
    "one engine",
    "two engines, two threads",
    "EnginePool, 2 workers (--threads 2)",
    "two engines, two processes",
)


def run_all(engine, fs) -> None:
    cfg = engine.default_config()
    for f in fs:
        engine.propose(f, cfg)


def one(model: str, fs) -> float:
    e = Engine(model, threads=1)
    run_all(e, fs[:2])  # warm
    t = time.perf_counter()
    run_all(e, fs)
    return len(fs) / (time.perf_counter() - t)


def two_threads(model: str, fs) -> float:
    es = [Engine(model, threads=1) for _ in range(2)]
    for e in es:
        run_all(e, fs[:2])
    halves = [fs[0::2], fs[1::2]]
    ts = [threading.Thread(target=run_all, args=(e, h)) for e, h in zip(es, halves)]
    t = time.perf_counter()
    for th in ts:
        th.start()
    for th in ts:
        th.join()
    return len(fs) / (time.perf_counter() - t)


def pool_threads(model: str, fs) -> float:
    """``--threads 2`` of sonar-detect and sonar-proposald: runtime/pool.py's EnginePool over the stream."""
    with EnginePool(model, workers=2) as pool:
        cfg = pool.engine.default_config()
        list(pool.map(lambda e, f: e.propose(f, cfg), fs[:4]))  # warm both
        t = time.perf_counter()
        for _ in pool.map(lambda e, f: e.propose(f, cfg), fs):
            pass
        return len(fs) / (time.perf_counter() - t)


def _proc(model, fs, barrier, out):
    e = Engine(model, threads=1)
    run_all(e, fs[:2])
    barrier.wait()
    t = time.perf_counter()
    run_all(e, fs)
    out.put((t, time.perf_counter()))


def two_processes(model: str, fs) -> float:
    ctx = mp.get_context("spawn")
    barrier, out = ctx.Barrier(2), ctx.Queue()
    ps = [ctx.Process(target=_proc, args=(model, h, barrier, out)) for h in (fs[0::2], fs[1::2])]
    for p in ps:
        p.start()
    spans = [out.get() for _ in ps]
    for p in ps:
        p.join()
    return len(fs) / (max(b for _, b in spans) - min(a for a, _ in spans))


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", default="fast", help="ONNX file or bundled model name (default fast)")
    p.add_argument("--frames", type=argtypes.positive_int, default=40, help="frames per case (default 40)")
    p.add_argument(
        "--repeats", type=argtypes.positive_int, default=3, help="runs per case, the best kept (default 3)"
    )
    add_data_flags(p)
    a = p.parse_args(argv)
    root = data_root(a)
    if root is None:
        source, fs = "synthetic", [x.image for x in synthetic(a.frames)]
    else:
        source, fs = "val", [x.image for x in samples(root, "val", a.frames)]
    h, w = fs[0].shape
    print(
        f"{a.model}: {len(fs)} {source} frames {w}x{h}, one onnxruntime thread per engine, best of {a.repeats}"
    )
    base = None
    for name, fn in zip(CASES, (one, two_threads, pool_threads, two_processes)):
        fps = max(fn(a.model, fs) for _ in range(a.repeats))
        base = base or fps
        print(f"  {name}: {fps:.1f} frames/s ({fps / base:.2f}x)")


if __name__ == "__main__":
    try:
        main()
    except SonarRuntimeError as exc:  # a missing or invalid model: one line
        print(f"error: {first_line(exc)}", file=sys.stderr)
        sys.exit(2)
