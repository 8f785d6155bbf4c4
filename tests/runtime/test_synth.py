import numpy as np
from sonar_proposals.runtime.synth import SynthConfig, synth_frame


def test_deterministic_and_valid():
    a, b = synth_frame(5), synth_frame(5)
    np.testing.assert_array_equal(a.image, b.image)
    np.testing.assert_array_equal(a.boxes, b.boxes)
    assert not np.array_equal(a.image, synth_frame(6).image)
    assert a.image.shape == (480, 320) and a.image.dtype == np.uint8
    assert a.boxes.dtype == np.float32 and a.boxes.shape[1] == 4


def test_fan_black_outside_and_objects_bright():
    sizes, aspects = [], []
    for seed in range(30):
        f = synth_frame(seed)
        assert f.image[0].max() == 0 and f.image[:, 0].max() == 0  # corners outside the fan
        assert 1 <= len(f.boxes) <= 5
        for x1, y1, x2, y2 in f.boxes:
            assert 0 <= x1 < x2 <= 320 and 0 <= y1 < y2 <= 480
            inside = f.image[int(y1) : int(y2), int(x1) : int(x2)].astype(float)
            assert inside.mean() > f.image[f.image > 0].mean()  # brighter than the fan's average
            sizes.append(np.sqrt((x2 - x1) * (y2 - y1)))
            aspects.append((x2 - x1) / (y2 - y1))
    assert min(sizes) < 30 and max(sizes) > 80  # several sizes
    assert min(aspects) < 0.6 and max(aspects) > 1.6  # and aspect ratios


def test_config_size():
    f = synth_frame(0, SynthConfig(width=200, height=150))
    assert f.image.shape == (150, 200)
