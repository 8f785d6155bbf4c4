"""Version-independent parts of the codec: the frozen common header, value checks and the bounds-checked reader.

The 8-byte header (magic, version, type, flags) is the same in every wire-format version (PROTOCOL.md
section 2), so it lives here; each version's body layouts live in their own module (:mod:`.v1`).
"""

from __future__ import annotations

import struct
from typing import Any

import numpy as np

from .errors import DecodeError, EncodeError
from .keys import validate_id
from .messages import MAGIC, MAX_STRING

HEADER = struct.Struct("<4sBBH")  # magic, version, type, flags
HEADER_SIZE = HEADER.size
"""Bytes in the common header: magic (4), version u8, message type u8, flags u16."""

_U64_MAX = 2**64 - 1


# ----------------------------------------------------------------------------- encoding helpers


def pack_header(version: int, msg_type: int, flags: int) -> bytes:
    return HEADER.pack(MAGIC, version, msg_type, flags)


def u64(value: Any, what: str) -> int:
    """``value`` as an int in [0, 2**64 - 1]; EncodeError otherwise (bool is refused)."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or not 0 <= int(value) <= _U64_MAX:
        raise EncodeError(f"{what} must be an int in [0, 2**64 - 1], got {value!r}")
    return int(value)


def utf8(value: Any, what: str, is_id: bool = False) -> bytes:
    """``value`` (a str of at most MAX_STRING UTF-8 bytes; a valid id with ``is_id``) as UTF-8."""
    if not isinstance(value, str):
        raise EncodeError(f"{what} must be a str, got {type(value).__name__}")
    try:
        raw = value.encode("utf-8")
    except UnicodeEncodeError as exc:
        raise EncodeError(f"{what} is not encodable as UTF-8: {exc}") from None
    if len(raw) > MAX_STRING:
        raise EncodeError(f"{what} is {len(raw)} UTF-8 bytes, above the limit MAX_STRING={MAX_STRING}")
    if is_id:
        try:
            validate_id(value, what)
        except ValueError as exc:
            raise EncodeError(str(exc)) from None
    return raw


def f32_array(value: Any, what: str, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as a contiguous little-endian float32 array of ``shape`` (from any float dtype)."""
    arr = np.asarray(value)
    if arr.dtype.kind != "f":
        raise EncodeError(f"{what} must be a floating-point array (float32), got dtype {arr.dtype}")
    if arr.shape != shape:
        raise EncodeError(f"{what} must have shape {shape}, got {arr.shape}")
    with np.errstate(over="ignore", invalid="ignore"):
        return np.ascontiguousarray(arr, dtype=np.dtype("<f4"))


def to_float(value: Any, what: str) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        raise EncodeError(f"{what} must be a float, got {value!r}") from None


# ----------------------------------------------------------------------------- decoding


class Reader:
    """Bounds-checked cursor over one message."""

    def __init__(self, buf: bytes | bytearray | memoryview) -> None:
        try:
            self.mv = memoryview(buf).cast("B")
        except TypeError as exc:
            raise DecodeError(f"cannot read a {type(buf).__name__} as bytes: {exc}") from None
        self.immutable = isinstance(self.mv.obj, bytes)
        self.pos = 0

    @property
    def left(self) -> int:
        return len(self.mv) - self.pos

    def need(self, n: int, what: str) -> None:
        if n > self.left:
            raise DecodeError(f"truncated {what}: need {n} bytes at offset {self.pos}, only {self.left} left")

    def unpack(self, st: struct.Struct, what: str) -> tuple[Any, ...]:
        self.need(st.size, what)
        out = st.unpack_from(self.mv, self.pos)
        self.pos += st.size
        return out

    def string(self, length: int, what: str, is_id: bool = False) -> str:
        if length > MAX_STRING:
            raise DecodeError(f"{what} length {length} is above the limit MAX_STRING={MAX_STRING}")
        self.need(length, what)
        raw = bytes(self.mv[self.pos : self.pos + length])
        self.pos += length
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise DecodeError(f"{what} is not valid UTF-8: {exc}") from None
        if is_id:
            try:
                validate_id(text, what)
            except ValueError as exc:
                raise DecodeError(str(exc)) from None
        return text

    def array(self, dtype: np.dtype, count: int, what: str) -> np.ndarray:
        self.need(count * dtype.itemsize, what)
        if count == 0:
            arr = np.empty(0, dtype=dtype.newbyteorder("="))
        else:
            arr = np.frombuffer(self.mv, dtype=dtype, count=count, offset=self.pos)
            arr = arr.astype(dtype.newbyteorder("="), copy=not self.immutable)
        self.pos += count * dtype.itemsize
        arr.flags.writeable = False
        return arr

    def finish(self, what: str) -> None:
        if self.left:
            raise DecodeError(f"{self.left} trailing bytes after the {what}")
