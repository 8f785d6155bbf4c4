"""Made objects (trainer/made.py): generic shapes of random size, aspect and angle, with a shadow."""

import numpy as np
from sonar_proposals.trainer.made import MADE_GAIN, MADE_SHADOW, MADE_SHADOW_LEN, MADE_SIDE, made_object


def _rows_in_pieces(mask: np.ndarray) -> int:
    """How many rows of ``mask`` hold more than one run of pixels (a convex shape has none)."""
    starts = np.diff(np.pad(mask.astype(np.int8), ((0, 0), (1, 0))), axis=1) == 1
    return int((starts.sum(axis=1) > 1).sum())


def test_made_objects_are_generic_shapes_with_a_shadow():
    rng = np.random.default_rng(2)
    objs = [made_object(rng) for _ in range(200)]
    sides = np.array([max(o.mask.shape) for o in objs])  # turned: 1/sqrt(2) to sqrt(2) of the longer side
    assert sides.min() >= MADE_SIDE[0] / np.sqrt(2) - 1 and sides.max() <= MADE_SIDE[1] * np.sqrt(2) + 3
    assert np.median(sides) > 2 * MADE_SIDE[0]  # log-uniform: not all small
    assert all(o.pixels.shape == o.mask.shape and o.mask.any() for o in objs)
    assert all(MADE_SHADOW[0] <= o.shadow <= MADE_SHADOW[1] for o in objs)
    assert all(MADE_SHADOW_LEN[0] <= o.shadow_len <= MADE_SHADOW_LEN[1] for o in objs)
    assert all(
        o.mask[0].any() and o.mask[-1].any() and o.mask[:, 0].any() and o.mask[:, -1].any() for o in objs
    )
    gains = np.array([o.pixels[o.mask].mean() for o in objs if o.mask.sum() > 200])
    assert MADE_GAIN[0] * 0.6 < gains.min() and gains.max() < MADE_GAIN[1] * 1.1  # ramp 0.6-1.0
    assert all(_rows_in_pieces(o.mask) == 0 for o in objs)  # ellipses and bars: convex
    filled = np.array([o.mask.mean() for o in objs])
    assert filled.min() < 0.6 and filled.max() > 0.95  # turned ellipses and bars, and bars along an axis
