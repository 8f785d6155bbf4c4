"""A small PNG reader and writer in numpy and zlib, so the runtime needs neither OpenCV nor Pillow.

Reads 8- and 16-bit grayscale, grayscale+alpha, RGB and RGBA images (non-interlaced); colour is
converted to gray with ITU-R 601 weights and alpha dropped. Writes 8-bit gray or RGB.

Hostile files fail with one ImageError line naming the file. Every chunk's CRC is checked; IHDR must
come first with 13 bytes and a legal bit depth / colour type; the size must be within the protocol's
frame limits (``MAX_WIDTH``, ``MAX_HEIGHT``, ``MAX_PIXELS``, the engine's too), checked before any
image data is inflated; the IDAT chunks must be consecutive and inflate (incrementally, never more than
the expected ``height * (stride + 1)`` bytes plus one) to exactly that size, with nothing after the
zlib stream; unknown critical chunks are refused, ancillary chunks skipped. Bytes after IEND are
ignored (many tools append data there), but :func:`read_png` never reads more than
:func:`max_file_bytes` for the declared size, and refuses FIFOs, devices and directories without
opening or blocking on them. Unfiltering (runtime/png_unfilter.py) is vectorised in numpy.
"""

from __future__ import annotations

import os
import stat
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..protocol import MAX_HEIGHT, MAX_PIXELS, MAX_WIDTH
from .errors import ImageError
from .png_unfilter import unfilter

_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_CHANNELS = {0: 1, 2: 3, 4: 2, 6: 4}
_LEGAL_DEPTHS = {0: (1, 2, 4, 8, 16), 2: (8, 16), 3: (1, 2, 4, 8), 4: (8, 16), 6: (8, 16)}
_MAX_CHUNK = 2**31 - 1
_HEAD = len(_SIGNATURE) + 8 + 13 + 4  # signature + the IHDR chunk
MAX_EXTRA_BYTES = 16 * 2**20
"""Allowance in :func:`max_file_bytes` for ancillary chunks (text, ICC profile, EXIF) and padding."""


@dataclass(frozen=True)
class PngHeader:
    """The IHDR fields this reader uses (validated: legal, supported, within the frame limits)."""

    width: int
    height: int
    depth: int
    colour: int

    @property
    def channels(self) -> int:
        return _CHANNELS[self.colour]

    @property
    def bpp(self) -> int:
        """Bytes per pixel (the filters' left-neighbour distance)."""
        return self.channels * self.depth // 8

    @property
    def raw_size(self) -> int:
        """Bytes of the inflated image data: one filter byte plus ``width * bpp`` per row."""
        return self.height * (self.width * self.bpp + 1)


def max_file_bytes(header: PngHeader) -> int:
    """Largest file a PNG with this header can legitimately be.

    The zlib stream is at its largest when stored uncompressed: 2 header bytes, 5 bytes per deflate
    block of at most 65535 bytes, 4 checksum bytes. Chunk framing may double it (IDAT chunks of 12
    data bytes or more), plus ``MAX_EXTRA_BYTES`` for ancillary chunks and bytes after IEND.
    """
    raw = header.raw_size
    stored = 2 + raw + 5 * (raw // 65535 + 1) + 4
    return _HEAD + 2 * stored + 12 + MAX_EXTRA_BYTES


def _parse_ihdr(body, name: str) -> PngHeader:
    if len(body) != 13:
        raise ImageError(f"{name}: IHDR chunk has {len(body)} bytes, expected 13")
    width, height, depth, colour, compression, filtering, interlace = struct.unpack(">IIBBBBB", body)
    if depth not in _LEGAL_DEPTHS.get(colour, ()):
        raise ImageError(f"{name}: invalid PNG bit depth {depth} for colour type {colour}")
    if colour not in _CHANNELS or depth not in (8, 16):
        raise ImageError(f"{name}: unsupported PNG colour type {colour} / bit depth {depth}")
    if compression != 0 or filtering != 0 or interlace not in (0, 1):
        raise ImageError(
            f"{name}: invalid PNG compression/filter/interlace method {compression}/{filtering}/{interlace}"
        )
    if interlace:
        raise ImageError(f"{name}: interlaced PNG is not supported")
    if not (0 < width <= MAX_WIDTH and 0 < height <= MAX_HEIGHT and width * height <= MAX_PIXELS):
        raise ImageError(
            f"{name}: PNG size {width}x{height} outside the frame limits "
            f"(1..{MAX_WIDTH} x 1..{MAX_HEIGHT}, at most {MAX_PIXELS} pixels)"
        )
    return PngHeader(width, height, depth, colour)


def _chunk_at(view: memoryview, pos: int, name: str) -> tuple[bytes, memoryview, int]:
    """Return ``(type, body, next position)`` of the chunk at ``pos``, its CRC checked."""
    if pos + 12 > len(view):
        raise ImageError(f"{name}: truncated PNG (file ends at byte {len(view)}, before IEND)")
    length, kind = struct.unpack_from(">I4s", view, pos)
    if not kind.isalpha() or not kind.isascii():
        raise ImageError(f"{name}: invalid PNG chunk type {kind!r} at byte {pos}")
    if length > _MAX_CHUNK:
        raise ImageError(
            f"{name}: PNG chunk {kind.decode()} at byte {pos} declares {length} bytes (> 2^31-1)"
        )
    end = pos + 12 + length
    if end > len(view):
        raise ImageError(f"{name}: truncated PNG chunk {kind.decode()} at byte {pos}")
    (crc,) = struct.unpack_from(">I", view, end - 4)
    if zlib.crc32(view[pos + 4 : end - 4]) != crc:
        raise ImageError(f"{name}: CRC mismatch in PNG chunk {kind.decode()} at byte {pos}")
    return kind, view[pos + 8 : end - 4], end


def _read_header(view: memoryview, name: str) -> PngHeader:
    if view[: len(_SIGNATURE)] != _SIGNATURE:
        raise ImageError(f"{name}: not a PNG file")
    if len(view) >= 16 and view[12:16] == b"IHDR":  # a wrong IHDR length, even in a short prefix
        (length,) = struct.unpack_from(">I", view, 8)
        if length != 13:
            raise ImageError(f"{name}: IHDR chunk has {length} bytes, expected 13")
    kind, body, _ = _chunk_at(view, len(_SIGNATURE), name)
    if kind != b"IHDR":
        raise ImageError(f"{name}: first PNG chunk is {kind.decode()}, not IHDR")
    return _parse_ihdr(body, name)


class _Inflater:
    """Inflate IDAT data into a buffer of exactly ``size`` bytes; more (or less) is an error."""

    def __init__(self, size: int, name: str):
        self.buf = np.empty(size, np.uint8)
        self._mem = self.buf.data
        self.got = 0
        self.name = name
        self._z = zlib.decompressobj()

    def feed(self, data) -> None:
        size = len(self.buf)
        while data:
            if self._z.eof:
                raise ImageError(f"{self.name}: PNG image data continues after the end of its zlib stream")
            try:
                piece = self._z.decompress(data, size + 1 - self.got)  # max_length >= 1 here
            except zlib.error as exc:
                raise ImageError(f"{self.name}: corrupt PNG image data ({exc})") from None
            if self.got + len(piece) > size:
                raise ImageError(
                    f"{self.name}: PNG image data inflates to more than the {size} bytes expected"
                )
            self._mem[self.got : self.got + len(piece)] = piece
            self.got += len(piece)
            data = self._z.unconsumed_tail or self._z.unused_data

    def finish(self) -> np.ndarray:
        size = len(self.buf)
        if self.got < size:
            state = "" if self._z.eof else " (zlib stream truncated)"
            raise ImageError(
                f"{self.name}: PNG image data inflates to {self.got} bytes, expected {size}{state}"
            )
        if not self._z.eof:
            raise ImageError(f"{self.name}: PNG image data truncated (zlib stream does not end)")
        return self.buf


def decode_png(data, name: str = "<bytes>") -> np.ndarray:
    """Decode PNG bytes to a 2-D array (uint8 or uint16 for 16-bit files)."""
    view = memoryview(data).cast("B")
    header = _read_header(view, name)
    inflater = _Inflater(header.raw_size, name)
    pos = _HEAD
    idat = "before"
    while True:
        kind, body, pos = _chunk_at(view, pos, name)
        if kind == b"IDAT":
            if idat == "after":
                raise ImageError(f"{name}: PNG IDAT chunks are not consecutive")
            idat = "in"
            inflater.feed(body)
            continue
        if idat == "in":
            idat = "after"
        if kind == b"IEND":
            break
        if kind == b"IHDR":
            raise ImageError(f"{name}: PNG has a second IHDR chunk")
        if kind == b"PLTE" and header.colour in (0, 4):
            raise ImageError(f"{name}: PLTE chunk in a grayscale PNG")
        if kind[0:1].isupper() and kind != b"PLTE":
            raise ImageError(f"{name}: unknown critical PNG chunk {kind.decode()}")
    if idat == "before":
        raise ImageError(f"{name}: PNG has no image data (no IDAT chunk)")
    raw = inflater.finish()
    width, height, channels = header.width, header.height, header.channels
    flat = unfilter(raw, height, width, header.bpp, name)  # (H, W*bpp) uint8
    if header.depth == 16:
        img = flat.view(">u2").astype(np.uint16)  # (H, W*C)
    else:
        img = flat
    img = img.reshape(height, width, channels)  # (H, W, C)
    if channels in (3, 4):
        gray = img[..., 0] * 0.299 + img[..., 1] * 0.587 + img[..., 2] * 0.114
        return np.rint(gray).astype(img.dtype)
    return np.ascontiguousarray(img[..., 0])


_NOT_REGULAR = (
    (stat.S_ISDIR, "a directory"),
    (stat.S_ISFIFO, "a FIFO"),
    (stat.S_ISSOCK, "a socket"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
)


def _kind(mode: int) -> str | None:
    if stat.S_ISREG(mode):
        return None
    for test, what in _NOT_REGULAR:
        if test(mode):
            return what
    return "not a regular file"


def read_png(path: str | Path) -> np.ndarray:
    """Read a PNG file as a 2-D gray array; raises ImageError naming the file on any problem.

    Only regular files (or symlinks to them) are read; at most :func:`max_file_bytes` of them.
    """
    p = Path(path)
    try:
        what = _kind(os.stat(p).st_mode)  # before opening: a FIFO or device is never opened
        if what:
            raise ImageError(f"{p}: cannot read image (is {what}, not a regular file)")
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
        with os.fdopen(fd, "rb") as f:
            st = os.fstat(f.fileno())  # the file opened may not be the one stat()ed
            what = _kind(st.st_mode)
            if what:
                raise ImageError(f"{p}: cannot read image (is {what}, not a regular file)")
            head = f.read(_HEAD)
            header = _read_header(memoryview(head), str(p))
            limit = max_file_bytes(header)
            if st.st_size > limit:
                raise ImageError(
                    f"{p}: {st.st_size} bytes, more than a {header.width}x{header.height} PNG can need"
                )
            data = head + f.read(min(limit, st.st_size) + 1 - len(head))  # a read of n allocates n
    except OSError as exc:
        raise ImageError(f"{p}: cannot read image ({exc.strerror or exc})") from None
    if len(data) > limit:
        raise ImageError(
            f"{p}: more than {limit} bytes, more than a {header.width}x{header.height} PNG can need"
        )
    return decode_png(data, str(p))


def encode_png(image: np.ndarray, level: int = 6) -> bytes:
    """Encode a uint8 (H, W) gray or (H, W, 3) RGB array as PNG bytes (``level``: zlib's, 0..9)."""
    img = np.asarray(image)
    if img.dtype != np.uint8 or img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] != 3):
        raise ImageError(f"encode_png needs uint8 (H, W) or (H, W, 3), got {img.dtype} {img.shape}")
    height, width = img.shape[:2]
    ctype = 0 if img.ndim == 2 else 2
    rows = img.reshape(height, -1)  # (H, W*C)
    raw = np.concatenate([np.zeros((height, 1), np.uint8), rows], axis=1).tobytes()

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, ctype, 0, 0, 0)
    return _SIGNATURE + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(raw, level)) + chunk(b"IEND", b"")


def write_png(path: str | Path, image: np.ndarray) -> None:
    """Write atomically (temp file + rename): a kill never leaves half a PNG under the final name."""
    path = Path(path)
    data = encode_png(image)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    tmp.replace(path)
