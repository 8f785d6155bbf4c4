import numpy as np
import pytest
from sonar_proposals.runtime.pixels import (
    FULL_SCALE,
    to_frame,
    to_units,
    upsampling,
    working_factor,
    working_frame,
)
from sonar_proposals.runtime.windows import downscale

V = np.arange(256)


def test_full_scales():
    assert FULL_SCALE == {
        np.dtype(np.uint8): 255.0,
        np.dtype(np.uint16): 65535.0,
        np.dtype(np.float32): 1.0,
        np.dtype(np.float64): 1.0,
    }


@pytest.mark.parametrize(
    "frame",
    [
        V.astype(np.uint8),
        (V * 257).astype(np.uint16),
        (V / 255).astype(np.float32),  # rounded once from float64
        V.astype(np.float32) / np.float32(255),  # computed in float32
        V / 255,  # float64
    ],
    ids=["uint8", "uint16", "float32", "float32-f32", "float64"],
)
def test_the_same_scene_is_the_same_in_every_type(frame):
    got = to_units(frame[None], 255.0)
    assert got.dtype == np.float32
    np.testing.assert_array_equal(got, V[None].astype(np.float32))  # bit for bit, all 256 values


def test_hand_values():
    u16 = np.array([[0, 257, 65535, 1, 32896]], np.uint16)
    np.testing.assert_array_equal(to_units(u16, 255.0), np.float32([[0, 1, 255, 1 / 257, 128]]))
    f = np.array([[-0.5, 0.0, 0.5, 1.0, 7.0]], np.float32)  # outside 0..1: clipped
    np.testing.assert_array_equal(to_units(f, 255.0), np.float32([[0, 0, 127.5, 255, 255]]))
    np.testing.assert_array_equal(to_units(np.uint8([[0, 51, 255]]), 1.0), np.float32([[0, 0.2, 1.0]]))
    src = np.uint8([[7, 9]])
    out = to_units(src, 255.0)
    out[0, 0] = 1  # a copy: the caller's frame is never written
    assert src.tolist() == [[7, 9]]


def test_working_factor():
    assert working_factor(480, 320, 1024) == 1
    assert working_factor(1024, 1024, 1024) == 1
    assert working_factor(1025, 10, 1024) == 2
    assert working_factor(2048, 2048, 1024) == 2
    assert working_factor(4096, 4096, 1024) == 4
    assert working_factor(2048, 8192, 1024) == 8
    assert working_factor(3000, 200, 1024) == 3
    assert working_factor(8192, 3, 1024) == 3  # never below one pixel across
    assert working_factor(8192, 1, 1024) == 1
    assert working_factor(8192, 8192, None) == 1


def test_working_factor_upsampling_by_hand():
    # the smallest whole u with longer side * u >= min_side, cut to the largest within max_side
    assert working_factor(240, 160, 768, 320) == 1 / 2  # 240 * 2 = 480
    assert working_factor(160, 240, 768, 320) == 1 / 2  # the longer side, either way round
    assert working_factor(100, 60, 768, 320) == 1 / 4  # ceil(320 / 100)
    assert working_factor(150, 100, None, 320) == 1 / 3  # no max_side: 450
    assert working_factor(100, 60, 250, 320) == 1 / 2  # 400 would pass max_side 250: 200
    assert working_factor(200, 100, 300, 320) == 1  # 400 > 300: no whole factor fits
    assert working_factor(320, 200, 768, 320) == 1  # at min_side: as it is
    assert working_factor(480, 320, 768, None) == 1
    assert working_factor(1000, 100, 768, 320) == 2  # too long: downscaled, min_side does not apply
    assert working_factor(1, 1, 768, 320) == 1 / 320  # a single pixel: 320 x 320 at most
    assert working_factor(480, 320, None, 100_000, 16_777_216) == 1 / 10  # isqrt(16777216 // 153600)
    assert working_factor(480, 320, None, 100_000) == 1 / 209  # no pixel bound: ceil(100000 / 480)


def test_upsampled_working_frame_repeats_pixels_by_hand():
    img = np.uint8([[1, 2], [3, 4]])
    want = np.float32([[1, 1, 1, 2, 2, 2]] * 3 + [[3, 3, 3, 4, 4, 4]] * 3)
    np.testing.assert_array_equal(working_frame(img, 255.0, 1 / 3), want)
    np.testing.assert_array_equal(
        working_frame(img.astype(np.uint16) * 257, 255.0, 1 / 2), want[::3, ::3].repeat(2, 0).repeat(2, 1)
    )
    assert upsampling(1 / 3) == 3 and upsampling(1) == 1 and upsampling(4) == 1


def test_working_frame_box_average_by_hand():
    img = np.uint8(
        [[0, 2, 4, 6, 9], [2, 4, 6, 8, 9], [10, 10, 20, 20, 9], [10, 10, 20, 20, 9], [9, 9, 9, 9, 9]]
    )
    np.testing.assert_array_equal(working_frame(img, 255.0, 2), np.float32([[2, 6], [10, 20]]))
    np.testing.assert_array_equal(working_frame(img, 255.0, 1), img.astype(np.float32))


@pytest.mark.parametrize("factor", [2, 3])
def test_working_frame_in_strips_equals_the_whole(factor):
    # 2000 x 1500 uint16: several STRIP_PIXELS strips; the same as converting the whole frame at once
    img = np.random.default_rng(0).integers(0, 65536, (2000, 1501), dtype=np.uint16)
    got = working_frame(img, 255.0, factor)
    assert got.shape == (2000 // factor, 1501 // factor) and got.dtype == np.float32
    np.testing.assert_array_equal(got, downscale(to_units(img, 255.0), factor))


def test_repeated_pixels_average_back_exactly():
    small = np.random.default_rng(1).integers(0, 256, (30, 20), dtype=np.uint8)
    for f in (2, 3, 4):
        big = np.repeat(np.repeat(small, f, axis=0), f, axis=1)
        np.testing.assert_array_equal(working_frame(big, 255.0, f), small.astype(np.float32))


def test_to_frame():
    b = np.float32([[1.5, 2, 3, 4.25]])
    assert to_frame(b, 1) is b
    np.testing.assert_array_equal(to_frame(b, 4), np.float32([[6, 8, 12, 17]]))
    assert to_frame(b, 3).dtype == np.float32
    np.testing.assert_array_equal(to_frame(b, 1 / 2), np.float32([[0.75, 1, 1.5, 2.125]]))
    np.testing.assert_array_equal(to_frame(np.float32([[3, 6, 9, 12]]), 1 / 3), np.float32([[1, 2, 3, 4]]))
