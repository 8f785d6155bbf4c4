"""The worker side: one chunk of one recording -> its two Parquet files.

Each worker process loads the model once (the first chunk it gets) and keeps it; a chunk opens its
recording and reads only its own frames (``FrameSource.read_range``: an ARIS frame by its offset, a
bag's earlier messages undecoded). A frame is proposed exactly as sonar-detect does it (the same
engine, settings and :func:`~sonar_proposals.runtime.detect.coco_proposals` values); a frame that
cannot be read or used is a ``frames`` row with its error. Frames a chunk should have but its
recording no longer yields (a bag that cannot be read further, a recording cut shorter since it was
counted) are error rows too, so every frame of every chunk has exactly one row.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow as pa

from ..runtime.detect import coco_proposals
from ..runtime.engine import Engine
from ..runtime.errors import ImageError, ModelError, SourceError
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


def worker_engine(s: WorkSettings) -> Engine:
    """This process's engine for ``s`` (loaded on first use, then kept)."""
    key = (s.model, s.precision, s.layout)
    with _LOCK:
        engine = _ENGINES.get(key)
        if engine is None:
            engine = Engine(s.model, threads=1, precision=s.precision, layout=s.layout)
            if engine.model_id != s.model_id:
                raise ModelError(f"{s.model}: this worker loads {engine.model_id}, the client {s.model_id}")
            _ENGINES[key] = engine
    return engine


@dataclass
class _Rows:
    recording: str
    model_id: str
    p: dict[str, list] = field(default_factory=lambda: {n: [] for n in PROPOSALS_SCHEMA.names})
    f: dict[str, list] = field(default_factory=lambda: {n: [] for n in FRAMES_SCHEMA.names})
    errors: int = 0
    first_error: str | None = None

    def frame(self, index: int, name: str, stamp_ns: int, size, props, range_bearing, error) -> None:
        f = self.f
        f["recording"].append(self.recording)
        f["frame"].append(index)
        f["name"].append(name)
        f["stamp_ns"].append(stamp_ns)
        f["width"].append(size[0] if size else None)
        f["height"].append(size[1] if size else None)
        f["proposals"].append(len(props))
        f["error"].append(error)
        if error is not None:
            self.errors += 1
            self.first_error = self.first_error or error
        n = len(props)
        if not n:
            return
        p = self.p
        p["recording"] += [self.recording] * n
        p["frame"] += [index] * n
        p["name"] += [name] * n
        p["stamp_ns"] += [stamp_ns] * n
        p["rank"] += range(n)
        for col, values in zip(("x", "y", "w", "h", "score"), zip(*props)):
            p[col] += values
        if range_bearing is None:
            p["range_m"] += [None] * n
            p["bearing_deg"] += [None] * n
        else:
            p["range_m"] += [r for r, _ in range_bearing]
            p["bearing_deg"] += [b for _, b in range_bearing]
        p["model_id"] += [self.model_id] * n

    def tables(self) -> tuple[pa.Table, pa.Table]:
        return pa.table(self.p, schema=PROPOSALS_SCHEMA), pa.table(self.f, schema=FRAMES_SCHEMA)


def _propose(engine: Engine, frame: SourceFrame, cfg: ProposalConfig, rows: _Rows, index: int) -> None:
    error = frame.error
    if frame.image is not None and error is None:
        try:
            props = engine.propose(frame.image, cfg)
        except ImageError as exc:
            error = str(exc)
    stamp = frame.stamp_ns or 0
    if error is not None or frame.image is None:
        rows.frame(index, frame.name, stamp, None, [], None, error or "no image")
        return
    h, w = frame.image.shape
    values, range_bearing = coco_proposals(props.boxes, props.scores, frame.geometry)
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
    try:
        source = open_source(rec, s.topic)
        for frame in source.read_range(chunk.start, chunk.stop):
            _propose(engine, frame, s.proposal, rows, index)
            index += 1
            if frame.fatal:
                why = frame.error
                break
    except SourceError as exc:
        why = str(exc)
    for i in range(index, chunk.stop):
        reason = f"not read: {why}" if why else f"not read: {rec.name} ends before frame {i}"
        rows.frame(i, _missing_name(rec, i), 0, None, [], None, reason)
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
