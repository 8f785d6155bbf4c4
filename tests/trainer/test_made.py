"""Made objects (trainer/made.py): generic shapes of random size, aspect and angle, with a shadow."""

import numpy as np
from sonar_proposals.trainer.made import (
    SHAPES,
    SYNTH_GAIN,
    SYNTH_SHADOW,
    SYNTH_SIDE,
    _smooth_field,
    synthetic_cutout,
)


def test_synthetic_cutouts_are_generic_shapes_with_a_shadow():
    rng = np.random.default_rng(2)
    cuts = [synthetic_cutout(rng) for _ in range(200)]
    sides = np.array([max(c.mask.shape) for c in cuts])  # turned: 1/sqrt(2) to sqrt(2) of the longer side
    assert sides.min() >= SYNTH_SIDE[0] / np.sqrt(2) - 1 and sides.max() <= SYNTH_SIDE[1] * np.sqrt(2) + 3
    assert np.median(sides) > 2 * SYNTH_SIDE[0]  # log-uniform: not all small
    assert all(c.relative and c.pixels.shape == c.mask.shape and c.mask.any() for c in cuts)
    assert all(SYNTH_SHADOW[0] <= c.shadow <= SYNTH_SHADOW[1] and 0.5 <= c.shadow_len <= 2.0 for c in cuts)
    assert all(
        c.mask[0].any() and c.mask[-1].any() and c.mask[:, 0].any() and c.mask[:, -1].any() for c in cuts
    )
    gains = np.array([c.pixels[c.mask].mean() for c in cuts if c.mask.sum() > 200])
    assert SYNTH_GAIN[0] * 0.6 < gains.min() and gains.max() < SYNTH_GAIN[1] * 1.1  # ramp 0.6-1.0


def test_each_made_shape_has_its_look():
    rng = np.random.default_rng(5)
    for kind in SHAPES:
        cuts = [synthetic_cutout(rng, (kind,)) for _ in range(60)]
        assert all(c.relative and c.pixels.shape == c.mask.shape and c.mask.any() for c in cuts), kind
        assert all(c.boxed_shadow == (kind == "upright") for c in cuts), kind
    rings = [synthetic_cutout(rng, ("ring",)) for _ in range(60)]
    # a ring with half axes >= 3 px has a hole: its centre pixel is not part of it
    holed = [c for c in rings if min(c.mask.shape) >= 12]
    assert holed and all(not c.mask[c.mask.shape[0] // 2, c.mask.shape[1] // 2] for c in holed)
    beads = [synthetic_cutout(rng, ("beads",)) for _ in range(60)]
    assert np.median([c.mask.mean() for c in beads]) < 0.5  # discs along a line: mostly empty box
    ups = [synthetic_cutout(rng, ("upright",)) for _ in range(200)]
    assert all(c.mask.shape[0] > c.mask.shape[1] for c in ups)  # long along the range axis
    assert all(0.15 <= c.shadow <= 0.5 and 1.0 <= c.shadow_len <= 4.0 for c in ups)
    assert all(8 - 1 <= c.mask.shape[0] <= 40 + 1 for c in ups)


def _rows_in_pieces(mask: np.ndarray) -> int:
    """How many rows of ``mask`` hold more than one run of pixels (a convex shape has none)."""
    starts = np.diff(np.pad(mask.astype(np.int8), ((0, 0), (1, 0))), axis=1) == 1
    return int((starts.sum(axis=1) > 1).sum())


def test_a_blob_is_irregular_and_uneven_where_an_ellipse_is_not():
    rng = np.random.default_rng(6)
    ellipses = [synthetic_cutout(rng, ("ellipse",)) for _ in range(60)]
    blobs = [synthetic_cutout(rng, ("blob",)) for _ in range(60)]
    assert all(_rows_in_pieces(c.mask) == 0 for c in ellipses)
    assert sum(_rows_in_pieces(c.mask) > 0 for c in blobs) > 30  # gaps, holes or parts
    # the outline's bumps stay within 1.64 of the ellipse's (longer side <= 120 px): a 1.7 x grid holds them
    assert all(max(c.mask.shape) <= 1.7 * 120 + 2 for c in blobs)


def test_the_smooth_field_varies_over_cells_not_pixels():
    f = _smooth_field(np.random.default_rng(7), (50, 81), 3)  # 3 x 3 cells: corners at (0|49, 0|40|80)
    assert f.shape == (50, 81) and f.min() >= 0 and f.max() <= 1
    # bilinear between grid values: a step of one pixel moves it at most 1 / (pixels per cell)
    assert np.abs(np.diff(f, axis=0)).max() <= 1 / 24.5 + 1e-6
    assert np.abs(np.diff(f, axis=1)).max() <= 1 / 40 + 1e-6
    assert f.max() - f.min() > 0.2  # ... yet it does vary across the shape
