"""batch.chunks.heap_for_frames: a worker started as Dask's nanny starts it (MALLOC_TRIM_THRESHOLD_=65536)
serves frame-sized arrays from its heap again instead of a fresh mmap each."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys

import pytest

CODE = """
import json, resource
import numpy as np
from sonar_proposals.batch.chunks import heap_for_frames

def faults(n=50):
    start = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(n):
        a = np.ones(1 << 18, np.float32)  # 1 MiB, every page written
        del a
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - start

faults(5)
before = faults()
took = heap_for_frames()
faults(5)  # the heap grows once to hold one array
after = faults()
print(json.dumps({"before": before, "took": took, "after": after}))
"""


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="glibc's malloc thresholds")
def test_a_nanny_started_worker_reuses_its_heap_for_frames():
    env = {**os.environ, "MALLOC_TRIM_THRESHOLD_": "65536"}  # as distributed.nanny.pre-spawn-environ
    out = subprocess.run(
        [sys.executable, "-c", CODE], env=env, capture_output=True, text=True, timeout=60, check=True
    )
    res = json.loads(out.stdout)
    pages = (1 << 20) // os.sysconf("SC_PAGE_SIZE")  # 256 pages of 4 KiB in each array
    assert res["before"] >= 0.9 * 50 * pages  # each array a fresh mapping: all its pages faulted in again
    assert res["took"] is True
    assert res["after"] < pages  # 50 arrays from the heap: fewer faults than one array's pages
