"""Command line, configuration, Zenoh session set-up and log formatting of ``sonar-proposald``.

``ServiceConfig`` is a frozen dataclass whose fields are exactly the argparse destinations, so
``ServiceConfig.from_args(parser.parse_args(argv))`` maps the command line 1:1.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import re
import socket
import sys
import time
from dataclasses import dataclass, fields
from typing import Any

from ..protocol import keys
from ..protocol.client import add_zenoh_arguments, make_config
from . import argtypes
from .argtypes import non_negative_int, positive_int

DEFAULT_STATUS_PERIOD = 1.0
DEFAULT_DEMO_RATE = 5.0
DEMO_SONAR = "demo"
# Reconnection back-off used when neither --config nor --cfg sets connect/retry: try again after
# 250 ms, doubling up to 1 s (Zenoh's own default tops out at 4 s).
DEFAULT_CONNECT_RETRY = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}


@dataclass(frozen=True)
class ServiceConfig:
    # zenoh (names and meaning as protocol.client.add_zenoh_arguments)
    mode: str | None = None
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config: str | None = None
    cfg: tuple[str, ...] = ()
    no_multicast_scouting: bool = False
    # engine
    model: str | None = None
    top_k: int | None = None
    threshold: float | None = None
    nms: float | None = None  # None: the model's recommended NMS IoU, else 0.8
    pre_nms: int | None = None  # None: the model's recommended value, else 6000
    rescore: int | None = None  # None: the model's recommended number of re-ranked proposals
    threads: int = 1
    # keys
    prefix: str = keys.DEFAULT_PREFIX
    sonar: tuple[str, ...] = ()
    service_id: str | None = None
    # behaviour
    status_period: float = DEFAULT_STATUS_PERIOD
    log_format: str = "text"
    log_level: str = "INFO"
    demo: bool = False
    demo_rate: float = DEFAULT_DEMO_RATE
    max_frames: int | None = None

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> ServiceConfig:
        values = {}
        for f in fields(cls):
            v = getattr(args, f.name, f.default)
            values[f.name] = tuple(v or ()) if isinstance(f.default, tuple) else v
        return cls(**values)

    @property
    def sonars(self) -> tuple[str, ...]:
        """Sonar ids subscribed to; empty means every sonar (the ``{prefix}/*/frame`` wildcard)."""
        ids = list(dict.fromkeys(self.sonar))
        if ids and self.demo and DEMO_SONAR not in ids:
            ids.append(DEMO_SONAR)
        return tuple(ids)

    @property
    def effective_service_id(self) -> str:
        return self.service_id or default_service_id()


def default_service_id() -> str:
    """``proposald-<host>-<pid>``, reduced to the characters allowed in a key chunk."""
    host = re.sub(r"[^A-Za-z0-9._-]+", "-", socket.gethostname()).strip("-") or "host"
    return f"proposald-{host[:200]}-{os.getpid()}"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="sonar-proposald",
        description="Serve class-independent object proposals for sonar frames over Zenoh: subscribes to "
        "{prefix}/<sonar>/frame, publishes {prefix}/<sonar>/proposals and {prefix}/service/<id>/status.",
    )
    add_zenoh_arguments(p)
    e = p.add_argument_group("engine")
    e.add_argument("--model", metavar="PATH", help="ONNX model (default: $SONAR_MODEL or the bundled model)")
    e.add_argument(
        "--top-k",
        type=argtypes.top_k,
        metavar="K",
        help="rank and keep the K best proposals (default: the model's recommendation, else 100)",
    )
    e.add_argument(
        "--threshold",
        type=argtypes.unit_float,
        metavar="T",
        help="keep windows with objectness >= T instead of ranking (with --top-k: at most K of them)",
    )
    e.add_argument(
        "--nms",
        type=argtypes.unit_float,
        metavar="IOU",
        help="NMS IoU (default: the model's recommendation, else 0.8)",
    )
    e.add_argument("--pre-nms", type=positive_int, default=None, metavar="N",
                   help="candidates entering NMS (default: the model's, else 6000)")  # fmt: skip
    e.add_argument(
        "--rescore",
        type=non_negative_int,
        metavar="N",
        help="best proposals re-ranked by the model's rescorer (default: the model's; 0: off)",
    )
    e.add_argument(
        "--threads", type=positive_int, default=1, metavar="N", help="onnxruntime threads (default 1)"
    )
    k = p.add_argument_group("keys")
    k.add_argument(
        "--prefix", type=argtypes.prefix, default=keys.DEFAULT_PREFIX, help="key prefix (default: sonar)"
    )
    k.add_argument(
        "--sonar",
        type=argtypes.sonar_id,
        action="append",
        metavar="ID",
        help="serve this sonar (repeatable; default: every sonar, {prefix}/*/frame)",
    )
    k.add_argument(
        "--service-id", type=argtypes.service_id, metavar="ID", help="default: proposald-<host>-<pid>"
    )
    b = p.add_argument_group("behaviour")
    b.add_argument(
        "--status-period",
        type=argtypes.positive_float,
        default=DEFAULT_STATUS_PERIOD,
        metavar="SECONDS",
        help="Status publication period (default 1.0)",
    )
    b.add_argument("--log-format", choices=("text", "json"), default="text", help="log line format on stderr")
    b.add_argument(
        "--log-level",
        type=argtypes.log_level,
        default="INFO",
        metavar="LEVEL",
        help="DEBUG, INFO, WARNING, ERROR",
    )
    b.add_argument(
        "--demo",
        action="store_true",
        help=f"also publish synthetic frames on sonar id {DEMO_SONAR!r} and print a line per ProposalSet",
    )
    b.add_argument(
        "--demo-rate",
        type=argtypes.positive_float,
        default=DEFAULT_DEMO_RATE,
        metavar="HZ",
        help="demo frame rate",
    )
    b.add_argument("--max-frames", type=positive_int, metavar="N", help="exit after N processed frames")
    return p


def parse_config(argv: list[str] | None = None) -> ServiceConfig:
    """Parse the command line (argparse exits 2 on bad flags)."""
    return ServiceConfig.from_args(build_parser().parse_args(argv))


# ----------------------------------------------------------------------------- zenoh


def zenoh_config(
    mode: str | None = None,
    connect: tuple[str, ...] | list[str] = (),
    listen: tuple[str, ...] | list[str] = (),
    config: str | None = None,
    cfg: tuple[str, ...] | list[str] = (),
    no_multicast_scouting: bool = False,
) -> Any:
    """``protocol.client.make_config`` plus a faster reconnection back-off unless the user set one."""
    conf = make_config(mode, connect, listen, config, cfg, no_multicast_scouting)
    if conf.get_json("connect/retry") in ("null", ""):
        conf.insert_json5("connect/retry", json.dumps(DEFAULT_CONNECT_RETRY))
    return conf


def zenoh_config_of(obj: Any) -> Any:
    """:func:`zenoh_config` from anything with the zenoh flag attributes (a ServiceConfig or a Namespace)."""
    g = lambda name: getattr(obj, name, None)  # noqa: E731
    return zenoh_config(
        g("mode"),
        g("connect") or (),
        g("listen") or (),
        g("config"),
        g("cfg") or (),
        bool(g("no_multicast_scouting")),
    )


# ----------------------------------------------------------------------------- logging

_FIELDS = ("event", "sonar", "seq", "key", "n", "ms", "error")


class JsonFormatter(logging.Formatter):
    """One JSON object per line: time, level, logger, event, message, and the record's fields."""

    def format(self, record: logging.LogRecord) -> str:
        out: dict[str, Any] = {
            "time": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created))
            + f".{int(record.msecs):03d}Z",
            "level": record.levelname,
            "logger": record.name,
            "event": getattr(record, "event", None) or "log",
            "message": record.getMessage(),
        }
        for k, v in (getattr(record, "fields", None) or {}).items():
            out[k] = None if isinstance(v, float) and not math.isfinite(v) else v  # strict JSON: no NaN
        if record.exc_info:
            out["traceback"] = self.formatException(record.exc_info)
        return json.dumps(out, default=str)


class TextFormatter(logging.Formatter):
    """``2026-01-01T12:00:00.123Z INFO event message k=v ...`` (tracebacks follow on their own lines)."""

    def format(self, record: logging.LogRecord) -> str:
        stamp = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created)) + f".{int(record.msecs):03d}Z"
        parts = [stamp, record.levelname, getattr(record, "event", None) or record.name, record.getMessage()]
        extra = getattr(record, "fields", None) or {}
        message = parts[-1]
        parts += [
            f"{k}={v}" for k, v in extra.items() if v is not None and not (k == "error" and str(v) in message)
        ]
        line = " ".join(str(p) for p in parts)
        if record.exc_info:
            line += "\n" + self.formatException(record.exc_info)
        return line


def setup_logging(log_format: str = "text", level: str = "INFO") -> None:
    """Route the root logger to stderr with the chosen formatter (replacing earlier handlers)."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(JsonFormatter() if log_format == "json" else TextFormatter())
    root = logging.getLogger()
    for h in list(root.handlers):
        root.removeHandler(h)
    root.addHandler(handler)
    root.setLevel(getattr(logging, level.upper(), logging.INFO))


def log_event(
    logger: logging.Logger, level: int, event: str, message: str, exc_info: bool = False, **fields
) -> None:
    """Log one event line; ``fields`` (sonar, seq, key, n, ms, error, ...) become JSON fields / ``k=v``."""
    if logger.isEnabledFor(level):
        fields = {k: v for k, v in fields.items() if v is not None}
        logger.log(level, message, exc_info=exc_info, extra={"event": event, "fields": fields})
