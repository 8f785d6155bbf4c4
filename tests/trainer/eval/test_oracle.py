"""sonar-oracle: best IoU of any window per box, pooled and per class (hand-computed)."""

import numpy as np
import pytest
from sonar_proposals.trainer.data import Sample
from sonar_proposals.trainer.eval.oracle import best_ious, main, oracle_table
from sonar_proposals.trainer.window_presets import resolve_windows


def test_oracle_of_the_paper_window_by_hand():
    """A 96x100 frame holds two 96x96 windows: x 0..96 and 4..100 (stride 4, no padding)."""
    image = np.zeros((96, 100), np.uint8)
    boxes = np.array([[4, 0, 100, 96], [0, 0, 48, 48], [0, 0, 96, 72]], np.float32)
    s = Sample("f", image, boxes, ("Can", "Can", "Wall"))
    best = best_ious([s], resolve_windows("paper"))
    # 1.0 (exactly the second window); 48*48 / 96*96 = 0.25; 96*72 / 96*96 = 0.75
    np.testing.assert_allclose(best, [1.0, 0.25, 0.75], rtol=1e-6)
    table = oracle_table([s], resolve_windows("paper"), (0.5, 0.8))
    assert table["all"] == pytest.approx({0.5: 2 / 3, 0.8: 1 / 3})
    assert table["Can"] == pytest.approx({0.5: 0.5, 0.8: 0.5})
    assert table["Wall"] == pytest.approx({0.5: 1.0, 0.8: 0.0})


def test_oracle_errors_are_one_line(tmp_path, capsys):
    assert main(["--data", str(tmp_path / "nowhere"), "--windows", "grid21"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("sonar-oracle: error: ") and err.count("\n") == 1
    assert main(["--windows", "grid99", "--data", str(tmp_path)]) == 2
    assert "unknown window configuration" in capsys.readouterr().err
