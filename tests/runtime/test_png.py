import os
import struct
import subprocess
import sys
import tracemalloc
import zlib

import numpy as np
import pytest
from sonar_proposals.runtime.errors import ImageError
from sonar_proposals.runtime.png import (
    MAX_EXTRA_BYTES,
    PngHeader,
    decode_png,
    encode_png,
    max_file_bytes,
    read_png,
    write_png,
)

SIG = b"\x89PNG\r\n\x1a\n"


def chunk(kind: bytes, body: bytes, crc: int | None = None) -> bytes:
    crc = zlib.crc32(kind + body) if crc is None else crc
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", crc)


def ihdr(width, height, depth=8, colour=0, interlace=0) -> bytes:
    return chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, depth, colour, 0, 0, interlace))


def png(width, height, idat: bytes, *, extra: bytes = b"", **kw) -> bytes:
    return SIG + ihdr(width, height, **kw) + extra + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def zeros_stream(mib: int) -> bytes:
    """A valid zlib stream of ``mib`` MiB of zero bytes, ~1 KiB per MiB, without compressing it all.

    A full flush makes each compressed MiB self-contained, so its bytes can be repeated; Adler-32 of
    n zero bytes is A = 1, B = n mod 65521.
    """
    raw = zlib.compressobj(9, zlib.DEFLATED, -15)
    block = raw.compress(bytes(2**20)) + raw.flush(zlib.Z_FULL_FLUSH)
    n = mib * 2**20
    return b"\x78\xda" + block * mib + raw.flush() + struct.pack(">I", (n % 65521) << 16 | 1)


def test_round_trip_and_atomic_write(tmp_path):
    img = np.random.default_rng(0).integers(0, 256, (37, 51), dtype=np.uint8)
    write_png(tmp_path / "a.png", img)
    np.testing.assert_array_equal(read_png(tmp_path / "a.png"), img)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png"]


def test_all_filters_against_opencv(tmp_path):
    cv2 = pytest.importorskip("cv2")
    rng = np.random.default_rng(1)
    smooth = np.add.outer(np.arange(60), np.arange(80)).astype(np.uint8)  # encoders pick Sub/Up/Paeth
    smooth[20:30] = rng.integers(0, 256, (10, 80))
    for img in (smooth, rng.integers(0, 256, (40, 30), dtype=np.uint8)):
        cv2.imwrite(str(tmp_path / "c.png"), img)
        np.testing.assert_array_equal(read_png(tmp_path / "c.png"), img)
    rgb = rng.integers(0, 256, (20, 25, 3), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "rgb.png"), rgb)
    gray = cv2.cvtColor(rgb, cv2.COLOR_BGR2GRAY).astype(int)
    assert np.abs(read_png(tmp_path / "rgb.png").astype(int) - gray).max() <= 1
    g16 = rng.integers(0, 65536, (9, 7), dtype=np.uint16)
    cv2.imwrite(str(tmp_path / "g16.png"), g16)
    np.testing.assert_array_equal(read_png(tmp_path / "g16.png"), g16)


@pytest.mark.data
def test_real_frames_match_opencv(data_root):
    cv2 = pytest.importorskip("cv2")
    paths = sorted((data_root / "images").glob("*.png"))[:20]
    assert paths
    for path in paths:
        img = read_png(path)
        assert img.shape == (480, 320) and img.dtype == np.uint8
        np.testing.assert_array_equal(img, cv2.imread(str(path), cv2.IMREAD_UNCHANGED))


def test_hand_built_file_with_every_filter():
    # 3x2 gray rows: None [1, 2, 3], Sub [1, 1, 1] -> 1, 2, 3, Up [1, 1, 1] -> 2, 3, 4.
    raw = bytes([0, 1, 2, 3, 1, 1, 1, 1]) + bytes([2, 1, 1, 1])
    np.testing.assert_array_equal(
        decode_png(png(3, 3, zlib.compress(raw))), [[1, 2, 3], [1, 2, 3], [2, 3, 4]]
    )
    # 16-bit gray 2x1: big-endian 0x0102, 0xFFFE.
    got = decode_png(png(2, 1, zlib.compress(bytes([0, 1, 2, 255, 254])), depth=16))
    assert got.dtype == np.uint16 and got.tolist() == [[258, 65534]]


def test_max_file_bytes_hand_computed():
    # 320x480 gray: 480 * 321 = 154080 raw bytes; stored: 2 + 154080 + 5 * 3 + 4 = 154101.
    assert max_file_bytes(PngHeader(320, 480, 8, 0)) == 33 + 2 * 154101 + 12 + MAX_EXTRA_BYTES


def inflate_calls(fn, *args) -> tuple[int, BaseException | None]:
    """How many times ``fn(*args)`` calls zlib's decompress (a bound on the work of inflating), and
    the exception it raised (None if none)."""
    calls, error = 0, None

    def count(frame, event, arg):
        nonlocal calls
        calls += event == "c_call" and getattr(arg, "__name__", "") == "decompress"

    sys.setprofile(count)
    try:
        fn(*args)
    except Exception as exc:  # noqa: BLE001 - returned for the caller to check
        error = exc
    finally:
        sys.setprofile(None)
    return calls, error


def test_decompression_bomb_fails_fast_with_bounded_memory(tmp_path):
    """2 GiB of zeros in a 2 MiB file declared 320x480: refused after 154,081 inflated bytes."""
    assert zlib.decompress(zeros_stream(3)) == bytes(3 * 2**20)  # the stream builder is right
    bomb = tmp_path / "bomb.png"
    bomb.write_bytes(png(320, 480, zeros_stream(2048)))
    assert bomb.stat().st_size < 3 * 2**20
    tracemalloc.start()
    try:
        calls, error = inflate_calls(read_png, bomb)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert isinstance(error, ImageError), error
    assert "bomb.png: PNG image data inflates to more than the 154080 bytes" in str(error)
    assert peak < 8 * 2**20  # the 2 MiB file read (and joined once), not 2 GiB
    assert calls == 1  # one call, capped at the declared size + 1: not the 2 GiB inflated piece by piece


def test_too_large_size_refused_before_inflating(tmp_path):
    """8192x8192 (over MAX_PIXELS) in ~65 KB: refused from the header alone."""
    big = tmp_path / "big.png"
    big.write_bytes(png(8192, 8192, zeros_stream(64)))
    calls, error = inflate_calls(read_png, big)
    assert isinstance(error, ImageError) and "big.png: PNG size 8192x8192 outside the frame limits" in str(
        error
    )
    assert calls == 0  # refused from the header alone
    for width, height in ((8193, 1), (1, 8193), (4097, 4096), (0, 5), (5, 0)):
        with pytest.raises(ImageError, match=f"PNG size {width}x{height} outside"):
            decode_png(png(width, height, b""))
    wide = decode_png(png(8192, 1, zlib.compress(bytes(8193))))
    assert wide.shape == (1, 8192)


def test_header_errors():
    short = SIG + chunk(b"IHDR", struct.pack(">IIBBBB", 4, 4, 8, 0, 0, 0)) + chunk(b"IEND", b"")
    with pytest.raises(ImageError, match="IHDR chunk has 12 bytes, expected 13"):
        decode_png(short)
    with pytest.raises(ImageError, match="IHDR chunk has 1000 bytes, expected 13"):
        decode_png(SIG + struct.pack(">I", 1000) + b"IHDR" + bytes(20))
    with pytest.raises(ImageError, match="invalid PNG bit depth 4 for colour type 2"):
        decode_png(png(4, 4, b"", depth=4, colour=2))
    with pytest.raises(ImageError, match="invalid PNG bit depth 8 for colour type 7"):
        decode_png(png(4, 4, b"", colour=7))
    with pytest.raises(ImageError, match="unsupported PNG colour type 3 / bit depth 8"):
        decode_png(png(4, 4, b"", colour=3))
    with pytest.raises(ImageError, match="unsupported PNG colour type 0 / bit depth 1"):
        decode_png(png(4, 4, b"", depth=1))
    with pytest.raises(ImageError, match="interlaced PNG is not supported"):
        decode_png(png(4, 4, b"", interlace=1))
    with pytest.raises(ImageError, match="first PNG chunk is IDAT, not IHDR"):
        decode_png(SIG + chunk(b"IDAT", b"") + ihdr(4, 4))
    with pytest.raises(ImageError, match="not a PNG"):
        decode_png(b"GIF89a....")


def test_crc_checked_on_every_chunk():
    good = png(2, 2, zlib.compress(bytes(6)), extra=chunk(b"tEXt", b"k\x00v"))
    assert decode_png(good).tolist() == [[0, 0], [0, 0]]
    for kind in (b"IHDR", b"tEXt", b"IDAT", b"IEND"):
        start = good.index(kind) - 4
        (length,) = struct.unpack_from(">I", good, start)
        bad = bytearray(good)
        bad[start + 8 + length + 3] ^= 0x01  # last byte of the chunk's CRC
        with pytest.raises(ImageError, match=f"CRC mismatch in PNG chunk {kind.decode()} at byte {start}$"):
            decode_png(bytes(bad))
    bad = bytearray(good)
    bad[good.index(b"IDAT") + 5] ^= 0x01  # a data byte, CRC unchanged
    with pytest.raises(ImageError, match="CRC mismatch in PNG chunk IDAT"):
        decode_png(bytes(bad))


def test_chunk_stream_errors():
    data = zlib.compress(bytes(20))  # 4x4 gray: 4 * (4 + 1) bytes
    good = png(4, 4, data)
    with pytest.raises(ImageError, match=r"truncated PNG \(file ends at byte 40, before IEND\)"):
        decode_png(good[:40])
    with pytest.raises(ImageError, match="truncated PNG chunk IDAT at byte 33"):
        decode_png(good[:50])
    with pytest.raises(ImageError, match="no image data"):
        decode_png(SIG + ihdr(4, 4) + chunk(b"IEND", b""))
    with pytest.raises(ImageError, match="declares 4294967295 bytes"):
        decode_png(SIG + ihdr(4, 4) + b"\xff\xff\xff\xffIDAT" + bytes(8))
    with pytest.raises(ImageError, match=r"invalid PNG chunk type b'ID1T' at byte 33"):
        decode_png(SIG + ihdr(4, 4) + chunk(b"ID1T", b""))
    with pytest.raises(ImageError, match="unknown critical PNG chunk ABCD"):
        decode_png(png(4, 4, data, extra=chunk(b"ABCD", b"")))
    with pytest.raises(ImageError, match="PLTE chunk in a grayscale PNG"):
        decode_png(png(4, 4, data, extra=chunk(b"PLTE", bytes(3))))
    with pytest.raises(ImageError, match="second IHDR"):
        decode_png(png(4, 4, data, extra=ihdr(4, 4)))
    split = SIG + ihdr(4, 4) + chunk(b"IDAT", data[:5]) + chunk(b"tIME", bytes(7)) + chunk(b"IDAT", data[5:])
    with pytest.raises(ImageError, match="IDAT chunks are not consecutive"):
        decode_png(split + chunk(b"IEND", b""))
    # Accepted: ancillary chunks, a PLTE in an RGB file, IDAT split into 1-byte chunks, bytes after IEND.
    ones = b"".join(chunk(b"IDAT", data[i : i + 1]) for i in range(len(data)))
    assert decode_png(
        SIG + ihdr(4, 4) + chunk(b"zzZz", b"?") + ones + chunk(b"IEND", b"") + b"junk"
    ).shape == (4, 4)
    rgb = png(1, 1, zlib.compress(bytes([0, 10, 10, 10])), colour=2, extra=chunk(b"PLTE", bytes(3)))
    assert decode_png(rgb).tolist() == [[10]]


def test_image_data_size_errors():
    with pytest.raises(ImageError, match="image data inflates to 7 bytes, expected 20$"):
        decode_png(png(4, 4, zlib.compress(bytes(7))))
    with pytest.raises(ImageError, match="inflates to more than the 20 bytes expected"):
        decode_png(png(4, 4, zlib.compress(bytes(21))))
    stored = zlib.compress(bytes(range(256)) + bytes(16), 0)  # 16x16: 2 + 5 + 272 + 4 bytes, uncompressed
    with pytest.raises(ImageError, match=r"inflates to 100 bytes, expected 272 \(zlib stream truncated\)"):
        decode_png(png(16, 16, stored[: 2 + 5 + 100]))
    with pytest.raises(ImageError, match="zlib stream does not end"):
        decode_png(png(4, 4, zlib.compress(bytes(20))[:-4]))
    with pytest.raises(ImageError, match="continues after the end of its zlib stream"):
        decode_png(png(4, 4, zlib.compress(bytes(20)) + b"\x00"))
    bad = bytearray(zlib.compress(bytes(20)))
    bad[0:2] = b"\x00\x00"
    with pytest.raises(ImageError, match="corrupt PNG image data"):
        decode_png(png(4, 4, bytes(bad)))
    with pytest.raises(ImageError, match="unknown PNG filter type 9 in row 0"):
        decode_png(png(4, 4, zlib.compress(b"\x09" + bytes(19))))
    with pytest.raises(ImageError, match="encode_png needs uint8"):
        encode_png(np.zeros((2, 2), np.float32))


def test_non_regular_files_refused_without_blocking(tmp_path):
    fifo = tmp_path / "fifo.png"
    os.mkfifo(fifo)
    code = "from sonar_proposals.runtime.png import read_png\nread_png(__import__('sys').argv[1])"
    proc = subprocess.run([sys.executable, "-c", code, str(fifo)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    assert f"ImageError: {fifo}: cannot read image (is a FIFO, not a regular file)" in proc.stderr
    (tmp_path / "dir.png").mkdir()
    with pytest.raises(
        ImageError, match=r"dir.png: cannot read image \(is a directory, not a regular file\)"
    ):
        read_png(tmp_path / "dir.png")
    (tmp_path / "zero.png").symlink_to("/dev/zero")
    with pytest.raises(ImageError, match=r"zero.png: cannot read image \(is a character device"):
        read_png(tmp_path / "zero.png")
    with pytest.raises(ImageError, match=r"missing.png: cannot read image \(No such file"):
        read_png(tmp_path / "missing.png")
    write_png(tmp_path / "real.png", np.full((2, 3), 7, np.uint8))
    (tmp_path / "link.png").symlink_to(tmp_path / "real.png")
    assert read_png(tmp_path / "link.png").tolist() == [[7, 7, 7], [7, 7, 7]]


def test_oversized_file_refused_before_reading(tmp_path):
    path = tmp_path / "huge.png"
    path.write_bytes(encode_png(np.zeros((1, 1), np.uint8)))
    limit = max_file_bytes(PngHeader(1, 1, 8, 0))
    with open(path, "r+b") as f:
        f.truncate(limit + 1)  # sparse: nothing is written
    with pytest.raises(ImageError, match=f"huge.png: {limit + 1} bytes, more than a 1x1 PNG can need"):
        read_png(path)
    with open(path, "r+b") as f:
        f.truncate(limit)  # the largest allowed: trailing zeros after IEND are ignored
    assert read_png(path).tolist() == [[0]]
