import struct
import zlib

import numpy as np
import pytest
from sonar_proposals.runtime import png_unfilter
from sonar_proposals.runtime.errors import ImageError
from sonar_proposals.runtime.png import read_png
from sonar_proposals.runtime.png_unfilter import unfilter


def reference_unfilter(raw: bytes, height: int, width: int, bpp: int) -> np.ndarray:
    """The PNG specification's filters, one byte at a time (the decoder before vectorisation)."""
    stride = width * bpp
    out = bytearray()
    prev = bytearray(stride)
    for r in range(height):
        f = raw[r * (stride + 1)]
        line = raw[r * (stride + 1) + 1 : (r + 1) * (stride + 1)]
        cur = bytearray(stride)
        for i in range(stride):
            a = cur[i - bpp] if i >= bpp else 0
            b = prev[i]
            c = prev[i - bpp] if i >= bpp else 0
            if f == 0:
                pred = 0
            elif f == 1:
                pred = a
            elif f == 2:
                pred = b
            elif f == 3:
                pred = (a + b) // 2
            else:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                pred = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
            cur[i] = (line[i] + pred) % 256
        out += cur
        prev = cur
    return np.frombuffer(bytes(out), np.uint8).reshape(height, stride)


def _random_rows(rng, height, width, bpp, filters):
    rows = rng.integers(0, 256, (height, width * bpp + 1), dtype=np.uint8)
    rows[:, 0] = filters
    return rows.reshape(-1)


def test_reference_on_hand_computed_rows():
    # 2x2 gray, bpp 1. Row 0 Sub: 10, 10+5=15. Row 1 Paeth: x=0: a=0,b=10,c=0 -> p=10, pb=0 -> b: 3+10=13;
    # x=1: a=13,b=15,c=10 -> p=18, pa=5, pb=3, pc=8 -> b: 250+15=265 -> 9.
    raw = np.array([1, 10, 5, 4, 3, 250], np.uint8)
    expected = np.array([[10, 15], [13, 9]], np.uint8)
    np.testing.assert_array_equal(reference_unfilter(raw.tobytes(), 2, 2, 1), expected)
    np.testing.assert_array_equal(unfilter(raw, 2, 2, 1, "x"), expected)
    # Average, bpp 2: row 0 [3, 7, 9, 1]: 3, 7, 9+(3>>1)=10, 1+(7>>1)=4.
    raw = np.array([3, 3, 7, 9, 1], np.uint8)
    np.testing.assert_array_equal(unfilter(raw, 1, 2, 2, "x"), [[3, 7, 10, 4]])


@pytest.mark.parametrize("bpp", [1, 2, 3, 4, 6, 8])
def test_matches_reference_for_every_filter(bpp):
    rng = np.random.default_rng(bpp)
    for height, width in ((1, 1), (1, 7), (6, 1), (9, 13), (4, 31), (23, 5)):
        for filters in (0, 1, 2, 3, 4, "mixed"):
            f = rng.integers(0, 5, height) if filters == "mixed" else filters
            raw = _random_rows(rng, height, width, bpp, f)
            expected = reference_unfilter(raw.tobytes(), height, width, bpp)
            got = unfilter(raw, height, width, bpp, "x")
            np.testing.assert_array_equal(got, expected, err_msg=f"{height}x{width} filters {filters}")


def test_small_scratch_budget_splits_rows_into_blocks():
    """Blocks of 8 rows (each starting from the row above it) decode exactly as one block."""
    rng = np.random.default_rng(7)
    assert png_unfilter._block_rows(17, 3, 30, 720) == 8  # (17 + 8) * (8 + 1) * 3 = 675 <= 720
    for filters in (4, 3, rng.integers(0, 5, 30)):
        raw = _random_rows(rng, 30, 17, 3, filters)
        got = unfilter(raw, 30, 17, 3, "x", scratch_bytes=720)
        np.testing.assert_array_equal(got, reference_unfilter(raw.tobytes(), 30, 17, 3))


def test_unknown_filter_type_names_the_row():
    raw = np.zeros(3 * 5, np.uint8)
    raw[2 * 5] = 5
    with pytest.raises(ImageError, match="f.png: unknown PNG filter type 5 in row 2"):
        unfilter(raw, 3, 4, 1, "f.png")


def _idat_bytes(data: bytes) -> bytes:
    pos, parts = 8, []
    while pos < len(data):
        length, kind = struct.unpack_from(">I4s", data, pos)
        if kind == b"IDAT":
            parts.append(data[pos + 8 : pos + 8 + length])
        pos += 12 + length
    return zlib.decompress(b"".join(parts))


@pytest.mark.data
def test_real_frames_decode_as_the_reference(data_root):
    """The watertank frames (8-bit gray, Sub-filtered) decode byte for byte as the reference does."""
    paths = sorted((data_root / "images").glob("*.png"))[:2]
    assert paths
    for path in paths:
        img = read_png(path)
        height, width = img.shape
        expected = reference_unfilter(_idat_bytes(path.read_bytes()), height, width, 1)
        np.testing.assert_array_equal(img, expected)
