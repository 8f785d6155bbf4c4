"""Wire format v1, key expressions and Zenoh client of sonar-proposals (spec: PROTOCOL.md).

Importing this package loads only numpy and the standard library: the Zenoh client classes
(:mod:`.client`) and session set-up (:mod:`.session`) are imported on first use of one of their names.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from . import keys
from .codec import HEADER_SIZE
from .errors import DecodeError, EncodeError, ProtocolError, SubscriberClosed, ZenohConfigError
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
    validate_prefix,
)
from .messages import (
    FLAG_GEOMETRY,
    FLAG_RANGE_BEARING,
    MAGIC,
    MAX_HEIGHT,
    MAX_LINK_BYTES,
    MAX_MESSAGE_BYTES,
    MAX_PIXELS,
    MAX_PROPOSALS,
    MAX_STRING,
    MAX_WIDTH,
    VERSION,
    FanGeometry,
    Frame,
    MessageType,
    PixelType,
    ProposalSet,
    Status,
)
from .wire import (
    Message,
    decode_any,
    decode_frame,
    decode_proposal_set,
    decode_status,
    encode_frame,
    encode_message,
    encode_proposal_set,
    encode_status,
)

# The names of .client and .session (both import zenoh), imported on first use; each tuple is that
# module's __all__ (tests/protocol/test_package.py checks it), which static checkers read below.
_LAZY = {
    ".client": (
        "FramePublisher",
        "FrameSubscriber",
        "ProposalPublisher",
        "ProposalSubscriber",
        "StatusPublisher",
        "StatusSubscriber",
        "answered_by",
        "decode_sample",
    ),
    ".session": (
        "DEFAULT_CONNECT_RETRY",
        "add_zenoh_arguments",
        "config_from_args",
        "make_config",
        "open_session",
        "session_from_args",
    ),
}
_LAZY_MODULES = {"client": ".client", "session": ".session"}
_MODULE_OF = {name: module for module, names in _LAZY.items() for name in names}

if TYPE_CHECKING:
    from . import client as client
    from . import session as session
    from .client import *  # noqa: F403 - the names of _LAZY[".client"]
    from .session import *  # noqa: F403 - the names of _LAZY[".session"]


def __getattr__(name: str) -> Any:
    """Import :mod:`.client` / :mod:`.session` (and so zenoh) only when one of their names is first used."""
    if name in _LAZY_MODULES:
        return importlib.import_module(_LAZY_MODULES[name], __name__)
    if name in _MODULE_OF:
        return getattr(importlib.import_module(_MODULE_OF[name], __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_MODULE_OF) | set(_LAZY_MODULES))


__all__ = [
    "DEFAULT_PREFIX",
    "FLAG_GEOMETRY",
    "FLAG_RANGE_BEARING",
    "HEADER_SIZE",
    "MAGIC",
    "MAX_HEIGHT",
    "MAX_LINK_BYTES",
    "MAX_MESSAGE_BYTES",
    "MAX_PIXELS",
    "MAX_PROPOSALS",
    "MAX_STRING",
    "MAX_WIDTH",
    "VERSION",
    "DecodeError",
    "EncodeError",
    "FanGeometry",
    "Frame",
    "Message",
    "MessageType",
    "PixelType",
    "ProposalSet",
    "ProtocolError",
    "Status",
    "SubscriberClosed",
    "ZenohConfigError",
    "decode_any",
    "decode_frame",
    "decode_proposal_set",
    "decode_status",
    "encode_frame",
    "encode_message",
    "encode_proposal_set",
    "encode_status",
    "frame_key",
    "frames_wildcard",
    "keys",
    "proposals_key",
    "proposals_wildcard",
    "service_id_from_key",
    "sonar_id_from_key",
    "status_key",
    "status_wildcard",
    "validate_id",
    "validate_prefix",
]
__all__ += [*_LAZY_MODULES, *_MODULE_OF]  # imported on first use (zenoh)
