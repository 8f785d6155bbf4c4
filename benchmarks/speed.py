"""Milliseconds per frame of the whole proposal pipeline: several models, top-k, threads and int8, against
EdgeBoxes, all interleaved in one run.

    python benchmarks/speed.py [--model fast --model runs/new/best.onnx] [--frames 20] [--repeats 3]
        [--threads 2] [--ghz 2.0] [--no-edgeboxes] [--data DIR | --synthetic]

Each ``--model`` (a file or a bundled name; default: the bundled model) is timed as
``Engine.propose(frame)`` with its default settings (top-k, NMS, pre-NMS, rescore: ``export-onnx
--default-*``), and also at top-k 300 (``--top-k-alt``), with its int8 variant ``NAME.int8.onnx`` when
one exists beside it, and on ``--threads N`` cores (unpinned; 0 skips it) two ways: as ``sonar-detect
--threads N`` and ``sonar-proposald --threads N`` run, N engines with one thread each answering N
frames at once (runtime/pool.py; a timed call is a stream of :data:`POOL_RUN` x N copies of the frame
and the figure is its time / (POOL_RUN x N), i.e. frames per second, not the time of one frame), and as one engine with N onnxruntime intra-op threads.
One-thread cases run with the main thread pinned to one core; BLAS/OpenMP pools are limited to one
thread. The cases are interleaved frame by frame and each figure is the best of ``--repeats`` passes per
frame, mean over frames, so load from other processes spreads over all of them alike; multi-thread
cases run last in each round and are followed by a pause of :data:`SPIN_PAUSE_S`, so that their
pool's spinning threads are asleep before the next one-thread case (without it the case timed right
after a 2-thread run loses up to a third of its core). Each timed call follows an untimed call of the
same case on the same frame, so every case runs with its own data in the caches, as an engine does in
a stream of frames, whatever case ran before it (timed cold, the two-engine case after EdgeBoxes ran
20% slower than after another engine). ``--numpy-nms`` adds the first model with the
numpy NMS of runtime/boxes.py instead of the engine's onnxruntime kernel (runtime/suppress.py): the
engine as it was before that kernel. Each model's kernels (precision and layout: runtime/loader.py, a
trial at load) are printed with it. "network" is the
onnxruntime run alone, "rest" the difference (validation, candidate selection, NMS, the rescorer).
MACs per frame are counted from the ONNX graph for the working frame size (export/macs.py); the share
of the core's peak is network MACs / network time / peak (runtime/cpu.py, whose assumptions are printed).
Frames: the first ``--frames`` of ``splits/val.txt`` of the watertank data, or synthetic frames
(runtime/synth.py) with ``--synthetic`` or where no data folder is found.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from bench_data import add_data_flags, data_root, samples, synthetic  # noqa: E402
from sonar_proposals.runtime import argtypes  # noqa: E402
from sonar_proposals.runtime.boxes import nms  # noqa: E402
from sonar_proposals.runtime.cpu import FP32_MACS_PER_CYCLE, INT8_MACS_PER_CYCLE, read_cpuinfo  # noqa: E402
from sonar_proposals.runtime.engine import Engine  # noqa: E402
from sonar_proposals.runtime.errors import SonarRuntimeError, first_line  # noqa: E402
from sonar_proposals.runtime.loader import int8_variant, resolve_model_path  # noqa: E402
from sonar_proposals.runtime.pool import EnginePool  # noqa: E402

SPIN_PAUSE_S = 0.02
POOL_RUN = 4  # frames per worker in one timed call of the N-engine case (a short stream: the workers
# wait for each other only at its end)
ALL_CORES = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else set()
ONE_CORE = {min(ALL_CORES)} if ALL_CORES else set()


def set_cores(cores: set[int]) -> None:
    """Pin the calling thread (onnxruntime's intra-op pool inherits it when a session is made)."""
    if cores:
        os.sched_setaffinity(0, cores)


@dataclass
class Case:
    label: str
    fn: object  # frame -> anything
    net: object | None = None  # frame -> the network run alone
    cores: set = field(default_factory=lambda: ONE_CORE)
    per_call: int = 1  # frames one call of fn answers (the engine-pool case: one per worker)
    total: np.ndarray | None = None
    net_s: np.ndarray | None = None

    def ms(self) -> float:
        """Milliseconds per frame: per call divided by the frames a call answers."""
        return float(self.total.mean() * 1000 / self.per_call)

    def net_ms(self) -> float:
        return float(self.net_s.mean() * 1000) if self.net_s is not None else float("nan")


def run_interleaved(cases: list[Case], frames, repeats: int) -> None:
    """Best of ``repeats`` per frame for each case, the cases taking turns frame by frame; each timed call
    follows an untimed one of the same case on the same frame."""
    for c in cases:
        c.total = np.full(len(frames), np.inf)
        c.net_s = None if c.net is None else np.full(len(frames), np.inf)
        set_cores(c.cores)
        c.fn(frames[0])  # warm-up
        if c.net is not None:
            c.net(frames[0])
    order = sorted(cases, key=lambda c: c.cores is ALL_CORES and len(ALL_CORES) > 1)  # multi-core last
    for _ in range(repeats):
        for i, f in enumerate(frames):
            for c in order:
                set_cores(c.cores)
                c.fn(f)  # untimed: the case's own data in the caches, as in a stream of frames
                t = time.perf_counter()
                c.fn(f)
                c.total[i] = min(c.total[i], time.perf_counter() - t)
                if c.net is not None:
                    t = time.perf_counter()
                    c.net(f)
                    c.net_s[i] = min(c.net_s[i], time.perf_counter() - t)
                if c.cores is not ONE_CORE:
                    time.sleep(SPIN_PAUSE_S)  # let the pool's spinning threads go to sleep
    set_cores(ONE_CORE)


def model_cases(name: str, path: Path, args, frame_shape) -> tuple[list[Case], dict]:
    """The cases of one model and what to print about it (file size, settings, MACs)."""
    set_cores(ONE_CORE)
    e1 = Engine(path, threads=1, precision="fp32")
    cfg = e1.default_config(top_k=args.top_k, pre_nms=args.pre_nms, rescore=args.rescore)
    cfg_alt = e1.default_config(top_k=args.top_k_alt, pre_nms=args.pre_nms, rescore=args.rescore)
    propose = e1.propose
    cases = [
        Case(f"{name} fp32", lambda f: propose(f, cfg), lambda f: e1._run(f, cfg)),
        Case(f"{name} fp32 top-{cfg_alt.top_k}", lambda f: propose(f, cfg_alt)),
    ]
    if args.numpy_nms and name == args.model_names[0]:
        en = Engine(path, threads=1, precision="fp32", layout=e1.info.layout)
        en.suppress = nms  # the numpy NMS, as the engine ran before runtime/suppress.py
        cases.append(Case(f"{name} fp32 numpy-nms", lambda f: en.propose(f, cfg)))
    if int8_variant(path).is_file():
        e8 = Engine(path, threads=1, precision="int8")
        cases.append(Case(f"{name} int8", lambda f: e8.propose(f, cfg), lambda f: e8._run(f, cfg)))
    if args.threads > 1 and len(ALL_CORES) > 1:
        n = args.threads
        pool = EnginePool(path, workers=n, precision="fp32", layout=e1.info.layout)
        cases.append(
            Case(
                f"{name} fp32 {n} threads",
                lambda f: list(pool.map(lambda e, x: e.propose(x, cfg), [f] * (POOL_RUN * n))),
                cores=ALL_CORES,
                per_call=POOL_RUN * n,
            )
        )
        set_cores(ALL_CORES)  # the intra-op pool's threads inherit all cores
        et = Engine(path, threads=n, precision="fp32", layout=e1.info.layout)
        set_cores(ONE_CORE)
        cases.append(
            Case(
                f"{name} fp32 1 engine {n} intra-op threads",
                lambda f: et.propose(f, cfg),
                lambda f: et._run(f, cfg),
                cores=ALL_CORES,
            )
        )
    h, w = e1.working(np.zeros(frame_shape, np.uint8), cfg)[0].shape
    info = {"path": path, "cfg": cfg, "kib": path.stat().st_size / 1024, "wh": (w, h), "macs": None}
    info["kernels"] = f"{e1.info.precision} {e1.info.layout}"
    if e1.info.rescorer is not None and e1.second is not None:
        info["kib"] += e1.info.rescorer.stat().st_size / 1024
    try:
        from sonar_proposals.export.macs import count_macs

        info["macs"] = sum(count_macs(path, h, w).values())
    except ImportError as exc:  # onnx is in the train extra only
        print(f"{name}: MACs not counted ({exc})")
    info["n"] = np.mean([len(e1.propose(f, cfg)) for f in args.frames_list[:3]])
    return cases, info


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--model", action="append", default=[], help="ONNX model or bundled name (repeatable; default fast)"
    )
    add_data_flags(ap)
    ap.add_argument("--frames", type=argtypes.positive_int, default=20, help="val frames timed (default 20)")
    ap.add_argument(
        "--repeats", type=argtypes.positive_int, default=3, help="passes per frame, the best kept (default 3)"
    )
    ap.add_argument(
        "--no-edgeboxes", dest="edgeboxes", action="store_false", help="do not time EdgeBoxes (needs OpenCV)"
    )
    ap.add_argument(
        "--top-k", type=argtypes.top_k, default=None, help="proposals per frame (default: the model's)"
    )
    ap.add_argument(
        "--top-k-alt", type=argtypes.top_k, default=300, help="the second top-k timed (default 300)"
    )
    ap.add_argument(
        "--pre-nms", type=int, default=None, help="candidates entering NMS (default: the model's)"
    )
    ap.add_argument("--rescore", type=int, default=None, help="proposals re-ranked (default: the model's)")
    ap.add_argument(
        "--threads",
        type=argtypes.non_negative_int,
        default=2,
        help="cores of the multi-core cases (0: skip them)",
    )
    ap.add_argument(
        "--ghz", type=argtypes.positive_float, default=None, help="core clock for the peak (default: cpu MHz)"
    )
    ap.add_argument("--numpy-nms", action="store_true", help="also time the first model with the numpy NMS")
    args = ap.parse_args(argv)
    models = [(m, resolve_model_path(m)) for m in (args.model or ["fast"])]
    set_cores(ONE_CORE)
    root = data_root(args)
    if root is None:
        source, frames = "synthetic", [x.image for x in synthetic(args.frames)]
    else:
        source, frames = f"{root} (val)", [x.image for x in samples(root, "val", args.frames)]
    args.frames_list = frames
    args.model_names = [m for m, _ in models]
    cpu = read_cpuinfo()
    h, w = frames[0].shape
    print(
        f"{len(frames)} frames {w}x{h} from {source}; 1-thread cases pinned to CPU {min(ONE_CORE or {0})}"
        + (f", {args.threads}-thread cases on CPUs {sorted(ALL_CORES)}" if args.threads > 1 else "")
        + f"; best of {args.repeats} passes per frame, cases interleaved frame by frame"
    )
    ghz = args.ghz if args.ghz is not None else (cpu.mhz / 1000 if cpu.mhz else None)
    peak = cpu.peak_macs(ghz)
    peak8 = cpu.peak_macs(ghz, int8=True)
    print(
        f"CPU {cpu.model or '?'}: {cpu.simd} ({FP32_MACS_PER_CYCLE[cpu.simd]} fp32 MAC/cycle: lanes x 2 FMA "
        f"ports assumed), int8 dot product {cpu.int8_dot or 'none'}"
        + (f" ({INT8_MACS_PER_CYCLE[cpu.int8_dot]} int8 MAC/cycle)" if cpu.int8_dot else "")
        + f"; clock {f'{ghz:.2f}' if ghz else '?'} GHz ({'--ghz' if args.ghz else 'cpu MHz line'}); "
        f"peak {peak / 1e9 if peak else float('nan'):.1f} GMAC/s fp32"
        + (f", {peak8 / 1e9:.1f} GMAC/s int8" if peak8 else "")
    )
    cases, infos = [], {}
    for name, path in models:
        c, infos[name] = model_cases(name, path, args, frames[0].shape)
        cases += c
    if args.edgeboxes:
        from sonar_proposals.trainer.eval.baselines import make_baseline

        eb = make_baseline("edgeboxes")
        cases.append(Case("edgeboxes", eb.propose))
    run_interleaved(cases, frames, args.repeats)
    by = {c.label: c for c in cases}
    eb_ms = by["edgeboxes"].ms() if args.edgeboxes else None
    first_ms = cases[0].ms()
    for name, info in infos.items():
        c, ww = info["cfg"], info["wh"]
        macs = info["macs"]
        print(
            f"\n{name}: {info['path']} ({info['kib']:.0f} KiB model + rescorer), working frame {ww[0]}x{ww[1]}, "
            f"top_k={c.top_k} nms={c.nms_iou} pre_nms={c.pre_nms} rescore={c.rescore}, "
            f"{info['n']:.0f} proposals; kernels {info['kernels']}; "
            + (f"{macs / 1e9:.3f} GMAC per frame (network)" if macs else "MACs not counted")
        )
        for case in cases:
            if not case.label.startswith(f"{name} "):
                continue
            ms = case.ms()
            parts = [f"  {case.label[len(name) + 1 :]}: {ms:.1f} ms/frame, {1000 / ms:.1f} frames/s"]
            if case.net is not None:
                net = case.net_ms()
                parts.append(f"network {net:.1f} ms, rest {ms - net:.1f} ms")
                pk = peak8 if case.label.endswith("int8") else peak
                if macs and pk:
                    threads = args.threads if case.cores is ALL_CORES else 1  # the intra-op case
                    parts.append(
                        f"{macs / (net / 1000) / 1e9:.1f} GMAC/s = {macs / (net / 1000) / (pk * threads):.0%} of peak"
                    )
            if eb_ms:
                parts.append(f"{eb_ms / ms:.1f}x EdgeBoxes")
            parts.append(f"{first_ms / ms:.2f}x {cases[0].label}")
            print("; ".join(parts))
        base = by[f"{name} fp32"].ms()
        alt = [x for x in cases if x.label.startswith(f"{name} fp32 top-")]
        ratios = (
            [f"top-{args.top_k_alt} takes {alt[0].ms() / base:.2f}x the top-{c.top_k} time"] if alt else []
        )
        n = args.threads
        for label, what in (
            (f"{n} threads", f"{n} threads ({n} engines)"),
            (f"1 engine {n} intra-op threads", f"1 engine with {n} intra-op threads"),
        ):
            thr = by.get(f"{name} fp32 {label}")
            if thr is not None:
                ratios.append(f"{what} {base / thr.ms():.2f}x the frames/s of 1")
        print("  " + "; ".join(ratios))
    if eb_ms:
        print(f"\nedgeboxes: {eb_ms:.1f} ms/frame, {1000 / eb_ms:.1f} frames/s")


if __name__ == "__main__":
    try:
        main()
    except SonarRuntimeError as exc:  # a missing or invalid model: one line
        print(f"error: {first_line(exc)}", file=sys.stderr)
        sys.exit(2)
