"""Intensity normalisation (runtime/normalize.py): hand-computed values, offset and scale invariance over
issue 30's ranges, statistics over the valid pixels only, a frame without valid pixels."""

from __future__ import annotations

import json

import numpy as np
import pytest
from sonar_proposals.runtime.contract import (
    INTENSITY_CENTER,
    INTENSITY_FRAMES,
    INTENSITY_SPREAD,
    INTENSITY_TAIL,
)
from sonar_proposals.runtime.errors import ConfigError
from sonar_proposals.runtime.normalize import Intensity, IntensityStream, percentiles


def test_hand_computed_values():
    x = np.arange(11, dtype=np.float32)[None, :]  # 0..10: p10 = 1, median 5, p90 = 9 (numpy's linear)
    n = Intensity(center=69.0, spread=85.0)
    assert n.stats(x) == (5.0, 8.0)
    y = n.apply(x)
    # 69 + 85 * (x - 5) / 8
    np.testing.assert_allclose(y[0, [1, 5, 9, 0]], [26.5, 69.0, 111.5, 15.875])
    assert percentiles(np.array([0, 10, 20, 30], np.uint8), (10.0, 50.0)) == pytest.approx((3.0, 15.0))


def test_a_saturated_pixel_is_shown_the_tail_above_the_map_of_full_scale():
    """Version 3 by hand: 0..10 with full scale 10 (p10 1, median 5, p90 9): 10 is saturated and shown
    at 69 + 85 * (10 - 5) / 8 + 27 = 149.125 instead of 122.125; the others as at version 2. A fan
    clipped by x2: its clipped pixels at the same value whichever path (uint8 or float)."""
    x = np.arange(11, dtype=np.float32)[None, :]
    y = Intensity(top=10.0).apply(x)
    np.testing.assert_allclose(y[0, [1, 5, 9, 0, 10]], [26.5, 69.0, 111.5, 15.875, 149.125])
    assert Intensity(version=2).apply(x)[0, 10] == np.float32(122.125)
    fan, valid = _fan()
    clipped = np.clip(np.round(fan) * 2 + 40, 0, 255).astype(np.uint8)
    sat = valid & (clipped == 255)
    assert 0 < sat.sum() < valid.sum() // 4
    n = Intensity()
    med, rng = n.stats(clipped, valid)
    out = n.apply_uint8(clipped, valid)
    want = np.float32(INTENSITY_CENTER + INTENSITY_SPREAD * (255 - med) / rng + INTENSITY_TAIL)
    assert (out[sat] == want).all() and (out[~valid] == 0).all()
    np.testing.assert_array_equal(out, n.apply(clipped.astype(np.float32), valid))
    plain = Intensity(version=2).apply_uint8(clipped, valid)
    np.testing.assert_array_equal(out[valid & ~sat], plain[valid & ~sat])


def test_histogram_percentiles_equal_numpys():
    rng = np.random.default_rng(0)
    for values in (rng.integers(0, 256, 1001), rng.integers(0, 65536, 77).astype(np.float32), np.array([7])):
        qs = (0.0, 10.0, 37.5, 50.0, 90.0, 100.0)
        assert percentiles(values, qs) == tuple(np.percentile(values.astype(np.float64), qs))
    floats = rng.normal(0.3, 0.1, 500).astype(np.float32)  # not integers: numpy's own path
    assert percentiles(floats, (10.0, 90.0)) == tuple(np.percentile(floats.astype(np.float64), (10.0, 90.0)))


def _fan(h=60, w=50, seed=1):
    """A frame with a fan-shaped valid region (a triangle) of dark-water-to-bright values, black outside."""
    rng = np.random.default_rng(seed)
    ys, xs = np.mgrid[0:h, 0:w]
    valid = np.abs(xs - w / 2) < (h - ys) * 0.4
    x = np.where(valid, rng.gamma(2.0, 12.0, (h, w)), 0).astype(np.float32)
    return x, valid


@pytest.mark.parametrize("scale", [0.25, 0.5, 1.0, 2.0, 4.0])
@pytest.mark.parametrize("offset", [-32.0, -10.0, 0.0, 10.0, 32.0])
def test_offset_and_scale_do_not_change_the_valid_pixels(scale, offset):
    """f(a x + b) == f(x) on the valid pixels, a in x0.25..x4, b in +-32 levels (+-10 dB of ARIS's 0-80 dB in
    255 levels), for unclipped values: percentiles commute with an increasing affine map (``top`` far
    above them: no pixel counts as saturated)."""
    x, valid = _fan()
    n = Intensity(top=4096.0)
    ref = n.apply(x, valid)
    got = n.apply(x * np.float32(scale) + np.float32(offset), valid)
    np.testing.assert_allclose(got[valid], ref[valid], rtol=0, atol=1e-3)
    assert (got[~valid] == 0).all()
    assert abs(np.median(ref[valid]) - INTENSITY_CENTER) < 1e-3  # the median goes to center


def test_saturation_breaks_invariance_only_where_pixels_saturate():
    """A uint8 sensor clips at 255: x4 of a fan whose valid pixels stay below 64 keeps the result (up to
    the 8-bit rounding); x4 of one whose upper tenth exceeds 64 saturates p90 and changes it."""
    x, valid = _fan()
    low = np.minimum(x, 63).round()
    n = Intensity()
    ref = n.apply(low, valid)
    got = n.apply(np.clip(low * 4, 0, 255), valid)
    np.testing.assert_allclose(got[valid], ref[valid], atol=1e-3)  # integers x4: exact
    bright = np.where(valid, low + 40, 0)  # p90 above 64: saturates at x4
    assert np.percentile(bright[valid] * 4, 90) > 255
    diff = np.abs(n.apply(np.clip(bright * 4, 0, 255), valid) - n.apply(bright, valid))[valid]
    assert diff.max() > 10


def test_statistics_ignore_pixels_outside_the_valid_region():
    x, valid = _fan()
    n = Intensity()
    ref = n.apply(x, valid)
    lit = np.where(valid, x, 200.0).astype(np.float32)  # the black outside the fan made bright
    got = n.apply(lit, valid)
    np.testing.assert_array_equal(got, ref)
    assert n.stats(x, valid) == n.stats(x[valid][None, :])
    assert n.stats(x) != n.stats(x, valid)  # the black outside would move them


def test_a_frame_without_valid_pixels():
    x = np.full((8, 9), 50, np.float32)
    none = np.zeros(x.shape, bool)
    n = Intensity(outside=-1.0)
    assert n.stats(x, none) == (0.0, 0.0)
    assert (n.apply(x, none) == -1.0).all()
    flat = n.apply(x)  # one value everywhere: range 0 counts as min_range, the median maps to center
    assert (flat == np.float32(INTENSITY_CENTER)).all()


def test_metadata_round_trip_and_bad_values():
    n = Intensity(low=5.0, high=95.0, center=70.0)
    assert Intensity.from_json(n.to_json()) == n
    assert Intensity.from_json("{}") == Intensity()
    assert Intensity().spread == INTENSITY_SPREAD
    # version 1 (the first any-sonar models' metadata) has no frames: a frame's own statistics
    v1 = Intensity.from_json('{"version": 1, "low": 10.0}')
    assert v1.version == 1 and v1.frames == 1 and Intensity.from_json(v1.to_json()) == v1
    assert Intensity().version == 3 and Intensity().frames == INTENSITY_FRAMES
    assert Intensity().tail == INTENSITY_TAIL and Intensity().top == 255.0
    # version 2 (fast-any-v2's metadata) has no tail: its JSON as written, read back without one
    v2 = Intensity.from_json('{"version": 2, "frames": 16}')
    assert v2.tail == 0.0 and "tail" not in v2.to_json() and "top" not in v2.to_json()
    assert Intensity.from_json(v2.to_json()) == v2 and Intensity(version=2) == v2
    assert json.loads(Intensity(tail=5.0).to_json())["tail"] == 5.0
    for bad in (
        '{"name": "other"}',
        '{"version": 4}',
        '{"version": 2, "tail": 5}',
        '{"tail": -1}',
        '{"top": 0}',
        '{"tail": NaN}',
        '{"version": 1, "frames": 16}',
        '{"frames": 0}',
        '{"frames": 2.5}',
        '{"frames": 100000}',
        '{"low": 60}',
        '{"spread": 0}',
        "[1]",
        "{",
        '{"x": 1}',
    ):
        with pytest.raises(ConfigError):
            Intensity.from_json(bad)


def test_uint8_path_is_the_float_path_bit_for_bit():
    """The engine's path for a uint8 frame at its own size (histogram of the bytes, map in place)."""
    rng = np.random.default_rng(7)
    norm = Intensity()
    for trial in range(20):
        img = rng.integers(0, 256, (37, 53)).astype(np.uint8)
        valid = rng.random((37, 53)) < (0.0 if trial == 0 else 0.7)
        a, b = norm.apply(img.astype(np.float32), valid), norm.apply_uint8(img, valid)
        assert a.dtype == b.dtype == np.float32
        np.testing.assert_array_equal(a.view(np.uint32), b.view(np.uint32))
    # by hand: valid values 10, 20, 30, 40, 50: median 30, p10 14, p90 46, range 32
    img = np.array([[10, 20, 30, 40, 50, 0]], np.uint8)
    out = norm.apply_uint8(img, img > 0)
    gain = INTENSITY_SPREAD / 32.0
    np.testing.assert_allclose(out[0, :5], INTENSITY_CENTER + (img[0, :5] - 30.0) * gain, rtol=1e-6)
    assert out[0, 5] == 0.0


def test_a_stream_takes_the_medians_of_its_last_frames_by_hand():
    s = IntensityStream(3)
    assert s.current() == (0.0, 0.0) and len(s) == 0
    assert s.add((10.0, 40.0)) == (10.0, 40.0)  # one frame: its own
    assert s.add((30.0, 20.0)) == (20.0, 30.0)  # two: the means of the middle pair
    assert s.add((20.0, 90.0)) == (20.0, 40.0)  # medians of (10, 30, 20) and (40, 20, 90)
    assert s.add((50.0, 60.0)) == (30.0, 60.0)  # the first frame has left: (30, 20, 50), (20, 90, 60)
    c = s.copy()
    assert c.add((0.0, 0.0)) == (20.0, 60.0) and s.current() == (30.0, 60.0)  # a copy is its own
    for bad in (0, 2.0, 5000):
        with pytest.raises(ConfigError, match="a stream of 1..4096 frames"):
            IntensityStream(bad)


def test_a_stream_normalises_by_its_statistics_not_the_frames_own():
    """Frame 1: valid values 0..10 (median 5, p90 - p10 9 - 1 = 8); frame 2: the same and a bright
    object, 0..10 and 40 (median 5.5, p10 at 1.1 of 11 steps: 1.1, p90 at 9.9: 9.9, range 8.8),
    normalised by the medians of both frames' (5.25, 8.4)."""
    n = Intensity(frames=2)
    a = np.arange(11, dtype=np.float32)[None, :]
    b = np.concatenate([a, [[40.0]]], axis=1)
    s = n.stream()
    np.testing.assert_allclose(n.apply(a, None, s), n.apply(a))  # the first frame: its own statistics
    med_b, rng_b = n.stats(b)
    assert (med_b, rng_b) == pytest.approx((5.5, 8.8))
    got = n.apply(b, None, s)
    want = 69.0 + 85.0 * (b - 5.25) / 8.4
    np.testing.assert_allclose(got, want, rtol=1e-6)
    # version 1 ignores the stream; a frame without valid pixels leaves the stream alone
    v1 = Intensity(version=1, frames=1)
    np.testing.assert_array_equal(v1.apply(b, None, v1.stream()), v1.apply(b))
    before = s.current()
    n.apply(b, np.zeros(b.shape, bool), s)
    assert s.current() == before and len(s) == 2


@pytest.mark.parametrize("scale,offset", [(0.25, 0.0), (0.5, -10.0), (2.0, 32.0), (4.0, -32.0)])
def test_a_setting_held_over_the_stream_is_undone(scale, offset):
    """Every frame of a stream under a x and + held (unclipped): the normalised frames are the stream's
    as recorded, frame by frame, though each frame's own statistics differ (unclipped floats: ``top``
    far above them)."""
    n = Intensity(top=4096.0)
    ref, got = n.stream(), n.stream()
    for seed in range(5):
        x, valid = _fan(seed=seed)
        a = n.apply(x, valid, ref)
        b = n.apply(x * np.float32(scale) + np.float32(offset), valid, got)
        np.testing.assert_allclose(b[valid], a[valid], rtol=0, atol=2e-3)


def test_turns_add_in_frame_order_whatever_order_they_come():
    """Three frames' turns taken in order; frame 2 arrives first and waits, frame 1 never gets as far
    as its statistics (closed), frame 0 adds: frame 2 then sees the window of frames 0 and 2."""
    import threading

    s = IntensityStream(3)
    t0, t1, t2 = s.turn(), s.turn(), s.turn()
    got = {}
    late = threading.Thread(target=lambda: got.setdefault(2, t2.add((30.0, 90.0))))
    late.start()
    late.join(0.2)
    assert late.is_alive() and len(s) == 0  # waiting for turns 0 and 1
    assert t0.add((10.0, 10.0)) == (10.0, 10.0)
    t1.close()
    late.join(5.0)
    assert not late.is_alive() and got[2] == (20.0, 50.0)
    with pytest.raises(RuntimeError, match="turn 0 used twice"):
        t0.add((1.0, 1.0))
    with s.turn() as t3:  # a with block closes a turn that never added
        pass
    assert s.turn().add((50.0, 50.0)) == (30.0, 50.0) and t3.ticket == 3
