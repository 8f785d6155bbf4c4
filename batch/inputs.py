"""INPUTs -> recordings -> chunks: what ``sonar-batch`` will read, found before any work is sent.

An INPUT is an ``.aris`` file, a ROS bag (a ROS 1 ``.bag``, a ROS 2 bag folder with its
``metadata.yaml``, or a ``.db3`` / ``.mcap`` file alone), or a folder: its own ``*.png`` files are one
recording (frames in name order), and the ``.aris`` files and bags anywhere below it are recordings
too, in sorted order (symbolic links followed, each real folder once). A recording's name is its path
as given or found (``INPUT/sub/file.aris``); the same file reached twice is read once.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from ..runtime.sources.bag import bag_stem
from ..runtime.sources.frames import ArisFrames, BagFrames, FrameSource, PngFrames
from .errors import InputError

RECORDING_SUFFIXES = {".aris": "aris", ".bag": "bag", ".db3": "bag", ".mcap": "bag"}
BAG_METADATA = "metadata.yaml"


@dataclass(frozen=True)
class Recording:
    """One recording: ``name`` as given or found, ``path`` the absolute path a worker opens, ``kind``
    ``aris``, ``bag`` or ``png`` (a folder's PNG files)."""

    name: str
    path: str
    kind: str

    @property
    def stem(self) -> str:
        """What its frames are named after (as sonar-detect names them)."""
        return Path(self.path).stem if self.kind == "aris" else bag_stem(self.path)


@dataclass(frozen=True)
class Chunk:
    """Frames ``start .. stop - 1`` of ``recording``: one task, one Parquet file per dataset."""

    recording: Recording
    start: int
    stop: int


def _recording(name: str, path: Path, kind: str) -> Recording:
    return Recording(name, str(path.absolute()), kind)


def _walk(name: str, folder: Path, seen: set[str]) -> Iterator[Recording]:
    real = os.path.realpath(folder)
    if real in seen:
        return
    seen.add(real)
    try:
        entries = sorted(os.scandir(folder), key=lambda e: e.name)
    except OSError as exc:
        raise InputError(f"{name}: cannot list the folder ({exc.strerror or exc})") from None
    for e in entries:
        sub, path = os.path.join(name, e.name), Path(e.path)
        if e.is_dir():
            if (path / BAG_METADATA).is_file():
                yield _recording(sub, path, "bag")
            else:
                yield from _walk(sub, path, seen)
        elif e.is_file() and path.suffix.lower() in RECORDING_SUFFIXES:
            yield _recording(sub, path, RECORDING_SUFFIXES[path.suffix.lower()])


def _expand_one(text: str, seen: set[str]) -> list[Recording]:
    p = Path(text)
    if not p.exists():
        raise InputError(f"{text}: no such file or folder")
    if p.is_file():
        kind = RECORDING_SUFFIXES.get(p.suffix.lower())
        if kind is None:
            raise InputError(f"{text}: not a recording (.aris, .bag, .db3, .mcap) or a folder")
        return [_recording(text, p, kind)]
    if (p / BAG_METADATA).is_file():
        return [_recording(text, p, "bag")]
    found = [_recording(text, p, "png")] if any(p.glob("*.png")) else []
    found += list(_walk(text, p, seen))
    if not found:
        raise InputError(f"{text}: no PNG frames, .aris files or bags in the folder")
    return found


def expand_inputs(inputs: Iterable[str], topic: str | None) -> list[Recording]:
    """The recordings of ``inputs``, in order, each once; InputError (one line) for a missing or
    unusable INPUT, or bags without ``topic``."""
    recordings: list[Recording] = []
    seen_files: set[str] = set()
    seen_folders: set[str] = set()
    for text in inputs:
        for r in _expand_one(text, seen_folders):
            key = f"{r.kind}:{os.path.realpath(r.path)}"
            if key not in seen_files:
                seen_files.add(key)
                recordings.append(r)
    bags = [r for r in recordings if r.kind == "bag"]
    if bags and not topic:
        raise InputError(f"{bags[0].name}: a bag needs --topic (the image topic to read)")
    return recordings


def png_paths(folder: str | Path) -> list[Path]:
    return sorted(Path(folder).glob("*.png"))


def open_source(rec: Recording, topic: str | None) -> FrameSource:
    """The frames of ``rec`` (SourceError when the recording cannot be opened)."""
    if rec.kind == "aris":
        return ArisFrames(rec.path)
    if rec.kind == "bag":
        return BagFrames(rec.path, topic or "")
    return PngFrames(png_paths(rec.path))


def frame_count(source: FrameSource) -> int:
    return len(source)  # type: ignore[arg-type]  # the three kinds open_source returns have len()


def chunks_of(rec: Recording, frames: int, size: int) -> list[Chunk]:
    return [Chunk(rec, s, min(s + size, frames)) for s in range(0, frames, size)]
