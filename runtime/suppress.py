"""Greedy NMS in onnxruntime's C++: the engine's suppression of a frame's candidates.

:class:`Suppressor` runs the one-node ``NonMaxSuppression`` graph shipped as runtime/kernels/nms.onnx
(built by export/nms_graph.py). It returns exactly what :func:`~.boxes.nms` returns (the reference,
checked against a loop in tests/runtime/test_suppress.py): indices of the kept boxes, best first, ties
by lower index, a box suppressed when its IoU with a kept better box is strictly greater than ``iou``,
at most ``max_output``. It is 4x faster than the numpy blocks for 100 kept boxes of 20000 candidates
and 3x for 300 (docs/EXPERIMENTS.md, issue 15), which is what keeps top-k 300 near the top-k 100 time.
:func:`candidates` and :func:`select` are the engine's choice of the windows that enter it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .boxes import nms, nms_inputs
from .errors import ModelError
from .loader import new_session
from .stages import ProposalConfig, Proposals

NMS_FILE = Path(__file__).with_name("kernels") / "nms.onnx"
NMS_INPUTS = ("boxes", "scores", "max_output", "iou")
NMS_OUTPUT = "selected"
NMS_OPSET = 11


class Suppressor:
    """``Suppressor()(boxes, scores, iou, max_output)``: :func:`~.boxes.nms` in one ``session.run``."""

    def __init__(self, path: Path = NMS_FILE):
        self.session = new_session(path, 1, "the NMS kernel")  # the kernel is sequential
        names = tuple(i.name for i in self.session.get_inputs())
        if names != NMS_INPUTS:
            raise ModelError(f"{path}: NMS kernel inputs {list(names)}, expected {list(NMS_INPUTS)}")

    def __call__(self, boxes, scores, iou: float, max_output: int | None = None) -> np.ndarray:
        b, s, limit = nms_inputs(boxes, scores, iou, max_output)
        if b.shape[0] == 0 or limit <= 0:
            return np.zeros(0, np.int64)
        feeds = {
            NMS_INPUTS[0]: b[None],
            NMS_INPUTS[1]: s[None, None],
            NMS_INPUTS[2]: np.array([limit], np.int64),
            NMS_INPUTS[3]: np.array([iou], np.float32),
        }
        selected = self.session.run([NMS_OUTPUT], feeds)[0]  # (M, 3): batch, class, index
        return np.ascontiguousarray(selected[:, 2], dtype=np.int64)


def _widen(top_k: int | None, r: int) -> int | None:
    return None if top_k is None else max(top_k, r)


def candidates(scores: np.ndarray, cfg: ProposalConfig) -> np.ndarray:
    """Indices of the windows that enter NMS: the best ``pre_nms`` (ranking) or objectness >= T_o."""
    if cfg.threshold is not None:
        return np.flatnonzero(scores >= cfg.threshold)
    total = scores.shape[0]
    n = min(cfg.pre_nms, total)
    return np.argpartition(scores, total - n)[total - n :] if 0 < n < total else np.arange(total)


def _suppress(b: np.ndarray, s: np.ndarray, cfg: ProposalConfig, nms_fn=nms) -> Proposals:
    keep = nms_fn(b, s, cfg.nms_iou, max_output=cfg.top_k)
    return Proposals(np.ascontiguousarray(b[keep]), np.ascontiguousarray(s[keep]))


def select(boxes: np.ndarray, scores: np.ndarray, cfg: ProposalConfig, nms_fn=nms) -> Proposals:
    """Ranking (top k of the best ``pre_nms``) or thresholding (objectness >= T_o), then NMS
    (``nms_fn``: runtime/boxes.py :func:`~.boxes.nms`, or the engine's :class:`~.suppress.Suppressor`)."""
    idx = candidates(scores, cfg)
    return _suppress(boxes[idx], scores[idx], cfg, nms_fn)
