"""Zenoh client of sonar-proposals: typed publishers and subscribers (zenoh-python 1.x).

Session set-up (configuration, flags, reconnection back-off) is in :mod:`.session`. Every receiver
of a sample (these subscribers, the service) decodes it with :func:`decode_sample`. A subscriber
without callback is read with ``get(timeout)``: the next message, None on timeout, and
:class:`~.errors.SubscriberClosed` once it is closed and drained (iterating over it stops there).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable, Iterator
from dataclasses import replace
from typing import Any, Generic, TypeVar

import numpy as np
import zenoh

from .errors import DecodeError, SubscriberClosed
from .keys import (
    DEFAULT_PREFIX,
    frame_key,
    frames_wildcard,
    proposals_key,
    proposals_wildcard,
    service_id_from_key,
    sonar_id_from_key,
    status_key,
    status_wildcard,
    validate_id,
)
from .messages import FanGeometry, Frame, ProposalSet, Status
from .wire import Message, decode_frame, decode_proposal_set, decode_status, encode_frame, encode_message

__all__ = [
    "FramePublisher",
    "FrameSubscriber",
    "ProposalPublisher",
    "ProposalSubscriber",
    "StatusPublisher",
    "StatusSubscriber",
    "answered_by",
    "decode_sample",
]

logger = logging.getLogger(__name__)
T = TypeVar("T", Frame, ProposalSet, Status)
MAX_KEYED_PUBLISHERS = 64  # Zenoh publishers a ProposalPublisher or StatusPublisher keeps (one per key)
# message kind -> (decoder, id-from-key function, attribute holding that id in the payload)
_KINDS: dict[str, tuple[Callable[[bytes | bytearray | memoryview], Any], Callable[[str, str], str], str]] = {
    "frame": (decode_frame, sonar_id_from_key, "sonar_id"),
    "proposals": (decode_proposal_set, sonar_id_from_key, "sonar_id"),
    "status": (decode_status, service_id_from_key, "service_id"),
}


def decode_sample(kind: str, key: str, payload: bytes | bytearray | memoryview, prefix: str) -> Message:
    """Decode the payload of a sample received on ``key`` and check it against the key.

    ``kind`` is ``"frame"``, ``"proposals"`` or ``"status"``. Raises :class:`DecodeError` if the
    payload is not a valid message of that kind, if ``key`` is not a key of that kind under
    ``prefix``, or if the id in the payload (sonar_id / service_id) differs from the key's.
    """
    decode, id_of_key, id_attr = _KINDS[kind]
    msg = decode(payload)
    try:
        key_id = id_of_key(key, prefix)
    except ValueError as exc:
        raise DecodeError(f"not a {kind} key: {exc}") from None
    msg_id = getattr(msg, id_attr)
    if key_id != msg_id:
        raise DecodeError(f"id {msg_id!r} in the payload does not match the key's {key_id!r}")
    return msg


def answered_by(sample: Any) -> str | None:
    """The service id a ProposalSet sample carries as its attachment, or None (none, or not a valid id)."""
    att = sample.attachment
    if att is None:
        return None
    try:
        return validate_id(att.to_bytes().decode("utf-8"), "service id")
    except (UnicodeDecodeError, ValueError):
        return None


def _undeclare(entity: Any) -> None:
    """Undeclare a Zenoh entity; an entity already undeclared (or whose session closed) is fine."""
    try:
        entity.undeclare()
    except zenoh.ZError as exc:
        logger.debug("undeclare: %s", exc)


class _Closing:
    def close(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def __enter__(self) -> Any:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class FramePublisher(_Closing):
    """Publishes the frames of one sonar on ``{prefix}/{sonar_id}/frame``.

    ``publisher_options`` go to ``session.declare_publisher`` (e.g. ``congestion_control``).
    """

    def __init__(
        self, session: zenoh.Session, sonar_id: str, prefix: str = DEFAULT_PREFIX, **publisher_options: Any
    ):
        self.sonar_id = sonar_id
        self.key = frame_key(sonar_id, prefix)
        self._next_seq = 0
        self._publisher = session.declare_publisher(self.key, **publisher_options)

    def publish(
        self,
        image: np.ndarray,
        seq: int | None = None,
        stamp_ns: int | None = None,
        geometry: FanGeometry | None = None,
    ) -> Frame:
        """Encode and publish ``image``; ``seq`` defaults to one more than the last, ``stamp_ns`` to now.

        Returns the Frame sent. Raises ``EncodeError`` (nothing is sent) if the frame is invalid.
        """
        seq = self._next_seq if seq is None else seq
        frame = Frame(seq, time.time_ns() if stamp_ns is None else stamp_ns, self.sonar_id, image, geometry)
        self._publisher.put(encode_frame(frame))
        self._next_seq = int(seq) + 1
        return frame

    @property
    def matching(self) -> bool:
        """Whether a subscriber to this publisher's key is known now."""
        status: Any = self._publisher.matching_status  # a MatchingStatus (zenoh's stub says bool)
        return bool(status.matching)

    def wait_for_subscriber(self, timeout: float, stop: threading.Event | None = None) -> bool:
        """Wait up to ``timeout`` s (or until ``stop`` is set) for a subscriber; returns :attr:`matching`."""
        deadline = time.monotonic() + max(0.0, timeout)
        while not self.matching and time.monotonic() < deadline and not (stop is not None and stop.is_set()):
            time.sleep(0.02)
        return self.matching

    def close(self) -> None:
        """Undeclare the publisher (idempotent; a no-op if the session is already closed)."""
        _undeclare(self._publisher)


class _KeyedPublisher(_Closing):
    def __init__(
        self,
        session: zenoh.Session,
        key_of: Callable[[Any], str],
        options: dict[str, Any],
        attachment: bytes | None = None,
    ):
        self._session, self._key_of, self._options = session, key_of, options
        self._attachment = attachment
        self._publishers: OrderedDict[str, zenoh.Publisher] = OrderedDict()

    def publish(self, msg: Any) -> None:
        data = encode_message(msg)
        key = self._key_of(msg)
        pub = self._publishers.get(key)
        if pub is None:
            pub = self._publishers[key] = self._session.declare_publisher(key, **self._options)
            if len(self._publishers) > MAX_KEYED_PUBLISHERS:  # ids come and go: bounded, oldest out
                _undeclare(self._publishers.popitem(last=False)[1])
        else:
            self._publishers.move_to_end(key)
        if self._attachment is None:
            pub.put(data)
        else:
            pub.put(data, attachment=self._attachment)

    def close(self) -> None:
        for pub in self._publishers.values():
            _undeclare(pub)
        self._publishers.clear()


class ProposalPublisher(_KeyedPublisher):
    """Publishes ProposalSets on ``{prefix}/{pset.sonar_id}/proposals`` (one Zenoh publisher per sonar).

    ``service_id`` (as the service does) goes with every sample as its Zenoh attachment, UTF-8: it
    says which service answered (PROTOCOL.md section 8); a :class:`ProposalSubscriber` gives it as
    each set's ``answered_by`` (:func:`answered_by` reads it off a raw sample).
    """

    def __init__(
        self,
        session: zenoh.Session,
        prefix: str = DEFAULT_PREFIX,
        service_id: str | None = None,
        **publisher_options: Any,
    ):
        attachment = None if service_id is None else validate_id(service_id, "service id").encode()
        super().__init__(session, lambda m: proposals_key(m.sonar_id, prefix), publisher_options, attachment)

    def publish(self, msg: ProposalSet) -> None:
        """Encode and publish ``msg``; raises ``EncodeError`` (nothing sent) if it is invalid."""
        if not isinstance(msg, ProposalSet):
            raise TypeError(f"expected a ProposalSet, got {type(msg).__name__}")
        super().publish(msg)


class StatusPublisher(_KeyedPublisher):
    """Publishes Status messages on ``{prefix}/service/{status.service_id}/status``."""

    def __init__(self, session: zenoh.Session, prefix: str = DEFAULT_PREFIX, **publisher_options: Any):
        super().__init__(session, lambda m: status_key(m.service_id, prefix), publisher_options)

    def publish(self, msg: Status) -> None:
        """Encode and publish ``msg``; raises ``EncodeError`` (nothing sent) if it is invalid."""
        if not isinstance(msg, Status):
            raise TypeError(f"expected a Status, got {type(msg).__name__}")
        super().publish(msg)


class _Subscriber(_Closing, Generic[T]):
    """Decodes samples; delivers to a callback or to a bounded queue. Never raises from Zenoh's thread."""

    def __init__(
        self,
        session: zenoh.Session,
        key_expr: str,
        prefix: str,
        kind: str,
        callback: Callable[[T], Any] | None,
        latest_only: bool,
        queue_size: int,
    ):
        if queue_size < 1:
            raise ValueError(f"queue_size must be >= 1, got {queue_size}")
        if kind not in _KINDS:
            raise ValueError(f"unknown message kind {kind!r}")
        self.key_expr, self._prefix, self._kind = key_expr, prefix, kind
        self._callback: Callable[[Any], Any] | None = callback
        self._queue: deque[Any] = deque()
        self._maxlen = 1 if latest_only else queue_size
        self._cond = threading.Condition()
        self._closed = False
        self.received = 0  #: messages decoded and accepted
        self.dropped = 0  #: undelivered messages discarded because the queue was full
        self.errors = 0  #: malformed messages (decode failure or key/payload id mismatch)
        self.callback_errors = 0  #: exceptions raised by the user callback
        self.last_error: str | None = None
        self._sub = session.declare_subscriber(key_expr, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        if sample.kind != zenoh.SampleKind.PUT:
            return
        try:
            msg = decode_sample(self._kind, key, sample.payload.to_bytes(), self._prefix)
            if isinstance(msg, ProposalSet):  # who answered: the sample's attachment
                msg = replace(msg, answered_by=answered_by(sample))
        except Exception as exc:  # noqa: BLE001 - a bad message must never kill the subscriber
            with self._cond:
                self.errors += 1
                self.last_error = f"{key}: {exc}"
                n = self.errors
            if n <= 10 or n % 1000 == 0:
                if isinstance(exc, DecodeError):
                    logger.warning("malformed message #%d on %s: %s", n, key, exc)
                else:  # not the message's fault: a bug, shown with its traceback
                    logger.error("cannot decode message #%d on %s", n, key, exc_info=exc)
            return
        with self._cond:
            self.received += 1
            if self._callback is None:
                if len(self._queue) >= self._maxlen:
                    self._queue.popleft()
                    self.dropped += 1
                self._queue.append(msg)
                self._cond.notify()
                return
        try:
            self._callback(msg)
        except Exception:  # noqa: BLE001
            self.callback_errors += 1
            logger.exception("subscriber callback failed on %s", key)

    def get(self, timeout: float | None = None) -> T | None:
        """Next undelivered message, waiting up to ``timeout`` s (None: until one arrives or close()).

        Returns None on timeout. Once closed, the messages still queued come first, then
        :class:`~.errors.SubscriberClosed` is raised (also in a ``get()`` waiting when :meth:`close`
        is called). Only for subscribers without callback (``RuntimeError`` otherwise).
        """
        if self._callback is not None:
            raise RuntimeError("get() is not available on a subscriber with a callback")
        with self._cond:
            self._cond.wait_for(lambda: self._queue or self._closed, timeout)
            if self._queue:
                return self._queue.popleft()
            if self._closed:
                raise SubscriberClosed(f"subscriber on {self.key_expr} is closed")
            return None

    def __iter__(self) -> Iterator[T]:
        return self

    def __next__(self) -> T:
        """The next message, waiting as long as it takes; stops once closed and drained."""
        try:
            msg = self.get()
        except SubscriberClosed:
            raise StopIteration from None
        if msg is None:  # not reached: get() without a timeout waits for a message or close()
            raise StopIteration
        return msg

    def close(self) -> None:
        """Undeclare the Zenoh subscriber and wake blocked ``get()`` calls (idempotent)."""
        with self._cond:
            if self._closed:
                return
            self._closed = True
            self._cond.notify_all()
        _undeclare(self._sub)


class FrameSubscriber(_Subscriber[Frame]):
    """Frames of one sonar, or of every sonar with ``sonar_id="*"`` (see :class:`ProposalSubscriber`)."""

    def __init__(
        self,
        session: zenoh.Session,
        sonar_id: str = "*",
        prefix: str = DEFAULT_PREFIX,
        callback: Callable[[Frame], Any] | None = None,
        latest_only: bool = False,
        queue_size: int = 8,
    ):
        key = frames_wildcard(prefix) if sonar_id == "*" else frame_key(sonar_id, prefix)
        super().__init__(session, key, prefix, "frame", callback, latest_only, queue_size)


class ProposalSubscriber(_Subscriber[ProposalSet]):
    """ProposalSets of one sonar, or of every sonar with ``sonar_id="*"``.

    With ``callback`` each decoded set is passed to it (on a Zenoh callback thread). Without, the
    subscriber is an iterator and has ``get(timeout)`` (None on timeout, ``SubscriberClosed`` once
    closed and drained); undelivered sets wait in a queue of
    ``queue_size`` (1 with ``latest_only``, keeping only the newest); when it is full the oldest is
    discarded and ``dropped`` counts it. Malformed payloads (or a payload sonar_id that differs from
    the key's) are logged and counted in ``errors`` / ``last_error``, never raised. Each set's
    ``answered_by`` is the id of the service that answered (the sample's attachment), or None.
    """

    def __init__(
        self,
        session: zenoh.Session,
        sonar_id: str = "*",
        prefix: str = DEFAULT_PREFIX,
        callback: Callable[[ProposalSet], Any] | None = None,
        latest_only: bool = False,
        queue_size: int = 64,
    ):
        key = proposals_wildcard(sonar_id, prefix)
        super().__init__(session, key, prefix, "proposals", callback, latest_only, queue_size)


class StatusSubscriber(_Subscriber[Status]):
    """Status of one service, or of every service with ``service_id="*"`` (see :class:`ProposalSubscriber`)."""

    def __init__(
        self,
        session: zenoh.Session,
        service_id: str = "*",
        prefix: str = DEFAULT_PREFIX,
        callback: Callable[[Status], Any] | None = None,
        latest_only: bool = False,
        queue_size: int = 64,
    ):
        key = status_wildcard(service_id, prefix)
        super().__init__(session, key, prefix, "status", callback, latest_only, queue_size)
