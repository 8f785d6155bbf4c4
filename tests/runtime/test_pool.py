"""EnginePool (runtime/pool.py): one engine per worker, results in order, bounded in flight."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from sonar_proposals.runtime.engine import Engine
from sonar_proposals.runtime.errors import ConfigError
from sonar_proposals.runtime.pool import MAX_WORKERS, EnginePool
from sonar_proposals.runtime.synth import synth_frame


def test_two_engines_give_the_one_engines_proposals_in_order():
    frames = [synth_frame(s).image for s in range(6)]
    pool = EnginePool("tiny", workers=2)
    assert pool.workers == 2 and pool.engines[0] is not pool.engines[1]
    a, b = (e.info for e in pool.engines)
    assert (a.precision, a.layout) == (b.precision, b.layout)  # the second takes the first's kernels
    one = Engine("tiny", precision=a.precision, layout=a.layout)  # the same kernels, not a new trial
    cfg = one.default_config()
    want = [one.propose(f, cfg) for f in frames]
    with pool:
        got = list(pool.map(lambda e, f: e.propose(f, cfg), frames))
    again = list(pool.map(lambda e, f: e.propose(f, cfg), frames[:2]))  # threads start again after close
    pool.close()
    for w, g in zip(want + want[:2], got + again, strict=True):
        np.testing.assert_array_equal(w.boxes, g.boxes)
        np.testing.assert_array_equal(w.scores, g.scores)


def test_map_keeps_order_bounds_the_work_in_flight_and_uses_every_engine():
    pool = EnginePool("tiny", workers=3)
    lock, running, most, used = threading.Lock(), [0], [0], set()

    def fn(engine, i):
        with lock:
            running[0] += 1
            most[0] = max(most[0], running[0])
            used.add(id(engine))
        time.sleep(0.03 if i % 2 == 0 else 0.001)  # even items finish after the odd ones started later
        with lock:
            running[0] -= 1
        return i * i

    read = []

    def items():
        for i in range(12):
            read.append(i)
            # the reader is at most `workers` items ahead of what has been yielded (plus the one just read)
            yield i

    out = []
    with pool:
        for r in pool.map(fn, items()):
            out.append(r)
            assert len(read) - len(out) <= pool.workers
    assert out == [i * i for i in range(12)]
    assert most[0] == 3 and len(used) == 3


def test_an_error_comes_out_in_its_place_after_the_earlier_results():
    pool = EnginePool("tiny", workers=2)

    def fn(engine, i):
        if i == 2:
            raise ValueError("item 2 is bad")
        return i

    with pool:
        it = pool.map(fn, range(5))
        assert next(it) == 0 and next(it) == 1
        with pytest.raises(ValueError, match="item 2 is bad"):
            next(it)


@pytest.mark.parametrize("workers", [0, MAX_WORKERS + 1])
def test_worker_count_is_checked(workers):
    with pytest.raises(ConfigError, match=f"workers must be 1..{MAX_WORKERS}, got {workers}"):
        EnginePool("tiny", workers=workers)
