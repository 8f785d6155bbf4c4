"""A ROS 2 node on an existing Zenoh session, the way rmw_zenoh (Jazzy and later) makes one.

:class:`RosParticipant` declares the node's liveliness token (``ros2 node list``); its
:meth:`~RosParticipant.publisher` and :meth:`~RosParticipant.subscriber` declare the Zenoh
publisher / subscriber and their ``MP`` / ``MS`` tokens (``ros2 topic list -t``, ``ros2 topic info -v``;
rmw_zenoh publishers of types with ``uint8[]`` fields on the newest releases publish only once they
see an ``MS`` token). Every sample put by a :class:`RosPublisher` carries the 33-byte attachment with
the publisher's GID (:mod:`.attachment`). A :class:`RosSubscriber` listens with ``*`` in the hash
chunk, so Humble's ``TypeHashNotSupported`` keys arrive as well as Jazzy's RIHS01 ones.

Node and entity ids come from one counter per process, so two participants on one session never
share an id. Callbacks run on Zenoh's threads: keep them short (hand the payload to a worker).
Only VOLATILE durability is offered: a TRANSIENT_LOCAL endpoint would need rmw_zenoh's advanced
publisher cache and history queries. ``zenoh`` is imported when an endpoint is declared.
"""

from __future__ import annotations

import itertools
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ..errors import ConfigError, SourceError
from .attachment import Attachment, SequenceCounter, decode, gid_of_token
from .msgtypes import TYPE_HASHES
from .names import (
    BEST_EFFORT,
    KEEP_ALL,
    TRANSIENT_LOCAL,
    Qos,
    data_key,
    data_wildcard,
    domain_from_env,
    endpoint_token,
    node_token,
    validate_domain,
    validate_namespace,
    validate_node_name,
    validate_topic,
)

__all__ = ["Received", "RosPublisher", "RosSubscriber", "RosParticipant"]

_ids = itertools.count()
_ids_lock = threading.Lock()


def _next_id() -> int:
    with _ids_lock:
        return next(_ids)


def _type_hash(typename: str, type_hash: str | None) -> str:
    if type_hash is not None:
        return type_hash
    try:
        return TYPE_HASHES[typename]
    except KeyError:
        raise ConfigError(f"no RIHS01 hash known for ROS type {typename!r}; pass type_hash") from None


def _check_qos(qos: Qos) -> Qos:
    if not isinstance(qos, Qos):
        raise ConfigError(f"qos must be a Qos, got {type(qos).__name__}")
    if qos.durability == TRANSIENT_LOCAL:
        raise ConfigError("TRANSIENT_LOCAL durability is not supported here; use VOLATILE")
    return qos


@dataclass(frozen=True)
class Received:
    """One sample from a ROS publisher: ``key``, CDR ``payload``, and the decoded ``attachment``, or
    ``attachment`` None and ``error`` the one-line reason (rmw_zenoh itself drops such samples)."""

    key: str
    payload: bytes
    attachment: Attachment | None
    error: SourceError | None

    @property
    def type_hash(self) -> str:
        """The key's hash chunk: a ``RIHS01_...`` hash, or ``TypeHashNotSupported`` from Humble."""
        return self.key.rsplit("/", 1)[-1]


class _Endpoint:
    """A Zenoh publisher or subscriber with its liveliness token; closing undeclares both, once."""

    _lock: threading.Lock
    _closed: bool
    _token: Any
    _entity: Any

    def close(self) -> None:
        """Undeclare the token, then the Zenoh entity (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._token.undeclare()
            self._entity.undeclare()


class RosPublisher(_Endpoint):
    """A ROS publisher: :meth:`put` sends CDR bytes with a fresh attachment (thread-safe)."""

    def __init__(self, session: Any, key: str, token: str, qos: Qos):
        import zenoh

        self.key, self.token, self.qos = key, token, qos
        self.gid = gid_of_token(token)
        self._counter = SequenceCounter(self.gid)
        self._lock = threading.Lock()
        block = qos.reliability != BEST_EFFORT and qos.history == KEEP_ALL
        self._entity = session.declare_publisher(
            key,
            reliability=zenoh.Reliability.BEST_EFFORT if qos.best_effort else zenoh.Reliability.RELIABLE,
            congestion_control=zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP,
        )
        self._token = session.liveliness().declare_token(token)
        self._closed = False

    def put(self, payload: bytes | bytearray | memoryview, timestamp_ns: int | None = None) -> Attachment:
        """Publish one CDR payload; returns the attachment sent with it (``timestamp_ns`` defaults to now)."""
        with self._lock:
            if self._closed:
                raise ConfigError(f"ROS publisher on {self.key} is closed")
            att = self._counter.next(timestamp_ns)
            self._entity.put(bytes(payload), attachment=att.encode())
        return att


class RosSubscriber(_Endpoint):
    """A ROS subscriber: ``callback(Received)`` for each sample put on the topic, from any ROS distro."""

    def __init__(self, session: Any, key: str, token: str, callback: Callable[[Received], None]):
        import zenoh

        self.key, self.token = key, token
        put = zenoh.SampleKind.PUT

        def on_sample(sample: Any) -> None:
            if sample.kind != put:
                return
            raw = sample.attachment
            try:
                att, err = decode(None if raw is None else raw.to_bytes()), None
            except SourceError as exc:
                att, err = None, exc
            callback(Received(str(sample.key_expr), sample.payload.to_bytes(), att, err))

        self._entity = session.declare_subscriber(key, on_sample)
        self._token = session.liveliness().declare_token(token)
        self._closed = False
        self._lock = threading.Lock()


class RosParticipant:
    """One ROS 2 node (``namespace``/``node_name``) on ``session``; a context manager.

    ``domain`` defaults to ``$ROS_DOMAIN_ID`` (or 0). Closing it closes its endpoints, then the node token.
    """

    def __init__(
        self,
        session: Any,
        node_name: str,
        namespace: str = "/",
        domain: int | None = None,
        enclave: str = "/",
    ):
        self.node_name = validate_node_name(node_name)
        self.namespace = validate_namespace(namespace)
        self.enclave = validate_namespace(enclave)
        self.domain = domain_from_env() if domain is None else validate_domain(domain)
        self._session = session
        self.zid = str(session.info.zid())
        self.node_id = _next_id()
        self.token = node_token(
            self.domain, self.zid, self.node_id, self.namespace, self.node_name, self.enclave
        )
        self._endpoints: list[RosPublisher | RosSubscriber] = []
        self._lock = threading.Lock()
        self._node = session.liveliness().declare_token(self.token)
        self._closed = False

    def _endpoint_token(self, kind: str, topic: str, typename: str, type_hash: str, qos: Qos) -> str:
        return endpoint_token(
            kind,
            self.domain,
            self.zid,
            self.node_id,
            _next_id(),
            self.namespace,
            self.node_name,
            topic,
            typename,
            type_hash,
            qos,
            self.enclave,
        )

    def _add(self, endpoint: RosPublisher | RosSubscriber) -> None:
        with self._lock:
            closed = self._closed
            if not closed:
                self._endpoints.append(endpoint)
        if closed:
            endpoint.close()
            raise ConfigError(f"ROS node {self.node_name!r} is closed")

    def publisher(
        self, topic: str, typename: str, qos: Qos | None = None, type_hash: str | None = None
    ) -> RosPublisher:
        """Declare a publisher of ``typename`` (e.g. ``vision_msgs/msg/Detection2DArray``) on ``topic``.

        ``type_hash`` defaults to the constant of :data:`.msgtypes.TYPE_HASHES`; ``qos`` to ``Qos()``
        (reliable, volatile, keep last 10)."""
        qos = _check_qos(Qos() if qos is None else qos)
        type_hash = _type_hash(typename, type_hash)
        key = data_key(self.domain, validate_topic(topic), typename, type_hash)
        pub = RosPublisher(
            self._session, key, self._endpoint_token("MP", topic, typename, type_hash, qos), qos
        )
        self._add(pub)
        return pub

    def subscriber(
        self,
        topic: str,
        typename: str,
        callback: Callable[[Received], None],
        qos: Qos | None = None,
        type_hash: str | None = None,
    ) -> RosSubscriber:
        """Declare a subscriber of ``typename`` on ``topic`` (any hash); ``callback`` runs on a Zenoh thread."""
        qos = _check_qos(Qos() if qos is None else qos)
        type_hash = _type_hash(typename, type_hash)
        key = data_wildcard(self.domain, validate_topic(topic), typename)
        sub = RosSubscriber(
            self._session, key, self._endpoint_token("MS", topic, typename, type_hash, qos), callback
        )
        self._add(sub)
        return sub

    def close(self) -> None:
        """Close every endpoint, then undeclare the node token (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            endpoints, self._endpoints = self._endpoints, []
        for endpoint in endpoints:
            endpoint.close()
        self._node.undeclare()

    def __enter__(self) -> RosParticipant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
