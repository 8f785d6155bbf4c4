"""BatchConfig: the flags of ``sonar-batch``, one field each, every default here."""

from __future__ import annotations

import argparse
import os
from dataclasses import dataclass

from ..runtime.argtypes import add_precision_argument, int_at_least, non_negative_int, top_k, unit_float
from ..runtime.contract import DEFAULT_NMS, DEFAULT_TOP_K
from ..runtime.errors import ConfigError

DEFAULT_CHUNK = 256  # frames per task: ~5 s of one core with the bundled model, one Parquet file each
MAX_CHUNK = 100_000
MAX_WORKERS = 1024


@dataclass(frozen=True)
class BatchConfig:
    inputs: tuple[str, ...]
    out: str
    topic: str | None = None  # the image topic of every bag among the inputs
    model: str | None = None  # None: the bundled default (or $SONAR_MODEL), as sonar-detect
    top_k: int | None = None  # None: the model's recommended value
    threshold: float | None = None
    nms: float | None = None
    rescore: int | None = None
    max_side: int | None = None
    min_side: int | None = None
    precision: str = "auto"
    chunk: int = DEFAULT_CHUNK
    workers: int | None = None  # local cluster processes (None: the machine's cores)
    scheduler: str | None = None  # an existing cluster's scheduler address (tcp://HOST:PORT)
    scheduler_file: str | None = None  # or the file its scheduler wrote (dask scheduler --scheduler-file)
    force: bool = False  # start again where DIR holds results of other settings

    def __post_init__(self) -> None:
        if not self.inputs:
            raise ConfigError("sonar-batch needs at least one INPUT")
        if not 1 <= self.chunk <= MAX_CHUNK:
            raise ConfigError(f"chunk must be 1..{MAX_CHUNK}, got {self.chunk}")
        if self.workers is not None and not 1 <= self.workers <= MAX_WORKERS:
            raise ConfigError(f"workers must be 1..{MAX_WORKERS}, got {self.workers}")
        if sum(x is not None for x in (self.workers, self.scheduler, self.scheduler_file)) > 1:
            raise ConfigError("--workers, --scheduler and --scheduler-file exclude one another")

    @property
    def local_workers(self) -> int:
        """Worker processes of the local cluster (without --scheduler)."""
        return self.workers or os.cpu_count() or 1


def scheduler_address(text: str) -> str:
    """``PROTOCOL://HOST:PORT`` (tcp://, tls://, ...), as dask's own ``--scheduler`` takes it."""
    proto, sep, rest = text.partition("://")
    host, colon, port = rest.rpartition(":")
    if not (sep and proto and host and colon and port.isdigit()):
        raise argparse.ArgumentTypeError(
            f"expected PROTOCOL://HOST:PORT (e.g. tcp://10.0.0.1:8786), got {text!r}"
        )
    return text


def parse_args(argv=None) -> BatchConfig:
    p = argparse.ArgumentParser(
        prog="sonar-batch",
        description="Proposals for every frame of many recordings, on a local or a Dask cluster, as Parquet.",
    )
    p.add_argument(
        "inputs",
        nargs="+",
        metavar="INPUT",
        help=".aris files, ROS bags (with --topic), PNG folders, folders of recordings (searched recursively)",
    )
    p.add_argument(
        "--out", required=True, metavar="DIR", help="output folder: proposals/, frames/, batch.json"
    )
    p.add_argument(
        "--topic", help="the image topic of the bags (sensor_msgs/msg/Image or ProjectedSonarImage)"
    )
    p.add_argument("--model", help="exported ONNX model (default: the bundled one, or $SONAR_MODEL)")
    p.add_argument(
        "--top-k", type=top_k, help=f"proposals per frame (default {DEFAULT_TOP_K} unless --threshold)"
    )
    p.add_argument("--threshold", type=unit_float, help="keep windows with objectness >= T (no top-k limit)")
    p.add_argument("--nms", type=unit_float, help=f"NMS IoU (default: the model's, else {DEFAULT_NMS})")
    p.add_argument(
        "--rescore", type=non_negative_int, help="best proposals re-ranked by the rescorer (0: off)"
    )
    p.add_argument(
        "--max-side", type=non_negative_int, metavar="PX", help="working size (default: the model's)"
    )
    p.add_argument(
        "--min-side",
        type=non_negative_int,
        metavar="PX",
        help="frames whose longer side is below PX have their pixels repeated (default: the model's; 0: never)",
    )
    add_precision_argument(p)
    p.add_argument(
        "--chunk",
        type=int_at_least(1),
        default=DEFAULT_CHUNK,
        metavar="N",
        help=f"frames per task and per Parquet file (default {DEFAULT_CHUNK})",
    )
    where = p.add_mutually_exclusive_group()
    where.add_argument(
        "--workers", type=int_at_least(1), metavar="N", help="local cluster processes (default: the cores)"
    )
    where.add_argument(
        "--scheduler", type=scheduler_address, metavar="ADDR", help="an existing cluster (tcp://HOST:PORT)"
    )
    where.add_argument(
        "--scheduler-file",
        metavar="FILE",
        help="an existing cluster: the file `dask scheduler --scheduler-file` wrote",
    )
    p.add_argument("--force", action="store_true", help="DIR holds results of other settings: delete them")
    a = p.parse_args(argv)
    if a.chunk > MAX_CHUNK:
        p.error(f"argument --chunk: must be <= {MAX_CHUNK}, got {a.chunk}")
    if a.workers is not None and a.workers > MAX_WORKERS:
        p.error(f"argument --workers: must be <= {MAX_WORKERS}, got {a.workers}")
    return BatchConfig(
        inputs=tuple(a.inputs),
        out=a.out,
        topic=a.topic,
        model=a.model,
        top_k=a.top_k,
        threshold=a.threshold,
        nms=a.nms,
        rescore=a.rescore,
        max_side=a.max_side,
        min_side=a.min_side,
        precision=a.precision,
        chunk=a.chunk,
        workers=a.workers,
        scheduler=a.scheduler,
        scheduler_file=a.scheduler_file,
        force=a.force,
    )
