"""Where the chunks run: a local cluster of ``--workers`` processes, or an existing one.

Without ``--scheduler``: a :class:`distributed.LocalCluster` of processes with one thread each
(onnxruntime runs one thread per engine, as sonar-detect's pool). With ``--scheduler ADDR`` (or ``--scheduler-file FILE``): a
client of that cluster, whatever runs it (``dask scheduler`` / ``dask worker``, dask-jobqueue on
SLURM, dask-kubernetes); its workers need this package installed and the inputs, the model file and
``--out`` at the same paths. Tasks are submitted a few per worker at a time (memory bounded on the
client and the scheduler whatever the archive's size); a worker that dies has its chunk run again
elsewhere (dask retries it; after ``distributed.scheduler.allowed-failures`` deaths it is a failed
chunk).
"""

from __future__ import annotations

import logging
import uuid
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import CancelledError
from contextlib import contextmanager
from itertools import islice

from distributed import Client, LocalCluster, as_completed
from distributed.scheduler import KilledWorker

from ..runtime.errors import SonarRuntimeError, first_line
from .chunks import ChunkResult, WorkSettings, run_chunk
from .config import BatchConfig
from .errors import ClusterError
from .inputs import Chunk

CONNECT_TIMEOUT = "10s"
TASKS_PER_WORKER = 3  # in flight per worker thread: one running, the next ones queued on it


@contextmanager
def open_client(cfg: BatchConfig) -> Iterator[Client]:
    """A client of ``cfg.scheduler``, or of a new local cluster (closed on exit)."""
    if cfg.scheduler or cfg.scheduler_file:
        where = f"--scheduler {cfg.scheduler}" if cfg.scheduler else f"--scheduler-file {cfg.scheduler_file}"
        try:
            if cfg.scheduler:
                client = Client(cfg.scheduler, timeout=CONNECT_TIMEOUT)
            else:
                client = Client(scheduler_file=cfg.scheduler_file, timeout=CONNECT_TIMEOUT)
        except (OSError, TimeoutError, ValueError) as exc:
            raise ClusterError(f"{where}: cannot connect ({first_line(exc)})") from None
        try:
            yield client
        finally:
            client.close()
        return
    try:
        cluster = LocalCluster(
            n_workers=cfg.local_workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=":0",
            silence_logs=logging.ERROR,
        )
    except OSError as exc:
        raise ClusterError(f"cannot start a local cluster: {first_line(exc)}") from None
    try:
        with Client(cluster) as client:
            yield client
    finally:
        cluster.close()


def dashboard(client: Client) -> str | None:
    """The dashboard's address, where the scheduler serves one (it needs bokeh)."""
    try:
        import bokeh  # noqa: F401
    except ImportError:
        return None
    return client.dashboard_link


def run_chunks(
    client: Client,
    chunks: Iterable[Chunk],
    settings: WorkSettings,
    on_result: Callable[[ChunkResult], None],
    on_failure: Callable[[Chunk, str], None],
) -> None:
    """Run every chunk on the cluster, a bounded number at a time; each result or failure reported
    as it comes. A chunk that fails (its workers kept dying, the model or the output folder cannot be
    used there) is reported and the others go on; ClusterError if the scheduler is lost."""
    token = uuid.uuid4().hex[:12]
    todo = iter(enumerate(chunks))
    pending: dict = {}
    done = as_completed()

    def window() -> int:
        return TASKS_PER_WORKER * max(1, sum(client.nthreads().values()))

    def submit(n: int) -> None:
        for i, chunk in islice(todo, max(n, 0)):
            fut = client.submit(run_chunk, chunk, settings, key=f"sonar-batch-{token}-{i}", pure=False)
            pending[fut] = chunk
            done.add(fut)

    try:
        submit(window())
        for fut in done:
            chunk = pending.pop(fut)
            try:
                result = fut.result()
            except KilledWorker as exc:
                on_failure(chunk, f"its workers died ({first_line(exc)})")
            except (SonarRuntimeError, OSError) as exc:
                on_failure(chunk, first_line(exc))
            else:
                on_result(result)
            submit(window() - len(pending))
    except CancelledError:
        raise ClusterError("lost the scheduler (the tasks were cancelled)") from None
    finally:
        if pending:
            client.cancel(list(pending))
