"""``sonar-batch INPUT... --out DIR``: proposals for every frame of many recordings, as Parquet.

    sonar-batch /data/survey-2026 --out results --topic /sonar/image          # a local cluster, all cores
    sonar-batch /data/survey-2026 --out results --scheduler tcp://head:8786   # an existing Dask cluster

Before anything is sent: every INPUT is expanded (inputs.py), the model loaded and the settings
checked against ``DIR/batch.json`` (a missing input, a model that does not load, a bag without
--topic, other settings without --force: one line, exit 2). Then every recording is opened and cut
into chunks; finished chunks are skipped (a second run recomputes nothing); the others run on the
cluster with a progress bar. Exit 0: every frame was proposed; 1: some frames, chunks or recordings
failed (the one-line summary says how many; their errors are in the frames dataset); 130: interrupted
(SIGINT or SIGTERM; the chunks written so far are whole, run the same command again to go on).
"""

from __future__ import annotations

import hashlib
import signal
import sys
import time
from dataclasses import asdict
from pathlib import Path

from ..runtime.engine import Engine
from ..runtime.errors import SonarRuntimeError, SourceError
from ..runtime.loader import bundled_models, resolve_model_path
from .chunks import ChunkResult, WorkSettings
from .cluster import dashboard, open_client, run_chunks
from .config import BatchConfig, parse_args
from .errors import BatchError
from .inputs import Chunk, chunks_of, expand_inputs, frame_count, open_source
from .progress import Progress
from .store import SETTINGS_FORMAT, Store

PROG = "sonar-batch"


def say(msg: str) -> None:
    print(f"{PROG}: {msg}", file=sys.stderr, flush=True)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _worker_model(model: str | None) -> str | None:
    """The model as workers should load it: a bundled model by name (their own install's file),
    anything else by absolute path."""
    path = resolve_model_path(model)
    for name, p in bundled_models().items():
        if p == path:
            return name
    return str(path.absolute())


def prepare(cfg: BatchConfig) -> tuple[Store, WorkSettings, list]:
    """Everything checked before work is sent (BatchError / SonarRuntimeError: exit 2)."""
    recordings = expand_inputs(cfg.inputs, cfg.topic)
    model = _worker_model(cfg.model)
    engine = Engine(model, threads=1, precision=cfg.precision)
    pcfg = engine.default_config(
        top_k=cfg.top_k,
        threshold=cfg.threshold,
        nms_iou=cfg.nms,
        rescore=cfg.rescore,
        max_side=cfg.max_side,
        min_side=cfg.min_side,
    )
    settings = {
        "format": SETTINGS_FORMAT,
        "model_id": engine.model_id,
        "model_sha256": _sha256(engine.info.path),
        "proposal": asdict(pcfg),
        "chunk": cfg.chunk,
        "topic": cfg.topic,
    }
    store = Store(Path(cfg.out).absolute())
    store.check_settings(settings, cfg.force)
    work = WorkSettings(
        model, engine.info.precision, engine.info.layout, engine.model_id, pcfg, cfg.topic, str(store.out)
    )
    return store, work, recordings


def plan(store: Store, cfg: BatchConfig, recordings: list) -> tuple[list[Chunk], list[Chunk], int]:
    """(chunks to run, finished chunks, recordings that cannot be opened: each written as a row)."""
    todo: list[Chunk] = []
    finished: list[Chunk] = []
    unopened = 0
    for rec in recordings:
        try:
            frames = frame_count(open_source(rec, cfg.topic))
        except SourceError as exc:
            say(f"{exc}")
            store.write_unopened(rec.name, rec.stem, str(exc))
            unopened += 1
            continue
        store.clear_unopened(rec.name)
        done = store.finished(rec.name)
        for c in chunks_of(rec, frames, cfg.chunk):
            (finished if c.start in done else todo).append(c)
    return todo, finished, unopened


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def run(cfg: BatchConfig) -> int:
    t0 = time.perf_counter()
    try:
        store, work, recordings = prepare(cfg)
    except (BatchError, SonarRuntimeError) as exc:
        say(f"error: {exc}")
        return 2
    store.remove_temporaries()
    todo, finished, unopened = plan(store, cfg, recordings)
    total = sum(c.stop - c.start for c in todo + finished)
    say(
        f"{len(recordings)} recordings, {total} frames in {len(todo) + len(finished)} chunks of {cfg.chunk}: "
        f"{len(todo)} to run, {len(finished)} skipped (finished before) ({work.model_id})"
    )
    counts = {"frames": 0, "errors": 0, "failed": 0, "proposals": 0, "connected": 0, "seconds": 0.0}
    previous = signal.signal(signal.SIGTERM, _interrupt)
    t_run = time.perf_counter()  # from the cluster's being ready
    try:
        if todo:
            with open_client(cfg) as client:
                counts["connected"] = 1
                link = dashboard(client)
                if link:
                    say(f"dashboard {link}")
                bar = Progress(total, total - sum(c.stop - c.start for c in todo))
                t_run = time.perf_counter()

                def on_result(r: ChunkResult) -> None:
                    counts["frames"] += r.frames
                    counts["errors"] += r.errors
                    counts["proposals"] += r.proposals
                    counts["seconds"] += r.seconds
                    if r.first_error:
                        more = f" (+{r.errors - 1} more frames of this chunk)" if r.errors > 1 else ""
                        say(f"{r.first_error}{more}")
                    bar.add(r.frames)

                def on_failure(c: Chunk, why: str) -> None:
                    counts["failed"] += 1
                    say(f"{c.recording.name} frames {c.start}..{c.stop - 1}: failed: {why}")

                try:
                    run_chunks(client, todo, work, on_result, on_failure)
                finally:
                    bar.close()
    except KeyboardInterrupt:
        say(f"interrupted: {counts['frames']} frames written this run; the same command goes on from there")
        return 130
    except BatchError as exc:
        if not counts["connected"]:  # no cluster: nothing was sent
            say(f"error: {exc}")
            return 2
        say(f"error: {exc}; {counts['frames']} frames written this run, the same command goes on from there")
        return 1
    finally:
        signal.signal(signal.SIGTERM, previous)
    secs = time.perf_counter() - t_run
    before = sum(store.chunk_errors(c.recording.name, c.start) for c in finished)
    errors = counts["errors"] + before
    n = counts["frames"]
    rate = n / secs if n and secs > 0 else 0.0
    worker_ms = 1000 * counts["seconds"] / n if n else 0.0
    say(
        f"{total} frames, {errors} failed ({before} in skipped chunks), {counts['failed']} chunks failed, "
        f"{unopened} recordings unreadable; this run {n} frames, {counts['proposals']} proposals, "
        f"{rate:.1f} frames/s, {worker_ms:.1f} ms per frame on the workers, "
        f"{time.perf_counter() - t0:.1f} s in all; results in {store.out}"
    )
    return 1 if errors or counts["failed"] or unopened else 0


def main(argv=None) -> int:
    return run(parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
