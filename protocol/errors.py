"""Exceptions raised by the sonar-proposals wire protocol."""

from __future__ import annotations

__all__ = ["ProtocolError", "DecodeError", "EncodeError", "SubscriberClosed", "ZenohConfigError"]


class ProtocolError(Exception):
    """Base class of every error raised by :mod:`sonar_proposals.protocol`."""


class DecodeError(ProtocolError):
    """A buffer is not a valid message of a version this decoder implements (the message names the problem)."""


class EncodeError(ProtocolError, ValueError):
    """A message cannot be encoded: wrong dtype or shape, a value out of range, an id too long, ..."""


class ZenohConfigError(ProtocolError):
    """The Zenoh session flags cannot make a configuration (unknown mode, a ``--cfg`` without KEY:VALUE)."""


class SubscriberClosed(ProtocolError):
    """``get()`` on a subscriber that is closed and has delivered every message it had queued (a
    ``get()`` waiting when :meth:`close` is called raises it too); iteration simply stops."""
