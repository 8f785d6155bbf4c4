"""sonar-batch's faults with real processes: a run stopped by SIGINT leaves only whole chunks and the
same command finishes it; a real ``dask scheduler`` with two ``dask worker --no-nanny`` processes on
127.0.0.1, one killed in the middle of the run: every frame exactly once, the answers sonar-detect's."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from sonar_proposals.batch import cli

from .conftest import assert_same_as_detect, by_frame, read, repeat_aris

FRAMES = 120


def _batch(*args: str) -> subprocess.Popen:
    """sonar-batch as a user starts it from a terminal: SIGINT at its default even where these tests
    run with it ignored (a job started in the background by a shell without job control inherits
    SIG_IGN, and Python then installs no KeyboardInterrupt handler)."""
    cmd = [sys.executable, "-m", "sonar_proposals.batch.cli", *args]
    return subprocess.Popen(
        cmd,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )


def _chunk_files(out: Path) -> list[Path]:
    return sorted((out / "frames").glob("*/*.parquet"))


def _wait_for_chunk(out: Path, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while not _chunk_files(out):
        assert proc.poll() is None, proc.communicate()[1]
        assert time.monotonic() < deadline, "no chunk written"
        time.sleep(0.02)


def _check_all_frames(out: Path, rec: Path, sample_detect, n: int) -> None:
    frames, props = read(out, "frames"), by_frame(read(out, "proposals"))
    assert [f["frame"] for f in frames] == list(range(n))  # each frame exactly once
    for f in frames:  # frame i of the repeated file is the sample's frame i % 6
        line = dict(sample_detect[f["frame"] % 6], image=f"{rec.stem}#{f['frame']}")
        assert_same_as_detect(props[(str(rec), f["frame"])], f, line)


def test_interrupted_run_leaves_whole_chunks_and_resumes(aris_sample, sample_detect, tmp_path, capfd):
    n = FRAMES // 2
    rec = repeat_aris(aris_sample, tmp_path / "long.aris", n)
    out = tmp_path / "out"
    args = [str(rec), "--out", str(out), "--workers", "1", "--chunk", "2"]
    proc = _batch(*args)
    _wait_for_chunk(out, proc)
    proc.send_signal(signal.SIGINT)
    err = proc.communicate(timeout=120)[1]
    assert proc.returncode == 130, err
    assert "interrupted" in err.strip().splitlines()[-1]
    written = _chunk_files(out)
    assert 0 < len(written) < n // 2
    for p in written:  # whole chunks only: each readable, with its two frames
        assert pq.read_table(p).num_rows == 2
    assert len(read(out, "frames")) == 2 * len(written)  # a half-written file is a temporary, unseen
    capfd.readouterr()
    assert cli.main(args) == 0
    assert f"{n // 2 - len(written)} to run, {len(written)} skipped" in capfd.readouterr().err
    _check_all_frames(out, rec, sample_detect, n)


@pytest.fixture
def dask_cluster(tmp_path):
    """A real scheduler and two workers without nannies on 127.0.0.1 (stopped workers first)."""
    sched_file = tmp_path / "scheduler.json"
    dask = [sys.executable, "-m", "dask"]
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    scheduler = subprocess.Popen(
        [*dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--dashboard-address", "127.0.0.1:0"]
        + ["--scheduler-file", str(sched_file)],
        **quiet,
    )
    workers: list[subprocess.Popen] = []
    try:
        for _ in range(2):
            workers.append(
                subprocess.Popen(
                    [*dask, "worker", "--scheduler-file", str(sched_file), "--no-nanny", "--nthreads", "1"]
                    + ["--host", "127.0.0.1", "--no-dashboard"],
                    **quiet,
                )
            )
        from distributed import Client

        with Client(scheduler_file=str(sched_file), timeout="60s") as c:
            c.wait_for_workers(2, timeout=120)
        yield json.loads(sched_file.read_text())["address"], workers
    finally:
        for p in [*workers, scheduler]:
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()


def test_worker_killed_mid_run_every_frame_once(dask_cluster, aris_sample, sample_detect, tmp_path):
    address, workers = dask_cluster
    rec = repeat_aris(aris_sample, tmp_path / "long.aris", FRAMES)
    out = tmp_path / "out"
    proc = _batch(str(rec), "--out", str(out), "--scheduler", address, "--chunk", "2")
    _wait_for_chunk(out, proc)
    workers[1].kill()  # no nanny: it stays dead, its chunks go to the other worker
    err = proc.communicate(timeout=300)[1]
    assert workers[1].poll() is not None
    assert proc.returncode == 0, err
    assert len(_chunk_files(out)) == FRAMES // 2
    _check_all_frames(out, rec, sample_detect, FRAMES)
