"""argparse types shared by every command line of the product (no zenoh, no onnxruntime).

Each type turns bad text into a one-line ``argparse.ArgumentTypeError``, so argparse prints
``prog: error: argument --flag: <reason>`` and exits 2.
"""

from __future__ import annotations

import argparse
import math

from ..protocol import MAX_HEIGHT, MAX_PROPOSALS, MAX_WIDTH, FanGeometry, keys
from .errors import ConfigError
from .loader import PRECISIONS
from .ros2 import names as ros_names

LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")


def int_at_least(low: int):
    """An argparse type: an integer >= ``low``, else a one-line argparse error."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if v < low:
            raise argparse.ArgumentTypeError(f"must be >= {low}, got {v}")
        return v

    return parse


positive_int = int_at_least(1)
non_negative_int = int_at_least(0)


def top_k(text: str) -> int:
    """A proposal count 1..MAX_PROPOSALS (what one ProposalSet can carry)."""
    v = positive_int(text)
    if v > MAX_PROPOSALS:
        raise argparse.ArgumentTypeError(f"must be <= {MAX_PROPOSALS} (MAX_PROPOSALS), got {v}")
    return v


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


def positive_float(text: str) -> float:
    v = _number(text)
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return v


def non_negative_float(text: str) -> float:
    v = _number(text)
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return v


def unit_float(text: str) -> float:
    v = _number(text)
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {text}")
    return v


def sonar_id(text: str) -> str:
    try:
        return keys.validate_id(text, "sonar id")
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def service_id(text: str) -> str:
    try:
        return keys.validate_id(text, "service id")
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def prefix(text: str) -> str:
    try:
        return keys.validate_prefix(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def log_level(text: str) -> str:
    v = text.upper()
    if v not in LOG_LEVELS:
        raise argparse.ArgumentTypeError(f"must be one of {', '.join(LOG_LEVELS)}, got {text!r}")
    return v


def geometry(text: str) -> FanGeometry:
    """``apex_x,apex_y,metres_per_pixel[,orientation_deg]`` as a FanGeometry."""
    parts = text.split(",")
    try:
        values = [float(p) for p in parts]
        if len(values) not in (3, 4):
            raise ValueError
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected apex_x,apex_y,metres_per_pixel[,orientation_deg], got {text!r}"
        ) from None
    if not all(math.isfinite(v) for v in values) or values[2] <= 0:
        raise argparse.ArgumentTypeError(f"geometry values must be finite and metres_per_pixel > 0: {text!r}")
    return FanGeometry(*values)


def frame_size(text: str) -> tuple[int, int]:
    """``WIDTHxHEIGHT`` with sides in 16..MAX_WIDTH / MAX_HEIGHT: (width, height)."""
    w, sep, h = text.lower().partition("x")
    try:
        width, height = int(w), int(h)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, got {text!r}") from None
    if not sep or not (16 <= width <= MAX_WIDTH and 16 <= height <= MAX_HEIGHT):
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT with sides in 16..{MAX_WIDTH}, got {text!r}")
    return width, height


def rate(text: str) -> float:
    """Frames per second >= 0 (0: as fast as possible)."""
    try:
        v = float(text)
    except ValueError:
        v = -1.0
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"rate must be a number >= 0 (0: as fast as possible), got {text!r}")
    return v


def seq(text: str) -> int:
    """A sequence number 0..2**63 - 1."""
    try:
        v = int(text)
    except ValueError:
        v = -1
    if not 0 <= v < 2**63:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}")
    return v


def _ros(check, text: str):
    try:
        return check(text)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def ros_domain(text: str) -> int:
    """A ROS domain id, 0..MAX_DOMAIN."""
    return _ros(ros_names.validate_domain, int_at_least(0)(text))


def ros_topic(text: str) -> str:
    """An absolute ROS topic name such as ``/sonar/image``."""
    return _ros(ros_names.validate_topic, text)


def ros_node_name(text: str) -> str:
    """A ROS node name (letters, digits, ``_``; not starting with a digit)."""
    return _ros(ros_names.validate_node_name, text)


def add_precision_argument(p) -> None:
    """``--precision auto|fp32|int8`` on parser ``p``: which of a model's files runs (runtime/loader.py)."""
    p.add_argument(
        "--precision",
        choices=PRECISIONS,
        default="auto",
        help="the model's int8 or fp32 file (default auto: int8 where it exists and a trial finds it faster)",
    )


def ros_namespace(text: str) -> str:
    """A ROS namespace: ``/`` or an absolute name such as ``/auv``."""
    return _ros(ros_names.validate_namespace, text)
