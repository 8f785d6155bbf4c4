"""The worker side: one chunk of one recording -> its two Parquet files.

Each worker process loads the model once (the first chunk it gets) and keeps it; a chunk opens its
recording and reads only its own frames (``FrameSource.read_range``: an ARIS frame by its offset, a
bag's earlier messages undecoded). A frame is proposed exactly as sonar-detect does it (the same
engine, settings and :func:`~sonar_proposals.runtime.detect.coco_values`); a frame that
cannot be read or used is a ``frames`` row with its error. Frames a chunk should have but its
recording no longer yields (a bag that cannot be read further, a recording cut shorter since it was
counted) are error rows too, so every frame of every chunk has exactly one row. A model whose
intensity normalisation takes a stream's statistics (runtime/normalize.py) gets the recording's: a
chunk first reads the frames before it that its stream's window holds and gives the stream their
statistics (``Engine.observe``: what proposing them would give it, without the network), so its
proposals are those of the recording read from its start, however it is cut into chunks.
"""

from __future__ import annotations

import ctypes
import platform
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa

from ..runtime.detect import coco_values
from ..runtime.engine import Engine
from ..runtime.errors import ImageError, ModelError, SourceError
from ..runtime.normalize import Stream
from ..runtime.sources.frames import SourceFrame
from ..runtime.stages import ProposalConfig
from .inputs import Chunk, Recording, open_source, png_paths
from .store import FRAMES_SCHEMA, PROPOSALS_SCHEMA, Store


@dataclass(frozen=True)
class WorkSettings:
    """What every chunk needs besides its frames (sent with each task; small)."""

    model: str | None  # as resolved on the client: a path, or None for the bundled default
    precision: str  # the variant the client's load chose (fp32 / int8): every worker runs the same
    layout: str
    model_id: str  # a worker whose load gives another id refuses to work (another model file)
    proposal: ProposalConfig
    topic: str | None
    out: str


@dataclass(frozen=True)
class ChunkResult:
    recording: str
    start: int
    frames: int
    errors: int
    proposals: int
    first_error: str | None
    seconds: float  # reading, proposing and writing (the worker's own time, the model's load not counted)


_ENGINES: dict[tuple, Engine] = {}
_LOCK = threading.Lock()

# Dask's nanny starts each worker with MALLOC_TRIM_THRESHOLD_=65536 (distributed.nanny.pre-spawn-environ),
# and setting any of glibc's thresholds also fixes its mmap threshold at 128 KiB: every frame-sized array
# is then a fresh mmap, its pages faulted in and zeroed, and a frame costs the engine 1.6x its time
# (benchmarks/batch.py). A worker sets both thresholds back to sizes above a frame's arrays once, before its
# first frame. What the heap keeps is bounded by TRIM_THRESHOLD above the worker's peak use.
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc's malloc.h
MMAP_THRESHOLD = 32 << 20  # the largest glibc's own adjustment reaches on 64-bit
TRIM_THRESHOLD = 64 << 20


def heap_for_frames() -> bool:
    """Let glibc serve frame-sized arrays from its heap again (True where it took the settings; other C
    libraries have no such thresholds)."""
    if platform.libc_ver()[0] != "glibc":
        return False
    mallopt = ctypes.CDLL(None).mallopt
    return bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD))


def worker_engine(s: WorkSettings) -> Engine:
    """This process's engine for ``s`` (loaded on first use, then kept)."""
    key = (s.model, s.precision, s.layout)
    with _LOCK:
        engine = _ENGINES.get(key)
        if engine is None:
            heap_for_frames()
            engine = Engine(s.model, threads=1, precision=s.precision, layout=s.layout)
            if engine.model_id != s.model_id:
                raise ModelError(f"{s.model}: this worker loads {engine.model_id}, the client {s.model_id}")
            _ENGINES[key] = engine
    return engine


@dataclass
class _Rows:
    """A chunk's rows: the frames' column by column, the proposals' a frame's arrays at a time (their
    recording, frame, name and stamp are the frame's, repeated in :meth:`tables`)."""

    recording: str
    model_id: str
    f: dict[str, list] = field(default_factory=lambda: {n: [] for n in FRAMES_SCHEMA.names})
    values: list[np.ndarray] = field(default_factory=list)  # (n, 5) x, y, w, h, score
    range_bearing: list[np.ndarray] = field(default_factory=list)  # (n, 2), NaN without geometry
    errors: int = 0
    first_error: str | None = None

    def frame(self, index: int, name: str, stamp_ns: int, size, values, range_bearing, error) -> None:
        f = self.f
        n = 0 if values is None else len(values)
        f["recording"].append(self.recording)
        f["frame"].append(index)
        f["name"].append(name)
        f["stamp_ns"].append(stamp_ns)
        f["width"].append(size[0] if size else None)
        f["height"].append(size[1] if size else None)
        f["proposals"].append(n)
        f["error"].append(error)
        if error is not None:
            self.errors += 1
            self.first_error = self.first_error or error
        if n:
            self.values.append(values)
            self.range_bearing.append(np.full((n, 2), np.nan) if range_bearing is None else range_bearing)

    def tables(self) -> tuple[pa.Table, pa.Table]:
        frames = pa.table(self.f, schema=FRAMES_SCHEMA)
        counts = np.asarray(self.f["proposals"], np.int64)
        n = int(counts.sum())
        of = pa.array(np.repeat(np.arange(len(counts)), counts))  # each proposal's frame row
        v = np.concatenate(self.values) if n else np.zeros((0, 5))
        rb = np.concatenate(self.range_bearing) if n else np.zeros((0, 2))
        unknown = np.isnan(rb[:, 0])
        columns = {
            **{c: frames.column(c).take(of) for c in ("recording", "frame", "name", "stamp_ns")},
            "rank": pa.array((np.arange(n) - np.repeat(np.cumsum(counts) - counts, counts)).astype(np.int32)),
            **{c: pa.array(v[:, i].astype(np.float32)) for i, c in enumerate(("x", "y", "w", "h", "score"))},
            "range_m": pa.array(rb[:, 0].astype(np.float32), mask=unknown),
            "bearing_deg": pa.array(rb[:, 1].astype(np.float32), mask=unknown),
            "model_id": pa.array([self.model_id] * n, pa.string()),
        }
        proposals = pa.table([columns[c] for c in PROPOSALS_SCHEMA.names], schema=PROPOSALS_SCHEMA)
        return proposals, frames


def _observe(engine: Engine, frame: SourceFrame, cfg: ProposalConfig, stream: Stream) -> None:
    """A frame before the chunk: its statistics given to ``stream`` as proposing it would give them
    (``Engine.observe``); one that cannot be used gives none, as it would when proposed."""
    if frame.image is not None and frame.error is None:
        try:
            engine.observe(frame.image, cfg, frame.geometry, stream=stream)
        except ImageError:
            pass  # its row, with the error, is the chunk's that holds it


def _propose(
    engine: Engine, frame: SourceFrame, cfg: ProposalConfig, rows: _Rows, index: int, stream: Stream
) -> None:
    """One frame's rows."""
    error = frame.error
    if frame.image is not None and error is None:
        try:
            props = engine.propose(frame.image, cfg, frame.geometry, stream=stream)
        except ImageError as exc:
            error = str(exc)
    stamp = frame.stamp_ns or 0
    if error is not None or frame.image is None:
        rows.frame(index, frame.name, stamp, None, None, None, error or "no image")
        return
    h, w = frame.image.shape
    values, range_bearing = coco_values(props.boxes, props.scores, frame.geometry)
    rows.frame(index, frame.name, stamp, (w, h), values, range_bearing, None)


def _missing_name(rec: Recording, index: int) -> str:
    if rec.kind == "png":
        paths = png_paths(rec.path)
        return paths[index].stem if index < len(paths) else f"{Path(rec.path).name}#{index}"
    return f"{rec.stem}#{index}"


def run_chunk(chunk: Chunk, s: WorkSettings) -> ChunkResult:
    """Propose every frame of ``chunk`` and write its two files (the task a worker runs)."""
    engine = worker_engine(s)
    t0 = time.perf_counter()  # the model's load (once per worker) not counted
    rec = chunk.recording
    rows = _Rows(rec.name, engine.model_id)
    index, why = chunk.start, None
    stream = engine.stream()  # the recording's intensity stream: as the frames before the chunk left it
    first = max(0, chunk.start - (stream.frames - 1))
    try:
        source = open_source(rec, s.topic)
        for i, frame in enumerate(source.read_range(first, chunk.stop), first):
            if i < chunk.start:
                _observe(engine, frame, s.proposal, stream)
                if frame.fatal:
                    why = frame.error
                    break
                continue
            _propose(engine, frame, s.proposal, rows, index, stream)
            index += 1
            if frame.fatal:
                why = frame.error
                break
    except SourceError as exc:
        why = str(exc)
    for i in range(index, chunk.stop):
        reason = f"not read: {why}" if why else f"not read: {rec.name} ends before frame {i}"
        rows.frame(i, _missing_name(rec, i), 0, None, None, None, reason)
    proposals, frames = rows.tables()
    Store(s.out).write_chunk(rec.name, chunk.start, proposals, frames)
    return ChunkResult(
        rec.name,
        chunk.start,
        chunk.stop - chunk.start,
        rows.errors,
        proposals.num_rows,
        rows.first_error,
        time.perf_counter() - t0,
    )
