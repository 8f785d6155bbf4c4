"""``--record FILE.mcap``: the Foxglove channels (foxglove.py) written to MCAP by foxglove-sdk's writer.

Chunked (``--record-chunk-kb``, zstd): after a crash a file is readable, with the ``mcap`` stream
reader, up to its last finished chunk, so the chunk size bounds what a crash loses. With
``--record-max-mb`` the file is closed (summary written) once it reaches that size less a chunk, and
the next one opened: ``dive.mcap``, then ``dive-1.mcap``, ``dive-2.mcap``, ... (a name already taken
is passed over). The first name must not exist: a recording is never overwritten.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

from .errors import RecordError

logger = logging.getLogger(__name__)


def rotated_name(path: Path, index: int) -> Path:
    """The ``index``-th file of a recording (0: ``path`` itself)."""
    return path if index == 0 else path.with_name(f"{path.stem}-{index}{path.suffix}")


class Recorder:
    """Writes the channels of ``context`` to MCAP files, rotating by size. Call :meth:`check` after a
    frame is logged (under the channels' lock) and :meth:`close` at the end."""

    def __init__(self, path: str | Path, context: Any, max_mb: float | None, chunk_kb: int) -> None:
        self.path = Path(path)
        if self.path.exists():
            raise RecordError(f"--record: {self.path}: already exists (a recording is never overwritten)")
        self._context = context
        self._chunk = chunk_kb * 1024
        self._max = None if max_mb is None else int(max_mb * 1024 * 1024)
        self._index = 0
        self.files: list[Path] = []
        self._writer: Any = None
        self._open(self.path)

    def _open(self, path: Path) -> None:
        import foxglove
        from foxglove.mcap import MCAPWriteOptions

        options = MCAPWriteOptions(chunk_size=self._chunk, compression_threads=0)
        try:
            self._writer = foxglove.open_mcap(path, context=self._context, writer_options=options)
        except Exception as exc:  # noqa: BLE001 - foxglove's errors have no common type
            raise RecordError(f"--record: {path}: cannot open ({exc})") from None
        self.files.append(path)
        logger.info("recording to %s", path)

    @property
    def current(self) -> Path:
        return self.files[-1]

    def check(self) -> None:
        """Start the next file if the current one is full."""
        if self._max is None:
            return
        try:
            size = os.path.getsize(self.current)
        except OSError:
            return
        if size < self._max - self._chunk:
            return
        self._writer.close()
        while True:
            self._index += 1
            nxt = rotated_name(self.path, self._index)
            if not nxt.exists():
                break
        self._open(nxt)

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
