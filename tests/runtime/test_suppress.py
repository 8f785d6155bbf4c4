"""The engine's NMS kernel (onnxruntime's NonMaxSuppression) against the numpy NMS and the loop reference."""

import numpy as np
import pytest
from sonar_proposals.runtime.boxes import nms
from sonar_proposals.runtime.errors import ModelError
from sonar_proposals.runtime.suppress import Suppressor


@pytest.fixture(scope="module")
def kernel():
    return Suppressor()


def _boxes(rng, n, side=100.0, size=40.0):
    xy = rng.uniform(0, side, (n, 2))
    wh = rng.uniform(1, size, (n, 2))
    return np.concatenate([xy, xy + wh], 1).astype(np.float32)


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("thr", [0.0, 0.3, 0.5, 0.7, 1.0])
def test_kernel_matches_reference_with_ties(kernel, reference_nms, seed, thr):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 150))
    boxes = _boxes(rng, n)
    scores = rng.choice(np.linspace(0, 1, 15), n).astype(np.float32)  # ties on purpose
    got = kernel(boxes, scores, thr)
    assert got.dtype == np.int64
    assert got.tolist() == reference_nms(boxes.tolist(), scores.tolist(), thr)
    for k in (1, 3, n):
        assert kernel(boxes, scores, thr, max_output=k).tolist() == got[:k].tolist()


def test_kernel_matches_numpy_nms_on_a_window_grid(kernel):
    """Grid windows like the engine's (many exact duplicates and equal-area neighbours)."""
    rng = np.random.default_rng(7)
    xs, ys = np.meshgrid(np.arange(0, 200, 8), np.arange(0, 120, 8))
    rows = []
    for w, h in ((24, 24), (12, 48), (48, 12), (48, 48), (34, 34)):
        rows.append(np.stack([xs.ravel(), ys.ravel(), xs.ravel() + w, ys.ravel() + h], 1))
    boxes = np.clip(np.concatenate(rows), 0, 180).astype(np.float32)
    scores = rng.random(boxes.shape[0]).astype(np.float32).round(2)
    for thr, k in ((0.5, 100), (0.5, 300), (0.8, 50), (0.3, None)):
        assert kernel(boxes, scores, thr, k).tolist() == nms(boxes, scores, thr, k).tolist()


def test_degenerate_boxes_never_suppress(kernel):
    boxes = np.array([[5, 5, 5, 5], [5, 5, 5, 5], [0, 0, 10, 10], [0, 0, 10, 10]], np.float32)
    scores = np.array([0.9, 0.8, 0.7, 0.6], np.float32)
    assert kernel(boxes, scores, 0.5).tolist() == [0, 1, 2] == nms(boxes, scores, 0.5).tolist()


def test_empty_and_zero_limit(kernel):
    k = kernel(np.zeros((0, 4)), np.zeros(0), 0.5)
    assert k.dtype == np.int64 and k.shape == (0,)
    assert kernel(np.ones((2, 4)), np.ones(2), 0.5, max_output=0).shape == (0,)


def test_rejects_bad_input(kernel):
    with pytest.raises(ValueError, match="2 boxes but 3 scores"):
        kernel(np.zeros((2, 4)), np.zeros(3), 0.5)
    with pytest.raises(ValueError, match=r"must be in \[0, 1\]"):
        kernel(np.zeros((2, 4)), np.zeros(2), 1.5)


def test_missing_or_broken_kernel_file_is_one_line(tmp_path):
    with pytest.raises(ModelError, match="nms.onnx: cannot load the NMS kernel"):
        Suppressor(tmp_path / "nms.onnx")
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not a graph")
    with pytest.raises(ModelError, match="bad.onnx: cannot load the NMS kernel"):
        Suppressor(bad)
