"""Command line and configuration of ``sonar-proposald``.

``ServiceConfig`` is a frozen dataclass whose fields are exactly the argparse destinations, so
``ServiceConfig.from_args(build_parser().parse_args(argv))`` maps the command line 1:1.
"""

from __future__ import annotations

import argparse
import os
import re
import socket
from dataclasses import dataclass, fields
from typing import Any

from ...protocol import FanGeometry, keys
from ...protocol.session import add_zenoh_arguments
from .. import argtypes
from ..argtypes import non_negative_int, positive_int
from ..errors import ConfigError
from ..loader import PRECISIONS
from ..pool import MAX_WORKERS
from ..ros2.names import validate_domain, validate_namespace, validate_node_name, validate_topic
from .config_file import parse_with_config_file

DEFAULT_STATUS_PERIOD = 1.0
DEFAULT_DEMO_RATE = 5.0
DEMO_SONAR = "demo"
LOG_FORMATS = ("text", "json")
# --ros2 (runtime/service/ros.py)
ROS_INPUT_TYPES = (
    "image",
    "projected",
)  # sensor_msgs/msg/Image, marine_acoustic_msgs/msg/ProjectedSonarImage
DEFAULT_ROS_INPUT = "/sonar/image"
DEFAULT_ROS_OUTPUT = "/sonar/detections"
DEFAULT_ROS_NODE = "sonar_proposald"


@dataclass(frozen=True)
class ServiceConfig:
    # zenoh (names and meaning as protocol.session.add_zenoh_arguments)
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
    max_side: int | None = None  # None: the model's working size; 0: never downscale
    min_side: int | None = None  # None: the model's working size; 0: never upsample
    fan_only: bool | None = None  # None: the model's default (off unless its metadata says so)
    threads: int = 1
    precision: str = "auto"  # the model's kernels: auto (a trial at load), fp32 or int8 (runtime/loader.py)
    # keys
    prefix: str = keys.DEFAULT_PREFIX
    sonar: tuple[str, ...] = ()
    service_id: str | None = None
    share: bool = False
    # behaviour
    status_period: float = DEFAULT_STATUS_PERIOD
    log_format: str = "text"
    log_level: str = "INFO"
    demo: bool = False
    demo_rate: float = DEFAULT_DEMO_RATE
    max_frames: int | None = None
    # ROS 2 over rmw_zenoh (runtime/service/ros.py)
    ros2: bool = False
    ros_domain: int | None = None  # None: $ROS_DOMAIN_ID, else 0
    ros_input: str = DEFAULT_ROS_INPUT
    ros_input_type: str = "image"
    ros_output: str = DEFAULT_ROS_OUTPUT
    ros_node: str = DEFAULT_ROS_NODE
    ros_namespace: str = "/"
    ros_sonar_id: str | None = None  # None: the input topic, '/' as '.'
    ros_geometry: FanGeometry | None = None
    config_file: str | None = None  # --config-file: the TOML file the other fields may come from

    def __post_init__(self) -> None:
        """Check what the command line checks, for configs built in code (ConfigError naming the field)."""
        if not 1 <= self.threads <= MAX_WORKERS:
            raise ConfigError(f"ServiceConfig.threads must be 1..{MAX_WORKERS}, got {self.threads!r}")
        if self.precision not in PRECISIONS:
            raise ConfigError(f"ServiceConfig.precision must be one of {PRECISIONS}, got {self.precision!r}")
        for name in ("status_period", "demo_rate"):
            value = getattr(self, name)
            if not value > 0:
                raise ConfigError(f"ServiceConfig.{name} must be > 0, got {value!r}")
        if self.log_format not in LOG_FORMATS:
            raise ConfigError(
                f"ServiceConfig.log_format must be one of {LOG_FORMATS}, got {self.log_format!r}"
            )
        if self.max_frames is not None and self.max_frames < 1:
            raise ConfigError(f"ServiceConfig.max_frames must be >= 1 or None, got {self.max_frames!r}")
        _check_ros(self)

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> ServiceConfig:
        values: dict[str, Any] = {}
        for f in fields(cls):
            v: Any = getattr(args, f.name, f.default)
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


def _check_ros(cfg: ServiceConfig) -> None:
    """The ``--ros-*`` checks of the command line, for configs built in code."""
    if cfg.ros_input_type not in ROS_INPUT_TYPES:
        raise ConfigError(
            f"ServiceConfig.ros_input_type must be one of {ROS_INPUT_TYPES}, got {cfg.ros_input_type!r}"
        )
    if cfg.ros_domain is not None:
        validate_domain(cfg.ros_domain, "ServiceConfig.ros_domain")
    validate_topic(cfg.ros_input)
    validate_topic(cfg.ros_output)
    validate_node_name(cfg.ros_node)
    validate_namespace(cfg.ros_namespace)
    if cfg.ros_sonar_id is not None:
        try:
            keys.validate_id(cfg.ros_sonar_id, "ServiceConfig.ros_sonar_id")
        except ValueError as exc:
            raise ConfigError(str(exc)) from None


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
    e.add_argument(
        "--pre-nms",
        type=positive_int,
        default=None,
        metavar="N",
        help="candidates entering NMS (default: the model's, else 6000)",
    )
    e.add_argument(
        "--rescore",
        type=non_negative_int,
        metavar="N",
        help="best proposals re-ranked by the model's rescorer (default: the model's; 0: off)",
    )
    e.add_argument(
        "--max-side",
        type=non_negative_int,
        metavar="PX",
        help="frames with a longer side are downscaled before the network (default: the model's; 0: never)",
    )
    e.add_argument(
        "--min-side",
        type=non_negative_int,
        metavar="PX",
        help="frames whose longer side is below PX have their pixels repeated (default: the model's; 0: never)",
    )
    e.add_argument(
        "--fan-only",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="no proposal centred outside the frame's fan (runtime/valid.py; default: the model's, off)",
    )
    e.add_argument(
        "--threads",
        type=positive_int,
        default=1,
        metavar="N",
        help="cores to use: N workers, each its own engine, N frames at once (runtime/pool.py; default 1)",
    )
    argtypes.add_precision_argument(e)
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
    k.add_argument(
        "--share",
        action="store_true",
        help="share the sonars with the other live --share services on this prefix: each sonar is served "
        "by one of them (Zenoh liveliness token {prefix}/service/<id>/share)",
    )
    b = p.add_argument_group("behaviour")
    b.add_argument(
        "--status-period",
        type=argtypes.positive_float,
        default=DEFAULT_STATUS_PERIOD,
        metavar="SECONDS",
        help="Status publication period (default 1.0)",
    )
    b.add_argument("--log-format", choices=LOG_FORMATS, default="text", help="log line format on stderr")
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
    b.add_argument(
        "--config-file",
        metavar="FILE.toml",
        help="settings from a TOML file, keys the long flag names (top-k = 50); flags given here override it",
    )
    add_ros_arguments(p)
    return p


def add_ros_arguments(p: argparse.ArgumentParser) -> None:
    """The ``--ros2`` group: a ROS 2 node over rmw_zenoh on the same session (docs/SERVICE.md)."""
    r = p.add_argument_group("ROS 2 (rmw_zenoh, no bridge; needs the ros2 extra)")
    r.add_argument(
        "--ros2",
        action="store_true",
        help="also be a ROS 2 node: subscribe to --ros-input, publish vision_msgs/msg/Detection2DArray",
    )
    r.add_argument(
        "--ros-domain",
        type=argtypes.ros_domain,
        metavar="ID",
        help="ROS domain id (default: $ROS_DOMAIN_ID or 0)",
    )
    r.add_argument(
        "--ros-input",
        type=argtypes.ros_topic,
        default=DEFAULT_ROS_INPUT,
        metavar="TOPIC",
        help=f"sonar image topic (default {DEFAULT_ROS_INPUT})",
    )
    r.add_argument(
        "--ros-input-type",
        choices=ROS_INPUT_TYPES,
        default="image",
        help="image: sensor_msgs/msg/Image (mono8, mono16, 32FC1); "
        "projected: marine_acoustic_msgs/msg/ProjectedSonarImage (default image)",
    )
    r.add_argument(
        "--ros-output",
        type=argtypes.ros_topic,
        default=DEFAULT_ROS_OUTPUT,
        metavar="TOPIC",
        help=f"Detection2DArray topic (default {DEFAULT_ROS_OUTPUT})",
    )
    r.add_argument(
        "--ros-node", type=argtypes.ros_node_name, default=DEFAULT_ROS_NODE, metavar="NAME", help="node name"
    )
    r.add_argument(
        "--ros-namespace",
        type=argtypes.ros_namespace,
        default="/",
        metavar="NS",
        help="node namespace (default /)",
    )
    r.add_argument(
        "--ros-sonar-id",
        type=argtypes.sonar_id,
        metavar="ID",
        help="sonar id of ROS frames on the native side (default: the input topic, '/' as '.')",
    )
    r.add_argument(
        "--ros-geometry",
        type=argtypes.geometry,
        metavar="AX,AY,MPP[,DEG]",
        help="fan geometry of Image input (range/bearing of each proposal); projected input has its own",
    )


def parse_config(argv: list[str] | None = None) -> ServiceConfig:
    """Parse the command line (argparse exits 2 on bad flags) and the ``--config-file`` it names
    (runtime/service/config_file.py: ConfigError, one line, for a bad file)."""
    kinds = {
        f.name: "list" if isinstance(f.default, tuple) else "flag" if isinstance(f.default, bool) else "value"
        for f in fields(ServiceConfig)
        if f.name != "config_file"
    }
    return ServiceConfig.from_args(parse_with_config_file(build_parser, argv, kinds))
