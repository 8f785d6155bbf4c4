"""Names of the ROS 2 graph as rmw_zenoh writes them: data keys, liveliness tokens, QoS strings.

Pure Python (no zenoh, no rosbags). The facts (from rmw_zenoh's ``liveliness_utils.cpp`` and
``qos.cpp``, Jazzy and later):

- data key: ``<domain>/<topic without leading '/'>/<pkg>::msg::dds_::<Name>_/<RIHS01 hash>``;
- node token: ``@ros2_lv/<domain>/<zid>/<node_id>/<node_id>/NN/<enclave>/<namespace>/<node>``;
- endpoint token: ``@ros2_lv/<domain>/<zid>/<node_id>/<entity_id>/<MP|MS>/<enclave>/<namespace>/
  <node>/<topic>/<dds type>/<hash>/<qos>``, every ``/`` inside a name written ``%`` and an empty or
  root namespace / enclave written ``%``;
- QoS chunk ``rel:dur:hist,depth:dl_s,dl_ns:life_s,life_ns:liv,liv_s,liv_ns``, a field left empty
  where it equals the default (RELIABLE, VOLATILE, KEEP_LAST depth 42, infinite durations,
  AUTOMATIC liveliness).

Bad names raise :class:`~sonar_proposals.runtime.errors.ConfigError` with one line.
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping
from dataclasses import dataclass

from ..errors import ConfigError

__all__ = [
    "DEFAULT_DOMAIN",
    "MAX_DOMAIN",
    "LIVELINESS_PREFIX",
    "RELIABLE",
    "BEST_EFFORT",
    "TRANSIENT_LOCAL",
    "VOLATILE",
    "KEEP_LAST",
    "KEEP_ALL",
    "AUTOMATIC",
    "MANUAL_BY_TOPIC",
    "Qos",
    "domain_from_env",
    "validate_domain",
    "validate_topic",
    "validate_node_name",
    "validate_namespace",
    "mangle",
    "dds_type_name",
    "data_key",
    "data_wildcard",
    "node_token",
    "endpoint_token",
]

DEFAULT_DOMAIN = 0
MAX_DOMAIN = 232
"""Highest ROS domain id accepted (the largest the DDS port mapping allows; rmw_zenoh takes any)."""

LIVELINESS_PREFIX = "@ros2_lv"

# rmw QoS enums (rmw/types.h), the numbers written in the QoS chunk.
RELIABLE, BEST_EFFORT = 1, 2
TRANSIENT_LOCAL, VOLATILE = 1, 2
KEEP_LAST, KEEP_ALL = 1, 2
AUTOMATIC, MANUAL_BY_TOPIC = 1, 3

_DEFAULT_DEPTH = 42
_NAME_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
_TYPE_NAME = re.compile(r"([A-Za-z][A-Za-z0-9_]*)/msg/([A-Za-z][A-Za-z0-9_]*)\Z")
_MAX_DURATION_S = 2**63 // 10**9


def domain_from_env(env: Mapping[str, str] | None = None) -> int:
    """The ROS domain id from ``ROS_DOMAIN_ID`` (``env`` defaults to ``os.environ``); 0 if unset or empty."""
    text = (os.environ if env is None else env).get("ROS_DOMAIN_ID", "").strip()
    if not text:
        return DEFAULT_DOMAIN
    try:
        value = int(text)
    except ValueError:
        raise ConfigError(f"ROS_DOMAIN_ID must be an integer 0..{MAX_DOMAIN}, got {text!r}") from None
    return validate_domain(value, "ROS_DOMAIN_ID")


def validate_domain(domain: int, what: str = "ROS domain id") -> int:
    """``domain`` if it is an int in 0..MAX_DOMAIN, else a one-line ConfigError naming ``what``."""
    if isinstance(domain, bool) or not isinstance(domain, int) or not 0 <= domain <= MAX_DOMAIN:
        raise ConfigError(f"{what} must be an integer 0..{MAX_DOMAIN}, got {domain!r}")
    return domain


def _tokens_problem(path: str) -> str | None:
    for token in path.split("/"):
        if not _NAME_TOKEN.match(token):
            return f"has a bad part {token!r} (letters, digits, '_', not starting with a digit)"
    return None


def validate_topic(topic: str) -> str:
    """A fully qualified ROS topic name (``/a/b``: absolute, no empty part, no trailing ``/``)."""
    if not isinstance(topic, str) or not topic.startswith("/") or topic == "/":
        raise ConfigError(f"ROS topic must be an absolute name such as '/sonar/image', got {topic!r}")
    problem = _tokens_problem(topic[1:])
    if problem:
        raise ConfigError(f"ROS topic {topic!r} {problem}")
    return topic


def validate_node_name(name: str) -> str:
    """A ROS node name: letters, digits and ``_``, not starting with a digit."""
    if not isinstance(name, str) or not _NAME_TOKEN.match(name):
        raise ConfigError(
            f"ROS node name must be letters, digits and '_', not starting with a digit, got {name!r}"
        )
    return name


def validate_namespace(namespace: str) -> str:
    """A ROS namespace: ``/`` (the root) or an absolute name such as ``/vehicle``."""
    if namespace == "/":
        return namespace
    if not isinstance(namespace, str) or not namespace.startswith("/"):
        raise ConfigError(f"ROS namespace must be '/' or an absolute name such as '/auv', got {namespace!r}")
    problem = _tokens_problem(namespace[1:])
    if problem:
        raise ConfigError(f"ROS namespace {namespace!r} {problem}")
    return namespace


def mangle(name: str) -> str:
    """A name as one key chunk: every ``/`` becomes ``%``; empty or ``/`` is ``%``."""
    return name.replace("/", "%") if name not in ("", "/") else "%"


def dds_type_name(typename: str) -> str:
    """``sensor_msgs/msg/Image`` -> ``sensor_msgs::msg::dds_::Image_`` (the type chunk of keys and tokens)."""
    m = _TYPE_NAME.match(typename) if isinstance(typename, str) else None
    if m is None:
        raise ConfigError(f"ROS message type must look like 'pkg/msg/Name', got {typename!r}")
    return f"{m.group(1)}::msg::dds_::{m.group(2)}_"


def data_key(domain: int, topic: str, typename: str, type_hash: str) -> str:
    """The key a publisher puts its samples on."""
    validate_domain(domain)
    return f"{domain}/{validate_topic(topic)[1:]}/{dds_type_name(typename)}/{type_hash}"


def data_wildcard(domain: int, topic: str, typename: str) -> str:
    """The data key with ``*`` as hash: matches Jazzy's RIHS01 hash and Humble's ``TypeHashNotSupported``."""
    return data_key(domain, topic, typename, "*")


@dataclass(frozen=True)
class Qos:
    """A ROS QoS profile as rmw_zenoh writes it into endpoint tokens (defaults: the ROS defaults, depth 10).

    Durations are ``(seconds, nanoseconds)`` pairs; ``None`` is infinite (the ROS default).
    ``reliability`` is RELIABLE or BEST_EFFORT, ``durability`` VOLATILE or TRANSIENT_LOCAL,
    ``history`` KEEP_LAST or KEEP_ALL, ``liveliness`` AUTOMATIC or MANUAL_BY_TOPIC.
    """

    reliability: int = RELIABLE
    durability: int = VOLATILE
    history: int = KEEP_LAST
    depth: int = 10
    deadline: tuple[int, int] | None = None
    lifespan: tuple[int, int] | None = None
    liveliness: int = AUTOMATIC
    liveliness_lease: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        for field, value, allowed in (
            ("reliability", self.reliability, (RELIABLE, BEST_EFFORT)),
            ("durability", self.durability, (TRANSIENT_LOCAL, VOLATILE)),
            ("history", self.history, (KEEP_LAST, KEEP_ALL)),
            ("liveliness", self.liveliness, (AUTOMATIC, MANUAL_BY_TOPIC)),
        ):
            if value not in allowed or isinstance(value, bool):
                raise ConfigError(f"QoS {field} must be one of {allowed}, got {value!r}")
        if isinstance(self.depth, bool) or not isinstance(self.depth, int) or not 0 <= self.depth < 2**31:
            raise ConfigError(f"QoS depth must be an integer >= 0, got {self.depth!r}")
        if self.history == KEEP_LAST and self.depth == 0:
            raise ConfigError("QoS depth must be >= 1 with KEEP_LAST history")
        for field in ("deadline", "lifespan", "liveliness_lease"):
            value = getattr(self, field)
            if value is None:
                continue
            ok = (
                isinstance(value, tuple)
                and len(value) == 2
                and all(isinstance(v, int) and not isinstance(v, bool) for v in value)
                and 0 <= value[0] < _MAX_DURATION_S
                and 0 <= value[1] < 10**9
            )
            if not ok:
                raise ConfigError(f"QoS {field} must be None or (seconds, nanoseconds), got {value!r}")

    @property
    def best_effort(self) -> bool:
        return self.reliability == BEST_EFFORT

    def chunk(self) -> str:
        """The QoS chunk of an endpoint token, e.g. ``::,10:,:,:,,`` for the defaults."""

        def enum(value: int, default: int) -> str:
            return "" if value == default else str(value)

        def duration(value: tuple[int, int] | None) -> str:
            return "," if value is None else f"{value[0]},{value[1]}"

        depth = "" if self.depth == _DEFAULT_DEPTH else str(self.depth)
        return (
            f"{enum(self.reliability, RELIABLE)}:{enum(self.durability, VOLATILE)}:"
            f"{enum(self.history, KEEP_LAST)},{depth}:{duration(self.deadline)}:"
            f"{duration(self.lifespan)}:{enum(self.liveliness, AUTOMATIC)},{duration(self.liveliness_lease)}"
        )


def node_token(
    domain: int, zid: str, node_id: int, namespace: str, node_name: str, enclave: str = "/"
) -> str:
    """The liveliness token that makes a node visible to ``ros2 node list``."""
    validate_domain(domain)
    return (
        f"{LIVELINESS_PREFIX}/{domain}/{zid}/{node_id}/{node_id}/NN/{mangle(enclave)}/"
        f"{mangle(validate_namespace(namespace))}/{validate_node_name(node_name)}"
    )


def endpoint_token(
    kind: str,
    domain: int,
    zid: str,
    node_id: int,
    entity_id: int,
    namespace: str,
    node_name: str,
    topic: str,
    typename: str,
    type_hash: str,
    qos: Qos,
    enclave: str = "/",
) -> str:
    """The liveliness token of a publisher (``kind`` ``MP``) or subscriber (``MS``) of ``topic``."""
    if kind not in ("MP", "MS"):
        raise ConfigError(f"endpoint kind must be 'MP' or 'MS', got {kind!r}")
    validate_domain(domain)
    return (
        f"{LIVELINESS_PREFIX}/{domain}/{zid}/{node_id}/{entity_id}/{kind}/{mangle(enclave)}/"
        f"{mangle(validate_namespace(namespace))}/{validate_node_name(node_name)}/"
        f"{mangle(validate_topic(topic))}/{dds_type_name(typename)}/{type_hash}/{qos.chunk()}"
    )
