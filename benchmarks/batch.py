"""sonar-batch's figures: 1 against 2 workers, the batch path's overhead over the engine alone, and a
large archive's peak memory per worker and resume time.

    python benchmarks/batch.py [--frames 600] [--chunk 256] [--turns 10 [--nanny-malloc]]
                               [--big 100000 [--with-val]] [--work DIR]

The archives are made from ``../shared/ref/aris/sample.aris`` (6 real ARIS 1200 frames): one .aris of
``--unit`` frames (the sample's frames repeated, header as recorded) and as many hard links to it as
the archive needs (distinct paths, so distinct recordings to sonar-batch), plus, for ``--big
--with-val``, the watertank val frames as a PNG folder of symbolic links.

1. scaling: ``sonar-batch --workers 1`` and ``--workers 2`` on ``--frames`` frames, in the order 1, 2,
   2, 1 (``--scaling-runs`` pairs; fresh output each time); frames/s from its summary line (timed from the cluster's start to the
   last chunk written), the best of each, and the ratio of each pair (the two runs next to each other)
   with their median.
2. overhead: the engine alone on the same frames in this process (frames read from the .aris and
   proposed, as sonar-detect does, without writing), just before each 1-worker run, against that run's
   rate: the median of those pairs' ratios (this VM's speed drifts by tens of percent between runs, so
   a best against a best would compare different moments), and each pair's. Then ``--turns`` pairs in
   turns on the same chunks, in one process and one worker kept between them (``run_chunk`` on a
   1-worker cluster opened as sonar-batch opens it, against the engine alone here), A B B A ...: the
   median ratio, the scheduling share of a whole run, and the page faults per frame of each side;
   ``--nanny-malloc``: the worker keeps the malloc settings Dask's nanny gives it.
   With it, the time for 1,000 hours of ARIS 3000 recordings (15 Hz) on 20 nodes of 16 cores, on paper:
   the 1-worker rate per core times 320 (and the same for 320x480 frames, the watertank val frames'
   engine rate with the overhead measured here).
3. ``--big N`` (0: skip): one run on N frames with 2 workers, the peak RSS of each worker process and
   of the client (psutil, sampled every 0.2 s), then the same command again (everything finished:
   the resume), its wall time against the first run's.

Every sonar-batch run is the real command (a subprocess); the machine's other load is not controlled,
so run it on idle cores for absolute figures (ratios from one interleaved run stay meaningful).
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import psutil
from sonar_proposals.batch.chunks import run_chunk
from sonar_proposals.batch.cli import prepare
from sonar_proposals.batch.cluster import open_client
from sonar_proposals.batch.config import parse_args
from sonar_proposals.batch.inputs import chunks_of, frame_count, open_source
from sonar_proposals.runtime.engine import Engine
from sonar_proposals.runtime.png import read_png
from sonar_proposals.runtime.sources.aris import FILE_HEADER_SIZE, open_aris
from sonar_proposals.runtime.sources.frames import ArisFrames

SAMPLE = Path("../shared/ref/aris/sample.aris")
DATA = Path("../shared/data/watertank")
HOURS, ARIS3000_HZ, CLUSTER_CORES = 1000, 15, 20 * 16
RATE = re.compile(
    r"this run (\d+) frames, \d+ proposals, ([\d.]+) frames/s, ([\d.]+) ms per frame on the workers"
)


def repeat_aris(src: Path, dst: Path, frames: int) -> Path:
    """An .aris of ``frames`` frames: ``src``'s file header and its frames again and again."""
    with open_aris(src) as f:
        size, count = f.frame_size, len(f)
    data = src.read_bytes()
    body = data[FILE_HEADER_SIZE : FILE_HEADER_SIZE + size * count]
    with open(dst, "wb") as out:
        out.write(data[:FILE_HEADER_SIZE])
        for i in range(frames):
            out.write(body[(i % count) * size : (i % count + 1) * size])
    return dst


def archive(root: Path, frames: int, unit: int, pngs: bool = False) -> tuple[list[str], int]:
    """``root/`` with hard links to one .aris of ``unit`` frames, and (``pngs``) ``root-val/`` with the
    val PNGs: (the INPUTs, frames)."""
    root.mkdir(parents=True)
    base = repeat_aris(SAMPLE, root.parent / f"{root.name}-unit.aris", min(unit, frames))
    total = 0
    for n in range(-(-frames // unit)):  # whole units: the archive is rounded up
        os.link(base, root / f"rec-{n:05d}.aris")
        total += min(unit, frames)
    inputs = [str(root)]
    if pngs and (DATA / "splits" / "val.txt").is_file():
        folder = root.parent / f"{root.name}-val"
        folder.mkdir()
        for name in (DATA / "splits" / "val.txt").read_text().split():
            (folder / f"{name}.png").symlink_to((DATA / "images" / f"{name}.png").resolve())
            total += 1
        inputs.append(str(folder))
    return inputs, total


def sonar_batch(args: list[str], sample_rss: bool = False) -> dict:
    """Run the real command; its wall time, summary rate and (``sample_rss``) peak RSS per process."""
    cmd = [sys.executable, "-m", "sonar_proposals.batch.cli", *args]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    peaks: dict[int, int] = {}
    client = psutil.Process(proc.pid)
    while proc.poll() is None:
        if sample_rss:
            try:
                for p in [client, *client.children(recursive=True)]:
                    peaks[p.pid] = max(peaks.get(p.pid, 0), p.memory_info().rss)
            except psutil.Error:
                pass
        time.sleep(0.2)
    wall = time.perf_counter() - t0
    err = proc.stderr.read() if proc.stderr else ""
    if proc.returncode not in (0, 1):
        raise SystemExit(f"sonar-batch failed ({proc.returncode}):\n{err}")
    m = RATE.search(err)
    client_peak = peaks.pop(proc.pid, 0)
    workers = sorted((v for v in peaks.values() if v > 100 << 20), reverse=True)  # not the resource tracker
    return {
        "wall": wall,
        "frames": int(m.group(1)) if m else 0,
        "rate": float(m.group(2)) if m else 0.0,
        "worker_ms": float(m.group(3)) if m else 0.0,
        "client_mib": client_peak / 2**20,
        "workers_mib": [w / 2**20 for w in workers],
        "summary": err.strip().splitlines()[-1] if err.strip() else "",
    }


def faults() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt


def propose_range(engine: Engine, cfg, rec: Path, start: int, stop: int) -> tuple[float, float]:
    """Frames ``start .. stop - 1`` of ``rec`` read and proposed as sonar-detect does (no writing):
    seconds and page faults per frame."""
    t, before = time.perf_counter(), faults()
    for f in ArisFrames(rec).read_range(start, stop):
        engine.propose(f.image, cfg, f.geometry)
    return (time.perf_counter() - t) / (stop - start), (faults() - before) / (stop - start)


def engine_alone(model: str, rec: Path, frames: int) -> float:
    """Frames/s of one engine reading ``frames`` frames of ``rec`` and proposing (no writing)."""
    engine = Engine(model, threads=1)
    cfg = engine.default_config()
    propose_range(engine, cfg, rec, 0, 2)  # warm
    return 1 / propose_range(engine, cfg, rec, 0, frames)[0]


def engine_alone_png(model: str, frames: int) -> float | None:
    """Frames/s of one engine on the first ``frames`` watertank val frames (320x480), None without them."""
    val = DATA / "splits" / "val.txt"
    if not val.is_file():
        return None
    paths = [DATA / "images" / f"{n}.png" for n in val.read_text().split()[:frames]]
    engine = Engine(model, threads=1)
    cfg = engine.default_config()
    images = [read_png(p) for p in paths]
    engine.propose(images[0], cfg)
    t = time.perf_counter()
    for img in images:
        engine.propose(img, cfg)
    return len(images) / (time.perf_counter() - t)


def counted_chunk(chunk, settings) -> tuple[float, float]:
    """On the worker: ``run_chunk``'s seconds and the page faults it took, per frame."""
    before = faults()
    r = run_chunk(chunk, settings)
    return r.seconds / r.frames, (faults() - before) / r.frames


def keep_nanny_malloc() -> None:
    """On a worker: leave the nanny's malloc settings as they are (``--nanny-malloc``: the cost they have)."""
    import sonar_proposals.batch.chunks as chunks

    chunks.heap_for_frames = lambda: False


def interleaved(
    model: str, folder: str, chunk: int, rounds: int, work: Path, nanny_malloc: bool = False
) -> tuple[list[float], dict]:
    """The batch path's cost per frame over the engine alone's, measured in turns on the same frames: a
    chunk run by ``run_chunk`` on a 1-worker cluster opened as sonar-batch opens it (the worker's own
    time: reading, proposing, rows, Parquet) and the engine alone in this process on that chunk's frames,
    in the order A B B A ... so the machine's drift falls on both; one ratio per pair, and the median
    page faults per frame of each side (a count, not a time: the same on any machine's speed)."""
    cfg = parse_args(
        [folder, "--out", str(work / "out-turns"), "--workers", "1", "--model", model, "--chunk", str(chunk)]
    )
    _, settings, recordings = prepare(cfg)
    chunks = [c for rec in recordings for c in chunks_of(rec, frame_count(open_source(rec, None)), chunk)]
    engine = Engine(model, threads=1)
    pcfg = engine.default_config()

    def alone(c) -> tuple[float, float]:
        return propose_range(engine, pcfg, Path(c.recording.path), c.start, c.stop)

    ratios: list[float] = []
    page_faults: dict[str, list[float]] = {"alone": [], "batch": []}
    with open_client(cfg) as client:
        if nanny_malloc:
            client.run(keep_nanny_malloc)
        client.submit(run_chunk, chunks[0], settings, pure=False).result()  # the worker loads its engine
        alone(chunks[0])
        for i in range(rounds):
            c = chunks[i % len(chunks)]
            t = {}
            for step in ("alone", "batch") if i % 2 == 0 else ("batch", "alone"):
                if step == "alone":
                    t[step], pf = alone(c)
                else:
                    t[step], pf = client.submit(counted_chunk, c, settings, pure=False).result()
                page_faults[step].append(pf)
            ratios.append(t["batch"] / t["alone"])
    return ratios, {k: statistics.median(v) for k, v in page_faults.items()}


def on_paper(rate_per_core: float, what: str) -> None:
    frames = HOURS * ARIS3000_HZ * 3600
    secs = frames / (rate_per_core * CLUSTER_CORES)
    print(
        f"  on paper, {HOURS:,} h of ARIS 3000 at {ARIS3000_HZ} Hz ({frames / 1e6:.0f} M frames) on "
        f"{CLUSTER_CORES} cores at {rate_per_core:.1f} frames/s per core ({what}): {secs / 3600:.1f} h"
    )


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=600, help="frames of the scaling and overhead runs")
    p.add_argument("--chunk", type=int, default=256)
    p.add_argument("--unit", type=int, default=1000, help="frames of the .aris the archives link to")
    p.add_argument("--big", type=int, default=0, help="frames of the large archive (0: skip it)")
    p.add_argument("--with-val", action="store_true", help="--big also gets the watertank val PNGs")
    p.add_argument("--scaling-runs", type=int, default=2, help="runs of each worker count (1, 2, 2, 1, ...)")
    p.add_argument(
        "--turns", type=int, default=10, help="pairs of the in-turns overhead measurement (0: skip)"
    )
    p.add_argument(
        "--nanny-malloc",
        action="store_true",
        help="in turns: the worker keeps the malloc settings Dask's nanny gives it (what batch/chunks.py undoes)",
    )
    p.add_argument("--model", default="fast")
    p.add_argument("--work", help="scratch folder (default: a temporary one, deleted)")
    a = p.parse_args(argv)
    work = Path(a.work) if a.work else Path(tempfile.mkdtemp(prefix="batch-bench-"))
    try:
        folder, n = archive(work / "small", a.frames, a.unit)
        common = ["--model", a.model, "--chunk", str(a.chunk)]
        runs: dict[int, list[dict]] = {1: [], 2: []}
        alone: list[float] = []
        first_aris = next(Path(folder[0]).glob("*.aris"))
        order = [(1, 2) if i % 2 == 0 else (2, 1) for i in range(a.scaling_runs)]
        for i, w in enumerate(w for pair in order for w in pair):
            if w == 1:  # the engine alone just before each 1-worker run, in this process
                alone.append(engine_alone(a.model, first_aris, min(n, a.unit)))
            out = work / f"out-{i}"
            runs[w].append(sonar_batch([*folder, "--out", str(out), "--workers", str(w), *common]))
            shutil.rmtree(out)
        best = {w: max(r["rate"] for r in rs) for w, rs in runs.items()}
        print(
            f"archive: {n} frames ({len(list(Path(folder[0]).glob('*.aris')))} links), chunk {a.chunk}, model {a.model}"
        )
        for w in (1, 2):
            rates = ", ".join(f"{r['rate']:.1f}" for r in runs[w])
            print(f"  {w} worker(s): {best[w]:.1f} frames/s (runs: {rates})")
        pair_ratios = [two["rate"] / one["rate"] for one, two in zip(runs[1], runs[2])]
        print(
            f"  2 workers / 1 worker: {statistics.median(pair_ratios):.2f}x, the median of {len(pair_ratios)} "
            f"pairs run one after the other ({', '.join(f'{x:.2f}' for x in pair_ratios)}); best / best "
            f"{best[2] / best[1]:.2f}x"
        )
        fastest = max(alone)
        pairs = [(x, r["rate"], r["worker_ms"]) for x, r in zip(alone, runs[1])]
        end_to_end = statistics.median(x / rate - 1 for x, rate, _ in pairs)
        on_worker = statistics.median(ms * x / 1000 - 1 for x, _, ms in pairs)
        print(
            f"engine alone (read + propose, one core): {fastest:.1f} frames/s, {1000 / fastest:.2f} ms per frame "
            f"(runs: {', '.join(f'{x:.1f}' for x in alone)})"
        )
        print(
            f"  batch at 1 worker, overhead over the engine alone just before it (median of {len(pairs)} pairs): "
            f"{end_to_end:+.1%} end to end, {on_worker:+.1%} on the worker (read, propose, rows, Parquet)"
        )
        for x, rate, ms in pairs:
            print(
                f"    alone {1000 / x:.2f} ms, batch {1000 / rate:.2f} ms end to end ({x / rate - 1:+.1%}), "
                f"{ms:.2f} ms on the worker ({ms * x / 1000 - 1:+.1%})"
            )
        if a.turns:
            ratios, pf = interleaved(a.model, folder[0], a.chunk, a.turns, work, a.nanny_malloc)
            worker_share = statistics.median(1000 / r["rate"] / r["worker_ms"] for r in runs[1])
            print(
                f"  in turns on the same chunks ({len(ratios)} pairs, worker against engine alone"
                f"{', the nanny malloc settings kept' if a.nanny_malloc else ''}): median "
                f"{statistics.median(ratios) - 1:+.1%} on the worker (pairs {', '.join(f'{x - 1:+.0%}' for x in ratios)}); "
                f"scheduling (a run's end-to-end time over its workers' time) {worker_share - 1:+.1%}; "
                f"overhead {statistics.median(ratios) * worker_share - 1:+.1%}; page faults per frame (median): "
                f"{pf['batch']:.1f} on the worker, {pf['alone']:.1f} alone"
            )
        on_paper(best[1], "the 1-worker batch rate, ARIS 1200 frames")
        png = engine_alone_png(a.model, 50)
        if png is not None:
            scaled = png / (1 + end_to_end)  # the same batch overhead on 320x480 frames
            print(f"engine alone on 320x480 val frames: {png:.1f} frames/s")
            on_paper(scaled, "320x480 frames with the batch overhead measured above")
        if a.big:
            big, nb = archive(work / "big", a.big, a.unit, pngs=a.with_val)
            out = work / "out-big"
            args = [*big, "--out", str(out), "--workers", "2", *common]
            first = sonar_batch(args, sample_rss=True)
            print(
                f"large archive: {nb} frames, 2 workers: {first['wall']:.1f} s, {first['rate']:.1f} frames/s"
            )
            print(
                f"  peak RSS per worker: {', '.join(f'{m:.0f}' for m in first['workers_mib'])} MiB; "
                f"client {first['client_mib']:.0f} MiB"
            )
            print(f"  {first['summary']}")
            again = sonar_batch(args)
            print(
                f"  resume (all finished): {again['wall']:.1f} s = {again['wall'] / first['wall']:.1%} "
                f"of the first run\n  {again['summary']}"
            )
    finally:
        if not a.work:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
