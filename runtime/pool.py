"""Several cores: one engine per worker thread, several frames in flight, answers in order.

A single onnxruntime session gains almost nothing from a second intra-op thread on these narrow
networks (8-16 channels per layer; benchmarks/speed.py measured 1.05x on two cores), and a third of a
frame's time is numpy post-processing, which is one thread anyway. Two frames in flight, each on its
own engine with one onnxruntime thread, use two cores (benchmarks/parallel_frames.py: this pool with
two workers gives 1.91x the frames per second of one engine, in one process: onnxruntime and numpy
release the GIL in their kernels). So ``--threads N`` of ``sonar-detect`` and ``sonar-proposald``
means N engines, N frames at once: the frames per second grow with N, the time of one frame does not.

:class:`EnginePool` holds the engines. The first one is loaded as asked (its precision and layout
chosen by a trial at load, runtime/loader.py); the others take the same precision and layout without a
second trial, so every worker runs the same kernels and gives the same proposals. :meth:`EnginePool.map`
runs a function over a stream of items with at most ``workers`` of them in flight and yields the
results in the items' order; it holds at most ``workers + 1`` items (the one just read waits for a free
engine), so a reader of a recording, a bag or a folder of PNGs stays bounded in memory.
"""

from __future__ import annotations

import os
import queue
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from typing import TypeVar

from .engine import Engine
from .errors import ConfigError

T = TypeVar("T")
R = TypeVar("R")

MAX_WORKERS = 64  # more engines than this is a mistake, not a vehicle computer


class EnginePool:
    """``workers`` engines of one model, each with one onnxruntime thread."""

    def __init__(
        self,
        model_path: str | os.PathLike | None = None,
        workers: int = 1,
        precision: str = "auto",
        layout: str = "auto",
    ):
        if not 1 <= workers <= MAX_WORKERS:
            raise ConfigError(f"workers must be 1..{MAX_WORKERS}, got {workers}")
        first = Engine(model_path, threads=1, precision=precision, layout=layout)
        self.engines = [first] + [
            Engine(model_path, threads=1, precision=first.info.precision, layout=first.info.layout)
            for _ in range(workers - 1)
        ]
        self._free: queue.SimpleQueue[Engine] = queue.SimpleQueue()
        for e in self.engines:
            self._free.put(e)
        self._executor: ThreadPoolExecutor | None = None  # made on the first map with several workers

    def close(self) -> None:
        """Stop the worker threads (after the work in flight); a later :meth:`map` starts them again."""
        if self._executor is not None:
            self._executor.shutdown(wait=True)
            self._executor = None

    def __enter__(self) -> EnginePool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def engine(self) -> Engine:
        """The first engine (its model, defaults and id stand for all of them)."""
        return self.engines[0]

    @property
    def workers(self) -> int:
        return len(self.engines)

    def map(self, fn: Callable[[Engine, T], R], items: Iterable[T]) -> Iterator[R]:
        """``fn(engine, item)`` for each item, at most :attr:`workers` at once, results in order.

        An exception from ``fn`` comes out where its result would have; the items still in flight are
        finished first (closing the iterator early does the same), so no engine is left running. The
        worker threads stay for the next map until :meth:`close`. One map at a time per pool."""
        if self.workers == 1:
            for item in items:
                yield fn(self.engine, item)
            return
        if self._executor is None:
            self._executor = ThreadPoolExecutor(self.workers, thread_name_prefix="engine")
        free = self._free

        def job(item: T) -> R:
            engine = free.get()  # one is free: at most `workers` jobs of one map are in flight
            try:
                return fn(engine, item)
            finally:
                free.put(engine)

        in_flight: deque[Future[R]] = deque()
        try:
            for item in items:
                if len(in_flight) == self.workers:
                    yield in_flight.popleft().result()
                in_flight.append(self._executor.submit(job, item))
            while in_flight:
                yield in_flight.popleft().result()
        finally:
            for f in in_flight:  # closed early or failed: cancel what has not started, wait for the rest
                f.cancel()
            for f in in_flight:
                if not f.cancelled():
                    f.exception()
