"""Run the rescoring stage (export/rescore.py) on a frame's best proposals, with onnxruntime.

A proposal model may name a rescorer in its metadata (``rescorer``: a file beside it). The engine then
re-ranks its best ``ProposalConfig.rescore`` proposals by the rescorer's score: each box is cropped
(runtime/crops.py), the crops and :func:`~.crops.rescore_extras` go through one ``session.run``,
and the rescored boxes come first, best first.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .boxes import nms
from .crops import crop_canvas, padded_canvas, rescore_extras
from .errors import ModelError
from .model import DELTA_SCALE, first_line, new_session

RESCORE_FORMAT = "sonar-proposals-rescore"
RESCORE_VERSION = 1
INPUTS = ("crops", "extras")
OUTPUT = "score"
MAX_CROP = 256  # largest crop side a rescorer may ask for
CHUNK = 512  # proposals per session.run
DELTAS = "deltas"  # optional: (N, 4) box deltas relative to each proposal (runtime/engine.decode_deltas)


@dataclass(frozen=True)
class RescorerInfo:
    path: Path
    model_id: str
    size: int
    context: float
    metadata: dict
    box_deltas: bool = False


class Rescorer:
    def __init__(self, path: str | os.PathLike, threads: int = 1):
        p = Path(path)
        if not p.is_file():
            raise ModelError(f"{p}: rescorer file not found")
        self.session = new_session(p, threads, "rescorer")
        meta = dict(self.session.get_modelmeta().custom_metadata_map)
        if meta.get("sonar_proposals.format") != RESCORE_FORMAT:
            raise ModelError(f"{p}: not a sonar-proposals rescorer (no {RESCORE_FORMAT!r} metadata)")
        if meta.get("sonar_proposals.version") != str(RESCORE_VERSION):
            raise ModelError(f"{p}: rescorer format version {meta.get('sonar_proposals.version')!r}, "
                             f"this runtime reads {RESCORE_VERSION}")  # fmt: skip
        try:
            cfg = json.loads(meta["rescore_config"])
            size, context, refine = (
                int(cfg["size"]),
                float(cfg["context"]),
                bool(cfg.get("box_deltas", False)),
            )
        except (KeyError, ValueError, TypeError) as exc:
            raise ModelError(f"{p}: incomplete rescorer metadata ({exc})") from None
        if not (1 <= size <= MAX_CROP and 0 < context <= 100):
            raise ModelError(f"{p}: rescorer crop size {size} / context {context} out of range")
        names = tuple(i.name for i in self.session.get_inputs())
        outs = tuple(o.name for o in self.session.get_outputs())
        want = (OUTPUT, DELTAS) if refine else (OUTPUT,)
        if names != INPUTS or outs != want:
            raise ModelError(f"{p}: rescorer inputs/outputs {list(names)}/{list(outs)}, expected "
                             f"{list(INPUTS)}/{list(want)}")  # fmt: skip
        self.info = RescorerInfo(p, str(meta.get("model_id", "")), size, context, meta, refine)
        self.outputs = list(want)
        try:  # one dummy crop now, so that a rescorer that loads but cannot run fails at start
            out = self.session.run(self.outputs, {"crops": np.zeros((1, 1, size, size), np.float32),
                                                  "extras": np.zeros((1, 3), np.float32)})  # fmt: skip
            shapes_ok = out[0].size == 1 and (not refine or out[1].size == 4)
        except Exception as exc:  # onnxruntime raises several private exception types
            raise ModelError(
                f"{p}: rescorer does not run on {size}x{size} crops ({first_line(exc)})"
            ) from None
        if not shapes_ok:
            raise ModelError(
                f"{p}: rescorer outputs {[o.shape for o in out]} for one crop, expected (1,) and (1, 4)"
            )

    def score(
        self, image: np.ndarray, boxes: np.ndarray, scores: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """New scores (N,) float32 in [0, 1] and boxes (N, 4) (refined when the rescorer has box
        deltas, else ``boxes``) for ``boxes`` (N, 4) xyxy with first-stage ``scores``; ``image``
        (H, W) in raw pixel units, any real dtype."""
        if boxes.shape[0] == 0:
            return np.zeros(0, np.float32), boxes
        extras = rescore_extras(boxes, scores)  # (N, 3)
        canvas = padded_canvas(image)  # once per frame, whatever the number of chunks
        new, deltas = [], []
        for i in range(0, boxes.shape[0], CHUNK):  # bounded memory however many are rescored
            crops = crop_canvas(canvas, boxes[i : i + CHUNK], self.info.size, self.info.context)[:, None]
            out = self.session.run(self.outputs, {"crops": crops, "extras": extras[i : i + CHUNK]})
            new.append(out[0].reshape(-1))  # (n,)
            if self.info.box_deltas:
                deltas.append(out[1].reshape(-1, 4))  # (n, 4)
        score = np.concatenate(new).astype(np.float32, copy=False)
        if not self.info.box_deltas:
            return score, boxes
        return score, refine_boxes(boxes, np.concatenate(deltas), image.shape)


def box_anchors(boxes: np.ndarray) -> np.ndarray:
    """(N, 4) xyxy -> float32 (4, N) cx, cy, w, h, sides at least 1 pixel."""
    b = np.asarray(boxes, np.float32).reshape(-1, 4)
    w, h = np.maximum(b[:, 2] - b[:, 0], 1.0), np.maximum(b[:, 3] - b[:, 1], 1.0)
    return np.stack([(b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2, w, h])


def refine_boxes(boxes: np.ndarray, deltas: np.ndarray, frame: tuple[int, int]) -> np.ndarray:
    """Proposals moved by the rescorer's deltas (N, 4), with the proposal network's encoding."""
    from .engine import decode_deltas  # engine imports this module

    d = np.ascontiguousarray(np.asarray(deltas, np.float32).reshape(-1, 4).T)  # (4, N)
    return decode_deltas(box_anchors(boxes), d, DELTA_SCALE, frame, np.asarray(boxes, np.float32))


def rerank(boxes: np.ndarray, scores: np.ndarray, new: np.ndarray, keep: int | None,
           new_boxes: np.ndarray | None = None, nms_iou: float | None = None):  # fmt: skip
    """The first ``len(new)`` proposals (the head) re-sorted by their new scores, best first, ties in the
    old order. With ``new_boxes`` those replace them, and with ``nms_iou`` the head is suppressed again:
    the survivors come first, the suppressed ones (duplicates after refinement) right after them, so
    the head only changes order. Then the rest in their old order. Scores are the running minimum
    along this order, so the list stays sorted best first; at most ``keep`` are returned.
    Returns (boxes, scores)."""
    r = new.shape[0]
    head_b = boxes[:r] if new_boxes is None else new_boxes
    order = np.argsort(-new, kind="stable")
    if nms_iou is not None and r:
        kept = nms(head_b, new, nms_iou)  # best first, ties in the old order
        demoted = order[~np.isin(order, kept)]
        order = np.concatenate([kept, demoted])
    b = np.concatenate([head_b[order], boxes[r:]])[:keep]
    s = np.minimum.accumulate(np.concatenate([new[order], scores[r:]]).astype(np.float32))[:keep]
    return np.ascontiguousarray(b), np.ascontiguousarray(s)
