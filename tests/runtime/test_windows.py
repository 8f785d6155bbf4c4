import numpy as np
import pytest
from sonar_proposals.runtime.errors import ConfigError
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
    cfg = WindowConfig.grid(sizes=(24,), aspects=(1.0, 2.0))  # receptive 96, stride 4, padding 24
    # 300x200 frame: level 0 (348//4 - 23, 248//4 - 23) = 64 x 39 cells, level 1 (150x100 padded to
    # 198x148) 26 x 14, level 2 (75x50 -> 123x98) 7 x 1; two shapes each: 2 * (2496 + 364 + 7)
    assert [cfg.map_size(300, 200, lv) for lv in range(3)] == [(64, 39), (26, 14), (7, 1)]
    win = cfg.all_windows(300, 200)
    assert win.shape == (5734, 4)
    # network order (K, rows, cols) per level: shape 0 of cell (0, 0) centred at (24, 24), then (0, 1)
    np.testing.assert_allclose(win[0], [12, 12, 36, 36])
    np.testing.assert_allclose(win[1], [16, 12, 40, 36])
    np.testing.assert_allclose(
        win[64 * 39], [24 - 16.9705, 24 - 8.4855, 24 + 16.9705, 24 + 8.4855], atol=1e-3
    )
    assert cfg.all_windows(20, 20).shape == (0, 4)


def test_stride_8_windows_sit_on_the_cells():
    cfg = WindowConfig(receptive=96, stride=8, padding=0, scales=(1.0,), shapes=((96.0, 96.0),))
    # 96 px seen through stride 8 = 12 cells: a 200x120 frame has 200//8 - 11 = 14 rows, 120//8 - 11 = 4 cols
    assert cfg.map_size(200, 120, 0) == (14, 4)
    np.testing.assert_allclose(cfg.centres(4, 0), [48, 56, 64, 72])  # 8 * i + 96 / 2
    win = cfg.all_windows(200, 120)
    assert win.shape == (56, 4)
    np.testing.assert_allclose(win[1 * 4 + 2], [16, 8, 112, 104])  # row 1, col 2: centre (64, 56)
    np.testing.assert_allclose(win[-1], [24, 104, 120, 200])  # row 13, col 3: centre (72, 152)


def test_window_config_checked_against_the_model():
    WindowConfig().check_model(96, 4, "m.pt")
    with pytest.raises(ConfigError, match=r"m.pt: .*receptive 96, stride 8.*input size 96, downsampling 4"):
        WindowConfig(stride=8).check_model(96, 4, "m.pt")
    with pytest.raises(ConfigError, match=r"receptive 64, stride 4.*input size 96"):
        WindowConfig(receptive=64).check_model(96, 4, "m.pt")
    with pytest.raises(ConfigError, match="multiple of stride"):
        WindowConfig(receptive=90, stride=4)


def test_json_round_trip_and_validation():
    cfg = WindowConfig.grid()
    assert WindowConfig.from_json(cfg.to_json()) == cfg
    with pytest.raises(ConfigError, match="powers of two"):
        WindowConfig(scales=(0.3,))
    with pytest.raises(ConfigError, match="at least one"):
        WindowConfig(shapes=())
    with pytest.raises(ConfigError, match="invalid window configuration"):
        WindowConfig.from_json('{"stride": 4}')


def test_downscale_and_padding():
    img = np.arange(30, dtype=np.float32).reshape(5, 6)
    d = downscale(img, 2)
    assert d.shape == (2, 3)
    assert d[0, 0] == np.mean([0, 1, 6, 7])
    lv = padded_levels(img, WindowConfig(scales=(1.0, 0.5), padding=3))
    assert lv[0].shape == (11, 12) and lv[1].shape == (8, 9) and lv[1][0, 0] == 0
