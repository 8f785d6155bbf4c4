import zlib

import numpy as np
import pytest
from sonar_proposals.runtime.errors import ImageError
from sonar_proposals.runtime.png import decode_png, encode_png, read_png, write_png


def test_round_trip(tmp_path):
    img = np.random.default_rng(0).integers(0, 256, (37, 51), dtype=np.uint8)
    write_png(tmp_path / "a.png", img)
    np.testing.assert_array_equal(read_png(tmp_path / "a.png"), img)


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


def test_errors(tmp_path):
    good = encode_png(np.zeros((4, 4), np.uint8))
    with pytest.raises(ImageError, match="not a PNG"):
        decode_png(b"GIF89a....")
    with pytest.raises(ImageError, match="truncated PNG chunk"):
        decode_png(good[:40])
    with pytest.raises(ImageError, match="cannot read image"):
        read_png(tmp_path / "missing.png")
    bad = bytearray(good)
    i = bad.index(b"IDAT") + 4
    bad[i : i + 4] = b"\x00\x00\x00\x00"
    with pytest.raises(ImageError, match="corrupt PNG image data"):
        decode_png(bytes(bad))
    with pytest.raises(ImageError, match="encode_png needs uint8"):
        encode_png(np.zeros((2, 2), np.float32))


def test_wrong_data_length():
    import struct

    def chunk(k, b):
        return struct.pack(">I", len(b)) + k + b + struct.pack(">I", zlib.crc32(k + b))

    ihdr = struct.pack(">IIBBBBB", 4, 4, 8, 0, 0, 0, 0)
    data = (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", ihdr)
        + chunk(b"IDAT", zlib.compress(b"\x00" * 7))
        + chunk(b"IEND", b"")
    )
    with pytest.raises(ImageError, match="image data has 7 bytes, expected 20"):
        decode_png(data)
