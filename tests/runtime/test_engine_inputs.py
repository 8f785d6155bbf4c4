"""The engine's inputs: every pixel type means the same scene, any frame size at bounded cost."""

import numpy as np
import pytest
from sonar_proposals.protocol.messages import FanGeometry
from sonar_proposals.runtime.contract import DEFAULT_MAX_SIDE
from sonar_proposals.runtime.engine import WINDOW_CACHE_BYTES, Engine, ProposalConfig
from sonar_proposals.runtime.errors import ConfigError
from sonar_proposals.runtime.png import read_png
from sonar_proposals.runtime.synth import synth_frame
from sonar_proposals.trainer.data import read_split


@pytest.fixture(scope="module")
def engine():
    return Engine()  # the bundled model, with its rescorer


def same_scene(v: np.ndarray) -> dict[str, np.ndarray]:
    """One uint8 scene in every pixel type, at full scale 255, 65535 and 1.0."""
    return {
        "uint8": v,
        "uint16": v.astype(np.uint16) * np.uint16(257),
        "float32": (v / 255).astype(np.float32),
        "float32-f32": v.astype(np.float32) / np.float32(255),
    }


def assert_same(a, b):
    np.testing.assert_array_equal(a.boxes, b.boxes)
    np.testing.assert_array_equal(a.scores, b.scores)


def upscale(img: np.ndarray, f: int) -> np.ndarray:
    return np.repeat(np.repeat(img, f, axis=0), f, axis=1)


@pytest.mark.parametrize("seed", [0, 5])
def test_same_proposals_in_every_pixel_type_synthetic(engine, seed):
    cfg = engine.default_config()
    frames = same_scene(synth_frame(seed).image)
    ref = engine.propose(frames["uint8"], cfg)
    assert len(ref) == cfg.top_k and engine.second is not None and cfg.rescore > 0
    for f in frames.values():
        assert_same(engine.propose(f, cfg), ref)


@pytest.mark.data
def test_same_proposals_in_every_pixel_type_val_frames(engine, data_root):
    cfg = engine.default_config()
    for name in read_split(data_root, "val")[:6]:
        frames = same_scene(read_png(data_root / "images" / f"{name}.png"))
        assert frames["uint8"].dtype == np.uint8
        ref = engine.propose(frames["uint8"], cfg)
        assert len(ref) > 0
        for f in frames.values():
            assert_same(engine.propose(f, cfg), ref)


def test_old_0_255_uint16_frames_now_read_as_nearly_black(engine):
    v = synth_frame(2).image
    cfg = engine.default_config()
    x, f = engine.working(v.astype(np.uint16), cfg)  # 0..255 of 65535: the scene at 1/257 brightness
    assert f == 1 and x.max() == np.float32(v.max()) / np.float32(257) and v.max() > 200
    dark = engine.propose(v.astype(np.uint16), cfg)
    assert not np.array_equal(dark.boxes, engine.propose(v, cfg).boxes)


def test_float_pixels_outside_0_1_are_clipped(engine):
    f = (synth_frame(3).image / 255).astype(np.float32)
    wild = f.copy()
    wild[f == 0] = -3.0
    wild[f == 1] = 40.0
    wild[100:110, 100:110] = 2.5  # bright: reads as 1.0
    clipped = f.copy()
    clipped[100:110, 100:110] = 1.0
    assert_same(engine.propose(wild), engine.propose(clipped))


@pytest.mark.parametrize("factor", [2, 4])
def test_large_frame_boxes_are_the_small_frames_times_the_factor(engine, factor):
    small = synth_frame(1).image  # 480 x 320
    cfg = engine.default_config(max_side=480)
    assert engine.factor(*small.shape, cfg) == 1
    big = upscale(small, factor)
    assert engine.factor(*big.shape, cfg) == factor
    p, q = engine.propose(small, cfg), engine.propose(big, cfg)
    np.testing.assert_array_equal(q.boxes, p.boxes * np.float32(factor))  # exact: powers of two
    np.testing.assert_array_equal(q.scores, p.scores)
    assert np.all(q.boxes[:, 2] <= big.shape[1]) and np.all(q.boxes[:, 3] <= big.shape[0])


@pytest.mark.parametrize("up", [2, 3])
def test_small_frame_upsampled_proposes_what_its_repeated_pixels_do(engine, up):
    """A frame below min_side is worked with its pixels repeated: the proposals (both stages) of the
    repeated frame at its own size, divided by the factor, bit for bit (powers of two; 3: float)."""
    small = synth_frame(2).image[::2, ::2]  # 240 x 160
    cfg = engine.default_config(min_side=240 * up)
    assert engine.factor(*small.shape, cfg) == 1 / up
    big = np.repeat(np.repeat(small, up, axis=0), up, axis=1)
    p, q = engine.propose(small, cfg), engine.propose(big, engine.default_config())
    np.testing.assert_array_equal(p.scores, q.scores)
    np.testing.assert_allclose(p.boxes, q.boxes / np.float32(up), rtol=0, atol=1e-4)
    assert np.all(p.boxes[:, 2] <= small.shape[1]) and np.all(p.boxes[:, 3] <= small.shape[0])
    assert engine.default_config(min_side=0).min_side is None  # 0: never upsampled
    assert engine.factor(*small.shape, engine.default_config(min_side=0)) == 1


def test_large_frame_range_bearing_match_the_small_frame(engine):
    s = synth_frame(4)
    f = 3
    cfg = engine.default_config(max_side=480)
    small = engine.propose(s.image, cfg)
    big = engine.propose(upscale(s.image, f), cfg)
    g = FanGeometry(s.apex_x, s.apex_y, s.metres_per_pixel, 10.0)
    g_big = FanGeometry(s.apex_x * f, s.apex_y * f, s.metres_per_pixel / f, 10.0)
    r, b = g.boxes_range_bearing(small.boxes)
    r_big, b_big = g_big.boxes_range_bearing(big.boxes)
    np.testing.assert_array_equal(big.scores, small.scores)
    assert np.abs(r_big - r).max() <= s.metres_per_pixel / f  # within one pixel of the large frame
    px_deg = np.degrees(s.metres_per_pixel / f / r.min())  # one large pixel's bearing at the nearest box
    assert np.abs(b_big - b).max() <= px_deg


def test_default_working_size_and_its_overrides(engine):
    assert engine.default_config().max_side == DEFAULT_MAX_SIDE == 768
    assert (
        engine.factor(4096, 4096) == 6 and engine.factor(8192, 2048) == 11
    )  # ceil(4096/768), ceil(8192/768)
    assert engine.factor(768, 700) == 1 and engine.factor(769, 700) == 2 and engine.factor(2048, 2048) == 3
    assert engine.factor(4096, 4096, engine.default_config(max_side=2048)) == 2
    assert engine.factor(8192, 2048, ProposalConfig(max_side=None)) == 1
    assert engine.factor(1000, 1000, ProposalConfig(max_side=5)) == 6  # never below the model's 192
    with pytest.raises(ConfigError, match="max_side must be >= 1"):
        ProposalConfig(max_side=0)
    assert engine.default_config().min_side == 320  # the bundled models' metadata; the fallback: never
    assert engine.factor(240, 160) == 1 / 2 and engine.factor(320, 200) == 1
    assert engine.factor(240, 160, ProposalConfig()) == 1 and ProposalConfig().min_side is None
    # any min_side: the working frame never has more pixels than the largest legal frame (MAX_PIXELS)
    assert engine.factor(480, 320, ProposalConfig(max_side=None, min_side=100_000)) == 1 / 10
    with pytest.raises(ConfigError, match="min_side must be >= 1"):
        ProposalConfig(min_side=0)


def test_frames_below_the_minimum_keep_working(engine):
    """Zero-padded to the network's minimum when not upsampled (min_side 0); upsampled by the model's
    min_side 320 otherwise (a single pixel to 320 x 320); boxes inside the frame either way."""
    for cfg, factors in (
        (engine.default_config(min_side=0), (1, 1, 1, 1)),
        (engine.default_config(), (1 / 320, 1 / 7, 1, 1)),  # ceil(320 / 50) = 7
    ):
        for shape, f in zip([(1, 1), (50, 40), (191, 400), (8192, 1)], factors, strict=True):
            assert engine.factor(*shape, cfg) == f
            p = engine.propose(np.zeros(shape, np.uint8), cfg)
            assert len(p) > 0
            assert np.all(p.boxes[:, 2] <= shape[1]) and np.all(p.boxes[:, 3] <= shape[0])


def test_largest_frame_runs_at_the_working_size(engine):
    big = np.zeros((4096, 4096), np.float32)
    big[1000:1400, 2000:2300] = 0.8  # a bright block, 400 x 300 frame pixels
    p = engine.propose(big)
    assert len(p) == 100 and np.all(p.boxes <= 4096)
    x, f = engine.working(big)
    assert f == 6 and x.shape == (682, 682) and x.dtype == np.float32
    assert x[200, 350] == np.float32(0.8) * np.float32(255)  # rows 1200..1206, columns 2100..2106
    m = engine.objectness_map(big)
    assert m.shape == (4096, 4096) and 0 <= m.min() <= m.max() <= 1


def test_window_cache_bounded_by_bytes(engine):
    net = Engine(engine.info.path).network  # a fresh cache
    sizes = [(480 + 16 * i, 320 + 8 * i) for i in range(40)] + [(1024, 1024)] * 2  # 26 MB each
    for h, w in sizes:
        win = net._size(h, w).windows
        assert win.shape[0] == engine.info.windows.all_windows(h, w).shape[0]
        assert net.cache_bytes() <= WINDOW_CACHE_BYTES
    assert (1024, 1024) in net._cache and (480, 320) not in net._cache  # least recently used left
    assert net.cache_bytes() == sum(c.windows.nbytes for c in net._cache.values())
    kept = len(net._cache)
    assert net._size(2048, 2048).windows.nbytes > WINDOW_CACHE_BYTES  # too large to keep
    assert (2048, 2048) not in net._cache and len(net._cache) == kept
