"""runtime/sources/aris_reorder.py against the reordering test vectors of Sound Metrics' SDK."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
from sonar_proposals.runtime.sources.aris_reorder import reorder

DATA = Path(__file__).resolve().parents[2] / "data" / "aris_reorder"


@pytest.mark.parametrize(
    ("name", "ping_mode", "samples", "beams", "expected_sha256"),
    [
        (
            "input_pingmode_1_1800",
            1,
            544,
            48,
            "75726249e82671756afe5a0a1c94ee3c07883836fc7877295b6dec232cfc9681",
        ),
        ("input_pingmode_9", 9, 512, 128, "af2537089f4c2937725e71155148021a4b8d0dd22ce5cf21f81072ecced82338"),
    ],
)
def test_reorder_gives_the_sdks_expected_samples(name, ping_mode, samples, beams, expected_sha256):
    raw = np.fromfile(DATA / f"{name}.dat", np.uint8)
    out = reorder(raw, ping_mode, samples)
    assert out.shape == (samples, beams) and out.dtype == np.uint8
    assert hashlib.sha256(out.tobytes()).hexdigest() == expected_sha256
    assert not np.array_equal(out.ravel(), raw)  # the vector does move samples


def test_one_hand_placed_sample():
    # ping mode 6: 4 pings x 16 channels = 64 beams; channel 0 of ping 2 at sample 1 -> beam 10 * 4 + 2
    raw = np.zeros((4, 3, 16), np.uint8)
    raw[2, 1, 0] = 7
    out = reorder(raw.ravel(), 6, 3)
    assert out.shape == (3, 64) and out[1, 42] == 7 and out.sum() == 7


def test_unknown_mode_and_wrong_size_are_refused():
    with pytest.raises(ValueError, match="ping mode 2 has no known sample reordering"):
        reorder(np.zeros(48 * 4, np.uint8), 2, 4)
    with pytest.raises(ValueError, match="100 samples, ping mode 1 x 4 needs 192"):
        reorder(np.zeros(100, np.uint8), 1, 4)
