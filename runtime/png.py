"""A small PNG reader and writer in numpy and zlib, so the runtime needs neither OpenCV nor Pillow.

Reads 8- and 16-bit grayscale, grayscale+alpha, RGB and RGBA images (non-interlaced); colour is
converted to gray with ITU-R 601 weights and alpha dropped. Writes 8-bit gray or RGB.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np

from .errors import ImageError

_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_CHANNELS = {0: 1, 2: 3, 4: 2, 6: 4}
MAX_SIDE = 16384


def _unfilter(raw: bytes, height: int, stride: int, bpp: int, name: str) -> np.ndarray:
    if len(raw) != height * (stride + 1):
        raise ImageError(f"{name}: image data has {len(raw)} bytes, expected {height * (stride + 1)}")
    rows = np.frombuffer(raw, np.uint8).reshape(height, stride + 1)  # (H, 1 + W*bpp)
    ftype = rows[:, 0]
    data = rows[:, 1:].astype(np.int32)
    out = np.zeros((height, stride), np.int32)
    prev = np.zeros(stride, np.int32)
    for r in range(height):
        f = int(ftype[r])
        line = data[r]
        if f == 0:
            cur = line
        elif f == 1:  # Sub: running sum over pixels, per byte of the pixel
            cur = np.cumsum(line.reshape(-1, bpp), axis=0).reshape(-1) & 0xFF  # (W*bpp,)
        elif f == 2:
            cur = (line + prev) & 0xFF
        elif f in (3, 4):
            cur = np.zeros(stride, np.int32)
            for i in range(stride):
                a = int(cur[i - bpp]) if i >= bpp else 0
                b = int(prev[i])
                if f == 3:
                    cur[i] = (int(line[i]) + ((a + b) >> 1)) & 0xFF
                else:
                    c = int(prev[i - bpp]) if i >= bpp else 0
                    p = a + b - c
                    pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                    pred = a if (pa <= pb and pa <= pc) else (b if pb <= pc else c)
                    cur[i] = (int(line[i]) + pred) & 0xFF
        else:
            raise ImageError(f"{name}: unknown PNG filter type {f} in row {r}")
        out[r] = cur
        prev = cur
    return out.astype(np.uint8)


def decode_png(data: bytes, name: str = "<bytes>") -> np.ndarray:
    """Decode PNG bytes to a 2-D array (uint8 or uint16 for 16-bit files)."""
    if not data.startswith(_SIGNATURE):
        raise ImageError(f"{name}: not a PNG file")
    pos = len(_SIGNATURE)
    header = None
    idat = []
    ended = False
    while pos + 8 <= len(data):
        length, ctype = struct.unpack(">I4s", data[pos : pos + 8])
        chunk = data[pos + 8 : pos + 8 + length]
        if len(chunk) != length or pos + 12 + length > len(data):
            raise ImageError(f"{name}: truncated PNG chunk {ctype!r}")
        if ctype == b"IHDR":
            header = struct.unpack(">IIBBBBB", chunk)
        elif ctype == b"IDAT":
            idat.append(chunk)
        elif ctype == b"IEND":
            ended = True
            break
        pos += 12 + length
    if not ended:
        raise ImageError(f"{name}: truncated PNG chunk stream (file ends before IEND)")
    if header is None:
        raise ImageError(f"{name}: PNG has no IHDR chunk")
    width, height, depth, ctype_, _comp, _filt, interlace = header
    if ctype_ not in _CHANNELS or depth not in (8, 16):
        raise ImageError(f"{name}: unsupported PNG colour type {ctype_} / bit depth {depth}")
    if interlace:
        raise ImageError(f"{name}: interlaced PNG is not supported")
    if not (0 < width <= MAX_SIDE and 0 < height <= MAX_SIDE):
        raise ImageError(f"{name}: PNG size {width}x{height} outside 1..{MAX_SIDE}")
    if not idat:
        raise ImageError(f"{name}: PNG has no image data")
    try:
        raw = zlib.decompress(b"".join(idat))
    except zlib.error as exc:
        raise ImageError(f"{name}: corrupt PNG image data ({exc})") from None
    channels = _CHANNELS[ctype_]
    bpp = channels * depth // 8
    flat = _unfilter(raw, height, width * bpp, bpp, name)  # (H, W*bpp)
    if depth == 16:
        img = flat.reshape(height, width * channels, 2)  # (H, W*C, 2) big-endian pairs
        img = (img[..., 0].astype(np.uint16) << 8) | img[..., 1]
    else:
        img = flat
    img = img.reshape(height, width, channels)  # (H, W, C)
    if channels in (3, 4):
        gray = img[..., 0] * 0.299 + img[..., 1] * 0.587 + img[..., 2] * 0.114
        return np.rint(gray).astype(img.dtype)
    return np.ascontiguousarray(img[..., 0])


def read_png(path: str | Path) -> np.ndarray:
    """Read a PNG file as a 2-D gray array; raises ImageError naming the file on any problem."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise ImageError(f"{p}: cannot read image ({exc.strerror or exc})") from None
    return decode_png(data, str(p))


def encode_png(image: np.ndarray) -> bytes:
    """Encode a uint8 (H, W) gray or (H, W, 3) RGB array as PNG bytes."""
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
    return _SIGNATURE + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b"")


def write_png(path: str | Path, image: np.ndarray) -> None:
    Path(path).write_bytes(encode_png(image))
