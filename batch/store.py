"""The output folder: two Parquet datasets partitioned by recording, and ``batch.json``.

    DIR/proposals/<recording dir>/<first frame, 10 digits>.parquet   one row per proposal
    DIR/frames/<recording dir>/<first frame, 10 digits>.parquet      one row per frame
    DIR/batch.json                                                   the settings the results were made with

``<recording dir>`` is the recording's file stem and a hash of its name (path as given or found).
Each chunk's two files are written to dot-named temporary files (which pyarrow.dataset skips) and
renamed into place, proposals first: a chunk is finished when its ``frames`` file exists, so a run
cut short anywhere leaves only whole chunks, and a chunk written twice (a task retried after its
worker died) is the same file. A recording that cannot be opened at all gets one ``frames`` row
with ``frame`` -1 and its error, in ``unopened.parquet``.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import uuid
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from .errors import SettingsError

PROPOSALS = "proposals"
FRAMES = "frames"
SETTINGS_FILE = "batch.json"
UNOPENED = "unopened.parquet"
SETTINGS_FORMAT = "sonar-batch/1"

PROPOSALS_SCHEMA = pa.schema(
    [
        ("recording", pa.string()),
        ("frame", pa.int64()),
        ("name", pa.string()),
        ("stamp_ns", pa.int64()),
        ("rank", pa.int32()),
        ("x", pa.float32()),
        ("y", pa.float32()),
        ("w", pa.float32()),
        ("h", pa.float32()),
        ("score", pa.float32()),
        ("range_m", pa.float32()),
        ("bearing_deg", pa.float32()),
        ("model_id", pa.string()),
    ]
)
FRAMES_SCHEMA = pa.schema(
    [
        ("recording", pa.string()),
        ("frame", pa.int64()),
        ("name", pa.string()),
        ("stamp_ns", pa.int64()),
        ("width", pa.int32()),
        ("height", pa.int32()),
        ("proposals", pa.int32()),
        ("error", pa.string()),
    ]
)
_CHUNK_FILE = re.compile(r"^(\d{10})\.parquet$")


def recording_dir(name: str) -> str:
    """The folder of a recording in both datasets: its stem (safe characters) and a name hash."""
    stem = re.sub(r"[^A-Za-z0-9._-]", "_", Path(name).stem or "recording")[:60]
    return f"{stem}-{hashlib.sha1(name.encode()).hexdigest()[:10]}"


def chunk_file(start: int) -> str:
    return f"{start:010d}.parquet"


def _write_atomic(table: pa.Table, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    try:
        pq.write_table(table, tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


class Store:
    """The datasets under ``out`` (both sides use it: the client to plan, workers to write)."""

    def __init__(self, out: str | Path) -> None:
        self.out = Path(out)
        self.proposals = self.out / PROPOSALS
        self.frames = self.out / FRAMES
        self.settings_path = self.out / SETTINGS_FILE

    def write_chunk(self, rec_name: str, start: int, proposals: pa.Table, frames: pa.Table) -> None:
        d = recording_dir(rec_name)
        _write_atomic(proposals, self.proposals / d / chunk_file(start))
        _write_atomic(frames, self.frames / d / chunk_file(start))  # last: the chunk is finished

    def finished(self, rec_name: str) -> set[int]:
        """First frames of the finished chunks of a recording."""
        try:
            names = os.listdir(self.frames / recording_dir(rec_name))
        except FileNotFoundError:
            return set()
        return {int(m.group(1)) for m in map(_CHUNK_FILE.match, names) if m}

    def chunk_errors(self, rec_name: str, start: int) -> int:
        """Frames with an error in a finished chunk (from the file's footer statistics)."""
        return _error_count(self.frames / recording_dir(rec_name) / chunk_file(start))

    def write_unopened(self, rec_name: str, stem: str, error: str) -> None:
        path = self.frames / recording_dir(rec_name) / UNOPENED
        if path.is_file() and pq.read_table(path, columns=["error"]).column(0).to_pylist() == [error]:
            return  # written by an earlier run: left as it is
        row = {"recording": [rec_name], "frame": [-1], "name": [stem], "stamp_ns": [0]}
        row |= {"width": [None], "height": [None], "proposals": [0], "error": [error]}
        _write_atomic(pa.table(row, schema=FRAMES_SCHEMA), path)

    def clear_unopened(self, rec_name: str) -> None:
        (self.frames / recording_dir(rec_name) / UNOPENED).unlink(missing_ok=True)

    def remove_temporaries(self) -> int:
        """Delete what runs cut short left half-written (dot-named .tmp files); how many."""
        n = 0
        for root in (self.proposals, self.frames):
            for p in root.glob("*/.*.tmp") if root.is_dir() else ():
                p.unlink(missing_ok=True)
                n += 1
        return n

    def check_settings(self, settings: dict, force: bool) -> None:
        """Refuse (SettingsError) results of other settings unless ``force``, which deletes them;
        then record ``settings`` (atomically)."""
        try:
            self.out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise SettingsError(
                f"{self.out}: cannot make the output folder ({exc.strerror or exc})"
            ) from None
        old = self._read_settings()
        stale = old is None and self.frames.is_dir() and any(self.frames.iterdir())
        if stale or (old is not None and old != settings):
            if not force:
                if old is None:
                    raise SettingsError(
                        f"{self.out}: holds a frames dataset but no {SETTINGS_FILE}; --force deletes it"
                    )
                keys = [k for k in sorted(set(old) | set(settings)) if old.get(k) != settings.get(k)]
                what = "; ".join(f"{k}: {old.get(k)!r} there, {settings.get(k)!r} now" for k in keys)
                raise SettingsError(
                    f"{self.settings_path}: the results there were made with other settings ({what}); "
                    "--force deletes them and starts again"
                )
            for d in (self.proposals, self.frames):
                shutil.rmtree(d, ignore_errors=True)
        if old == settings:
            return
        tmp = self.settings_path.with_name(f".{SETTINGS_FILE}.{uuid.uuid4().hex}.tmp")
        tmp.write_text(json.dumps(settings, indent=2, sort_keys=True) + "\n")
        os.replace(tmp, self.settings_path)

    def _read_settings(self) -> dict | None:
        try:
            text = self.settings_path.read_text()
        except FileNotFoundError:
            return None
        except OSError as exc:
            raise SettingsError(f"{self.settings_path}: cannot read ({exc.strerror or exc})") from None
        try:
            old = json.loads(text)
        except ValueError:
            raise SettingsError(f"{self.settings_path}: not JSON; --force replaces it") from None
        if not isinstance(old, dict) or old.get("format") != SETTINGS_FORMAT:
            raise SettingsError(f"{self.settings_path}: not a sonar-batch settings file") from None
        return old


def _error_count(path: Path) -> int:
    meta = pq.read_metadata(path)
    col = meta.schema.names.index("error")
    errors = 0
    for i in range(meta.num_row_groups):
        rg = meta.row_group(i)
        stats = rg.column(col).statistics
        if stats is None or not stats.has_null_count:
            return int(pq.read_table(path, columns=["error"]).column(0).drop_null().length())
        errors += rg.num_rows - stats.null_count
    return errors
