import numpy as np
import pytest
from sonar_proposals.runtime.windows import WindowConfig, downscale, padded_levels


def test_geometry_hand_computed():
    cfg = WindowConfig(scales=(1.0, 0.5), padding=24, shapes=((48.0, 24.0),))
    # level 0 of a 480x320 frame padded to 528x368 -> features 132x92 -> head output 109x69
    assert cfg.map_size(480, 320, 0) == (109, 69)
    assert cfg.map_size(480, 320, 1) == (49, 29)
    # cell 0 sees padded rows 0..96, its centre is 48 - 24 = 24 frame px; level 1 doubles it
    np.testing.assert_allclose(cfg.centres(3, 0), [24, 28, 32])
    np.testing.assert_allclose(cfg.centres(2, 1), [48, 56])
    w = cfg.level_windows(2, 2, 1)  # (K, rows, cols, 4)
    np.testing.assert_allclose(w[0, 0, 0], [48 - 48, 48 - 24, 48 + 48, 48 + 24])
    c = cfg.level_windows(1, 1, 1, clip_to=(60, 70))
    np.testing.assert_allclose(c[0, 0, 0], [0, 24, 70, 60])


def test_all_windows_order_and_count():
    cfg = WindowConfig.grid(sizes=(24,), aspects=(1.0, 2.0))
    n = sum(np.prod(cfg.map_size(300, 200, lv)) * 2 for lv in range(3))
    assert cfg.all_windows(300, 200).shape == (n, 4)
    assert cfg.all_windows(20, 20).shape == (0, 4)


def test_json_round_trip_and_validation():
    cfg = WindowConfig.grid()
    assert WindowConfig.from_json(cfg.to_json()) == cfg
    with pytest.raises(ValueError, match="powers of two"):
        WindowConfig(scales=(0.3,))
    with pytest.raises(ValueError, match="at least one"):
        WindowConfig(shapes=())
    with pytest.raises(ValueError, match="invalid window configuration"):
        WindowConfig.from_json('{"stride": 4}')


def test_downscale_and_padding():
    img = np.arange(30, dtype=np.float32).reshape(5, 6)
    d = downscale(img, 2)
    assert d.shape == (2, 3)
    assert d[0, 0] == np.mean([0, 1, 6, 7])
    lv = padded_levels(img, WindowConfig(scales=(1.0, 0.5), padding=3))
    assert lv[0].shape == (11, 12) and lv[1].shape == (8, 9) and lv[1][0, 0] == 0
