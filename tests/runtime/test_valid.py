"""The valid region of each source's geometry (runtime/valid.py) against hand-computed fans, and the engine's
fan_only: no proposal centred outside it, the best K inside kept, no valid pixel gives no proposal."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from sonar_proposals.protocol import FanGeometry
from sonar_proposals.runtime.engine import CROP_MARGIN, Engine
from sonar_proposals.runtime.png import read_png
from sonar_proposals.runtime.sources.aris import aris_bearings_deg, open_aris
from sonar_proposals.runtime.sources.fan import cell_edges, fan_map
from sonar_proposals.runtime.sources.projected import projected_fan
from sonar_proposals.runtime.valid import (
    RegionCache,
    block_mask,
    centres_inside,
    fan_crop,
    fan_mask,
    span_mask,
)

REF_ARIS = Path(__file__).resolve().parents[2].parent / "shared" / "ref" / "aris" / "sample.aris"


def _tiny_fan():
    # 8 beams at -7..7 deg, 2 deg apart: cells -8..8 deg (16 deg aperture); ranges 1..3 m in 10 cells
    return fan_map(np.linspace(-7, 7, 8), unit="deg", range_start=1.0, range_stop=3.0, n_ranges=10, height=40)


def test_fan_mask_is_the_fan_lookup_tables_and_the_hand_computed_sector():
    fmap = _tiny_fan()
    g, shape = fmap.geometry, fmap.shape
    mask = fan_mask(g, shape, (1.0, 3.0), (-8.0, 8.0))
    np.testing.assert_array_equal(mask, fmap.mask)
    # by hand: (16 / 360) * pi * (3^2 - 1^2) m^2 = 1.1170 m^2 of 0.050243^2 m^2 pixels = 442.5 pixels
    assert abs(int(mask.sum()) - 442.5) <= 0.02 * 442.5
    # the centre column runs from range 3 m (row 0) to 1 m: 2 m / 0.050243 m = 39.8 rows, all 40 here
    assert mask[:, shape[1] // 2].sum() == 40
    assert fan_mask(g, shape, (1.0, 3.0), (-8.0, 8.0)) is mask  # cached per geometry and window
    # no pixel at those bearings (the corners are at 21.6 deg)
    assert not fan_mask(g, shape, (1.0, 3.0), (40.0, 50.0)).any()


def test_polar_hull_of_a_fan_image_with_geometry():
    fmap = _tiny_fan()
    image = fmap.convert(np.full((10, 8), 9, np.uint8))  # every sample non-zero
    cache = RegionCache()
    np.testing.assert_array_equal(cache.region(image, fmap.geometry), fmap.mask)
    dark = fmap.convert(np.pad(np.full((10, 6), 9, np.uint8), ((0, 0), (1, 1))))  # the outer beams are black
    again = cache.region(dark, fmap.geometry)
    np.testing.assert_array_equal(again, fmap.mask)  # the hull is kept per geometry, never shrinks
    fresh = RegionCache().region(dark, fmap.geometry)  # a new cache: the hull of the lit beams only
    assert fresh.sum() < fmap.mask.sum() and (fresh <= fmap.mask).all()
    water = fmap.convert(np.pad(np.full((2, 8), 9, np.uint8), ((8, 0), (0, 0))))  # near side black ...
    water[-1, 8] = 5  # ... but one echo at the near arc: the window spans both, dark water inside
    hull = RegionCache().region(water, fmap.geometry)
    assert hull[20].any() and hull.sum() > 0.9 * fmap.mask.sum()


def test_projected_sonar_image_beams():
    bearings = np.radians(np.linspace(-10.0, 10.0, 11))  # cells -11..11 deg
    beams = np.stack([np.zeros(11), np.sin(bearings), np.cos(bearings)], axis=1)
    ranges = np.linspace(2.0, 6.0, 21)  # cell centres 0.2 m apart: cells 1.9..6.1 m
    image, geometry = projected_fan(np.full((21, 11), 0.5, np.float32), beams, ranges, height=60)
    region = RegionCache().region(image, geometry)
    expected = fan_mask(geometry, image.shape, (1.9, 6.1), (-11.0, 11.0))
    assert (region <= expected).all() and (expected & ~region).sum() <= 2  # cell edges vs pixel centres
    assert (
        abs(int(expected.sum()) - (22 / 360 * np.pi * (6.1**2 - 1.9**2)) / geometry.metres_per_pixel**2)
        < 0.03 * expected.sum()
    )


@pytest.mark.skipif(not REF_ARIS.is_file(), reason="../shared/ref/aris/sample.aris not present")
def test_aris_recording():
    with open_aris(REF_ARIS) as f:
        frame = next(iter(f))
    h = frame.header
    bearings = aris_bearings_deg(h)
    fmap = fan_map(
        bearings, unit="deg", range_start=h.range_start, range_stop=h.range_stop, n_ranges=h.samples_per_beam
    )
    image = fmap.convert(frame.samples)
    region = RegionCache().region(image, fmap.geometry)
    assert (region <= fmap.mask).all()  # never beyond the beam table's fan
    assert region.sum() >= 0.99 * fmap.mask.sum()
    edges = np.diff(bearings).mean() / 2
    exact = fan_mask(
        fmap.geometry, image.shape, (h.range_start, h.range_stop), (bearings[0] - edges, bearings[-1] + edges)
    )
    assert (exact ^ fmap.mask).sum() <= 0.01 * fmap.mask.sum()


def test_span_mask_by_hand():
    image = np.array(
        [
            [0, 0, 0, 0, 0, 0, 0],
            [0, 5, 3, 8, 4, 6, 0],
            [0, 2, 0, 0, 0, 3, 0],  # dark water at (2, 2) and (2, 4): echoes on both sides, above and below
            [0, 0, 7, 0, 2, 0, 0],  # (2, 3), (3, 3): below the near arc (no echo below in column 3)
            [0, 0, 0, 0, 0, 0, 0],
        ],
        np.uint8,
    )
    expected = np.zeros(image.shape, bool)
    expected[1, 1:6] = True
    expected[2, [1, 2, 4, 5]] = True
    expected[3, [2, 4]] = True
    np.testing.assert_array_equal(span_mask(image), expected)
    assert not span_mask(np.zeros((4, 4), np.uint8)).any()


def test_block_mask_and_centres():
    mask = np.zeros((4, 6), bool)
    mask[:2, :3] = True
    mask[2, 3] = True
    np.testing.assert_array_equal(block_mask(mask, 2), [[True, True, False], [False, False, False]])
    np.testing.assert_array_equal(block_mask(mask[:2, 2:4], 1 / 2), [[1, 1, 0, 0]] * 4)  # repeated 2 x 2
    # centres (1, 1), (4, 3), (4, 2) and one outside the frame
    boxes = np.array([[0, 0, 2, 2], [2, 2, 6, 4], [3, 1, 5, 3], [-4, 0, -1, 1]], np.float32)
    np.testing.assert_array_equal(centres_inside(boxes, mask), [True, False, False, False])


@pytest.fixture(scope="module")
def engine():
    return Engine("fast", precision="fp32")


def test_no_proposal_centred_outside_the_fan_on_val_frames(engine, data_root):
    names = (data_root / "splits" / "val.txt").read_text().split()[:4]
    cfg = engine.default_config(fan_only=True)
    for n in names:
        image = read_png(data_root / "images" / f"{n}.png")
        p = engine.propose(image, cfg)
        assert len(p) == cfg.top_k  # the best K inside, not fewer
        assert centres_inside(p.boxes, span_mask(image)).all()


@pytest.mark.skipif(not REF_ARIS.is_file(), reason="../shared/ref/aris/sample.aris not present")
def test_no_proposal_centred_outside_the_fan_of_the_aris_sample(engine):
    from sonar_proposals.runtime.sources.frames import ArisFrames

    frames = list(ArisFrames(REF_ARIS))
    with open_aris(REF_ARIS) as f:
        h = f.first_header
    edge = float(np.abs(cell_edges(np.sort(aris_bearings_deg(h)), "bearings")).max())  # 7.487 deg
    off, on = engine.default_config(), engine.default_config(fan_only=True)
    for f in frames:
        region, window = RegionCache().hull(f.image, f.geometry)
        assert not centres_inside(engine.propose(f.image, off, f.geometry).boxes, region).all()  # today
        p = engine.propose(f.image, on, f.geometry)
        assert len(p) == on.top_k  # the best K inside, not fewer
        rng, bearing = f.geometry.boxes_range_bearing(p.boxes)
        assert (
            (np.abs(bearing) <= edge).all() and (rng >= h.range_start).all() and (rng <= h.range_stop).all()
        )
        # and inside the hull's window
        assert (bearing >= window[2] - 1e-4).all() and (bearing <= window[3] + 1e-4).all()


def test_no_valid_pixel_gives_no_proposals(engine):
    frame = np.zeros((480, 320), np.uint8)
    p = engine.propose(frame, engine.default_config(fan_only=True))
    assert len(p) == 0 and p.boxes.shape == (0, 4) and p.boxes.dtype == np.float32
    assert len(engine.propose(frame)) == engine.default_config().top_k  # off: as before


def test_range_down_flips_the_frame_and_the_boxes_back(engine):
    rng = np.random.default_rng(3)
    frame = rng.integers(0, 120, (480, 320)).astype(np.uint8)
    frame[300:340, 100:160] = 250
    up = engine.propose(frame)
    down = engine.propose(frame[::-1], engine.default_config(range_down=True))
    assert down.range_down and not up.range_down
    expected = up.boxes.copy()
    expected[:, 1], expected[:, 3] = 480 - up.boxes[:, 3], 480 - up.boxes[:, 1]
    np.testing.assert_array_equal(down.boxes, expected)
    np.testing.assert_array_equal(down.scores, up.scores)
    apex_top = FanGeometry(160.0, -50.0, 0.01)  # apex above the frame: range runs down, flipped
    np.testing.assert_array_equal(engine.propose(frame[::-1], None, apex_top).boxes, expected)


def test_inside_cache_of_a_mask_is_centres_inside():
    """The engine's drop of windows centred outside a frame without geometry (InsideCache, the table's
    centres kept) gives the windows centres_inside gives, in order, at factors 1 and 2."""
    from sonar_proposals.runtime.valid import FanTest, InsideCache

    rng = np.random.default_rng(3)
    xy = rng.uniform(-20, 120, (5000, 2)).astype(np.float32)
    wh = rng.uniform(1, 40, (5000, 2)).astype(np.float32)
    table = np.concatenate([xy, xy + wh], 1)
    cache = InsideCache()
    for seed in range(3):
        mask = np.random.default_rng(seed).random((90, 110)) < 0.5
        for factor in (1, 2):
            want = np.flatnonzero(centres_inside(table * np.float32(factor), mask))
            np.testing.assert_array_equal(cache.get(FanTest(mask), table, factor), want)


def test_the_any_sonar_candidate_keeps_to_the_fan_of_the_aris_sample_by_default():
    """models/any-sonar/fast.onnx carries fan_only in its defaults: at its own settings none of the best
    100 of each frame of the ARIS 1200 sample lies outside the fan's bearings and ranges (the frames
    one stream, as sonar-detect reads them)."""
    from sonar_proposals.runtime.sources.frames import ArisFrames

    engine = Engine(Path(__file__).resolve().parents[2] / "models" / "any-sonar" / "fast.onnx")
    cfg, stream = engine.default_config(), engine.stream()
    assert cfg.fan_only and engine.info.intensity is not None
    with open_aris(REF_ARIS) as f:
        h = f.first_header
    edge = float(np.abs(cell_edges(np.sort(aris_bearings_deg(h)), "bearings")).max())
    for f in ArisFrames(REF_ARIS):
        p = engine.propose(f.image, cfg, f.geometry, stream=stream)
        assert len(p) == cfg.top_k == 100
        rng, bearing = f.geometry.boxes_range_bearing(p.boxes)
        assert (
            (np.abs(bearing) <= edge).all() and (rng >= h.range_start).all() and (rng <= h.range_stop).all()
        )


def test_a_coarser_sonar_upsampled_keeps_to_its_fan():
    """The ARIS sample at half resolution (2 x 2 blocks averaged, its geometry halved: 73 x 240) is
    worked with its pixels repeated at min_side 320; the best 100 stay inside its ranges and inside the
    bearings of the frame's own fan, its polar hull (the valid region with a geometry): at half
    resolution a block across the fan's edge is non-zero, so that hull reaches 7.744 degrees where the
    sonar's beams end at 7.487 (a quarter of a degree: less than the block at the fan's near end)."""
    from sonar_proposals.runtime.pixels import working_frame
    from sonar_proposals.runtime.sources.frames import ArisFrames

    engine = Engine(Path(__file__).resolve().parents[2] / "models" / "any-sonar" / "fast.onnx")
    cfg = replace(engine.default_config(), min_side=320)
    with open_aris(REF_ARIS) as f:
        h = f.first_header
    edge = float(np.abs(cell_edges(np.sort(aris_bearings_deg(h)), "bearings")).max())
    for f in list(ArisFrames(REF_ARIS))[:2]:
        small = np.rint(working_frame(f.image, 255.0, 2)).astype(np.uint8)
        g = f.geometry
        half = FanGeometry(g.apex_x / 2, g.apex_y / 2, g.metres_per_pixel * 2, g.orientation_deg)
        assert engine.factor(*small.shape, cfg) == 1 / 2
        p = engine.propose(small, cfg, half)
        assert len(p) == cfg.top_k == 100
        rng, bearing = half.boxes_range_bearing(p.boxes)
        _, window = RegionCache().hull(small, half)
        assert edge < window[3] < edge + 0.3 and window[2] == -window[3]
        assert (bearing >= window[2] - 1e-4).all() and (bearing <= window[3] + 1e-4).all()
        assert (rng >= h.range_start).all() and (rng <= h.range_stop).all()


def _twice_as_many(engine, image, cfg, geometry=None):
    """Fan only with a second stage as first defined: the second stage on twice the best NMS survivors,
    those refined out of the fan dropped, then the best top_k (range runs up in these frames)."""

    from sonar_proposals.runtime.pixels import to_frame
    from sonar_proposals.runtime.suppress import _suppress, _widen, candidates
    from sonar_proposals.runtime.valid import FanTest

    valid, window = engine.regions.hull(image, geometry) if geometry is not None else (span_mask(image), None)
    x, f = engine.working(image, cfg, valid)
    boxes, scores = engine.first.scored_windows(x)
    test = FanTest(valid, geometry, window, None)
    inside = np.flatnonzero(test(to_frame(boxes, f)))
    idx = inside[candidates(scores[inside], cfg)]
    more = replace(cfg, top_k=2 * _widen(cfg.top_k, cfg.rescore))
    p = engine.second.rescore(
        x, _suppress(boxes[idx], scores[idx], more, engine.suppress), replace(cfg, top_k=None)
    )
    keep = np.flatnonzero(test(to_frame(p.boxes, f)))[: cfg.top_k]
    return to_frame(p.boxes[keep], f), p.scores[keep]


@pytest.mark.skipif(not REF_ARIS.is_file(), reason="../shared/ref/aris/sample.aris not present")
def test_fan_only_rescoring_is_twice_the_survivors_with_those_moved_out_dropped(engine, data_root):
    """The engine asks the second stage for twice the NMS survivors only where fewer than top_k of its
    answers stay inside (every frame of the ARIS sample for `fast`: refined boxes leave its polar window;
    no val frame): the same proposals as always asking for twice as many."""
    from sonar_proposals.runtime.sources.frames import ArisFrames

    frames = [(f.image, f.geometry) for f in ArisFrames(REF_ARIS)][:3]
    names = (data_root / "splits" / "val.txt").read_text().split()[:3]
    frames += [(read_png(data_root / "images" / f"{n}.png"), None) for n in names]
    for top_k in (100, 300):
        cfg = engine.default_config(fan_only=True, top_k=top_k)
        for image, geometry in frames:
            p = engine.propose(image, cfg, geometry)
            boxes, scores = _twice_as_many(engine, image, cfg, geometry)
            np.testing.assert_array_equal(p.boxes, boxes)
            np.testing.assert_array_equal(p.scores, scores)


def test_fan_crop_by_hand():
    valid = np.zeros((120, 600), bool)
    valid[40:100, 200:300] = True
    # rows 40..99 grown by 32: 8..131, clipped to 0..120 (8 aligned down to 16: 0); columns 200..299
    # grown by 32: 168..331, 168 aligned down to 160
    assert fan_crop(valid, 32, 16) == (0, 120, 160, 332)
    assert fan_crop(valid, 32, 64) == (0, 120, 128, 332)
    assert fan_crop(valid, 300, 16) is None  # 200 - 300 and 300 + 300 reach the edges: the whole frame
    assert fan_crop(np.zeros((8, 8), bool), 32, 16) is None  # nothing valid


def test_a_fan_in_a_wider_canvas_is_proposed_as_the_fan_alone():
    """A normalised fan-only model on a fan drawn in a black canvas 1480 px wide (the whole frame
    would be worked at half resolution: longer than max_side 768) proposes what it proposes for the
    fan with CROP_MARGIN of black on either side, moved by the canvas's extra width."""
    engine = Engine(
        Path(__file__).resolve().parents[2] / "models" / "any-sonar" / "fast.onnx", precision="fp32"
    )
    rng = np.random.default_rng(3)
    fan = rng.integers(20, 90, (240, 200)).astype(np.uint8)  # every pixel valid: its span is the frame
    fan[100:130, 80:120] = 230  # something to find
    assert engine.factor(240, 1480) == 2 and CROP_MARGIN == 32
    wide = engine.propose(np.pad(fan, ((0, 0), (640, 640))))
    alone = engine.propose(np.pad(fan, ((0, 0), (32, 32))))
    assert len(alone) == len(wide) > 0
    np.testing.assert_array_equal(
        wide.boxes, alone.boxes + np.float32([608, 0, 608, 0])
    )  # 640 - 32, a multiple of 16
    np.testing.assert_array_equal(wide.scores, alone.scores)
    plain = engine.propose(fan)  # no canvas: the fan's bounding box is the frame, nothing cut
    assert plain.boxes.min() >= 0 and plain.boxes[:, 2].max() <= 200


def test_a_fan_with_geometry_in_a_wider_canvas_is_proposed_as_the_fan_alone():
    """The same with a FanGeometry (the ARIS sample's first frame, 146 px wide, its fan's polar window
    the valid region): 640 px of black either side, the apex moved with the fan."""

    from sonar_proposals.runtime.sources.frames import ArisFrames

    engine = Engine(
        Path(__file__).resolve().parents[2] / "models" / "any-sonar" / "fast.onnx", precision="fp32"
    )
    f = next(iter(ArisFrames(REF_ARIS)))
    h, w = f.image.shape

    def padded(n):
        geometry = replace(f.geometry, apex_x=f.geometry.apex_x + n)
        return engine.propose(np.pad(f.image, ((0, 0), (n, n))), geometry=geometry)

    assert engine.factor(h, w + 1280) == 2
    wide, alone = padded(640), padded(32)
    assert len(alone) == len(wide) == 100
    np.testing.assert_array_equal(wide.boxes, alone.boxes + np.float32([608, 0, 608, 0]))
    np.testing.assert_array_equal(wide.scores, alone.scores)
