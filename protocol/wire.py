"""The codec's public functions: encoders and decoders dispatched by (version, message type).

Layouts and body codecs live in one module per wire-format version (:mod:`.v1`); the common header
and the bounds-checked reader in :mod:`.codec`. Decoders check every claimed size against the limits
and against the bytes actually present before they slice or allocate anything, and raise
:class:`DecodeError` naming the problem. Decoded arrays are read-only; when the input is ``bytes``
they are zero-copy views into it. A later version is added by registering its module in
:data:`VERSIONS`; messages are encoded in :data:`~.messages.VERSION` unless asked otherwise.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from . import v1
from .codec import HEADER, HEADER_SIZE, Reader, pack_header
from .errors import DecodeError, EncodeError
from .messages import MAGIC, MAX_MESSAGE_BYTES, VERSION, Frame, MessageType, ProposalSet, Status

Message = Frame | ProposalSet | Status
"""Any protocol message."""

VERSIONS: Mapping[int, Any] = {v1.LAYOUT.version: v1}
"""Wire-format version -> the module holding its LAYOUT, ENCODERS and DECODERS."""
LAYOUTS: Mapping[int, v1.Layout] = {v: m.LAYOUT for v, m in VERSIONS.items()}
ENCODERS: Mapping[tuple[int, MessageType], Callable[[Any], v1.Body]] = {
    (v, t): f for v, m in VERSIONS.items() for t, f in m.ENCODERS.items()
}
DECODERS: Mapping[tuple[int, MessageType], Callable[[Reader, int], Message]] = {
    (v, t): f for v, m in VERSIONS.items() for t, f in m.DECODERS.items()
}
_TYPE_OF: dict[type, MessageType] = {
    Frame: MessageType.FRAME,
    ProposalSet: MessageType.PROPOSAL_SET,
    Status: MessageType.STATUS,
}
_IMPLEMENTED = ", ".join(str(v) for v in sorted(VERSIONS))


def _encode(msg: Any, mtype: MessageType, version: int) -> bytes:
    encoder = ENCODERS.get((version, mtype))
    if encoder is None:
        raise EncodeError(
            f"cannot encode version {version!r} (this encoder implements version {_IMPLEMENTED})"
        )
    flags, parts = encoder(msg)
    return b"".join([pack_header(version, int(mtype), flags), *parts])


def encode_frame(msg: Frame, version: int = VERSION) -> bytes:
    """Encode a :class:`Frame`; raises :class:`EncodeError` if it is invalid."""
    return _encode(msg, MessageType.FRAME, version)


def encode_proposal_set(msg: ProposalSet, version: int = VERSION) -> bytes:
    """Encode a :class:`ProposalSet`; float arrays are converted to float32, anything invalid raises."""
    return _encode(msg, MessageType.PROPOSAL_SET, version)


def encode_status(msg: Status, version: int = VERSION) -> bytes:
    """Encode a :class:`Status`; latencies are stored as float32 (NaN allowed, otherwise finite >= 0)."""
    return _encode(msg, MessageType.STATUS, version)


def encode_message(msg: Message, version: int = VERSION) -> bytes:
    """Encode any message (dispatch on its Python type)."""
    for cls, mtype in _TYPE_OF.items():
        if isinstance(msg, cls):
            return _encode(msg, mtype, version)
    raise EncodeError(f"not a protocol message: {type(msg).__name__}")


def _read_header(r: Reader, expected: MessageType | None) -> tuple[int, MessageType, int]:
    if len(r.mv) < HEADER_SIZE:
        raise DecodeError(f"buffer of {len(r.mv)} bytes is shorter than the {HEADER_SIZE}-byte header")
    magic, version, mtype, flags = r.unpack(HEADER, "header")
    if magic != MAGIC:
        raise DecodeError(f"bad magic {magic!r}, expected {MAGIC!r}")
    layout = LAYOUTS.get(version)
    if layout is None:
        raise DecodeError(f"unsupported version {version} (this decoder implements version {_IMPLEMENTED})")
    if mtype not in layout.flags:
        raise DecodeError(f"unknown message type {mtype}")
    mtype = MessageType(mtype)
    if expected is not None and mtype != expected:
        raise DecodeError(
            f"wrong message type: expected {expected.value} ({expected.name}), got {mtype.value} ({mtype.name})"
        )
    if len(r.mv) > MAX_MESSAGE_BYTES:
        raise DecodeError(
            f"message of {len(r.mv)} bytes is above the limit MAX_MESSAGE_BYTES={MAX_MESSAGE_BYTES}"
        )
    unknown = flags & ~layout.flags[mtype]
    if unknown:
        raise DecodeError(f"unknown flag bits 0x{unknown:04x} for {mtype.name}")
    return version, mtype, flags


def _decode(buf: bytes | bytearray | memoryview, expected: MessageType | None) -> Any:
    r = Reader(buf)
    version, mtype, flags = _read_header(r, expected)
    return DECODERS[(version, mtype)](r, flags)


def decode_frame(buf: bytes | bytearray | memoryview) -> Frame:
    """Decode a Frame message; raises :class:`DecodeError` for anything else."""
    return _decode(buf, MessageType.FRAME)


def decode_proposal_set(buf: bytes | bytearray | memoryview) -> ProposalSet:
    """Decode a ProposalSet message; raises :class:`DecodeError` for anything else."""
    return _decode(buf, MessageType.PROPOSAL_SET)


def decode_status(buf: bytes | bytearray | memoryview) -> Status:
    """Decode a Status message; raises :class:`DecodeError` for anything else."""
    return _decode(buf, MessageType.STATUS)


def decode_any(buf: bytes | bytearray | memoryview) -> Message:
    """Decode a message of any type, dispatching on the header's version and type bytes."""
    return _decode(buf, None)
