"""Helpers of the view tests: the messages they send, the protobuf decoding of the Foxglove schemas
they read back, polling, free ports."""

from __future__ import annotations

import socket
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from sonar_proposals.protocol import FanGeometry, ProposalSet, Status

GEOMETRY = FanGeometry(160.0, 600.0, 0.012, 0.0)


def image(seq: int, shape: tuple[int, int] = (48, 32), dtype: Any = np.uint8) -> np.ndarray:
    """Pixels a frame of ``seq`` carries: incompressible noise seeded by seq."""
    rng = np.random.default_rng(seq)
    if np.dtype(dtype) == np.float32:
        return rng.random(shape, dtype=np.float32)
    return rng.integers(0, np.iinfo(dtype).max, shape, dtype=dtype, endpoint=True)


def proposal_set(sonar: str, seq: int, n: int = 6, stamp_ns: int = 0) -> ProposalSet:
    """``n`` boxes, best first, whose coordinates say their seq and rank (hand-checkable)."""
    boxes = np.array([[i, seq % 50, i + 10.25, seq % 50 + 7.5] for i in range(n)], np.float32)
    scores = np.linspace(0.9, 0.4, n, dtype=np.float32)
    return ProposalSet(seq, stamp_ns, sonar, "test-model", 1_500_000, boxes, scores)


def status(service: str = "svc") -> Status:
    return Status(service, "test-model", 1.0, 3, 2, 1, 0, "", 4.0, 5.0, 6.0, time.time_ns())


def protobuf_class(schema_name: str, schema_data: bytes) -> Any:
    """The message class of a protobuf schema given as a FileDescriptorSet (what Foxglove advertises)."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(schema_data)
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


def corners(boxes: np.ndarray) -> list[list[tuple[float, float]]]:
    """Each xyxy box as the 4 corners of its LINE_LOOP: x1,y1 x2,y1 x2,y2 x1,y2."""
    return [[(b[0], b[1]), (b[2], b[1]), (b[2], b[3]), (b[0], b[3])] for b in boxes.astype(np.float64)]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(cond: Callable[[], Any], timeout: float, what: str) -> Any:
    deadline = time.monotonic() + timeout
    while True:
        v = cond()
        if v:
            return v
        assert time.monotonic() < deadline, f"timed out after {timeout} s waiting for {what}"
        time.sleep(0.05)
