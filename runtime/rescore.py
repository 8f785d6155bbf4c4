"""The rescorer, the product's second stage (runtime/stages.py): re-ranks a frame's best proposals.

A proposal model may name a rescorer in its metadata (``rescorer``: a file beside it, written by
export/rescore_network.py). :func:`load_second_stage` loads it; the engine then hands it its best
``ProposalConfig.rescore`` proposals: each box is cropped (runtime/crops.py), the crops and
:func:`~.contract.rescore_extras` go through one ``session.run`` per chunk, and the rescored boxes come
first, best first (:func:`rerank`). Names and formats are those of runtime/contract.py.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .boxes import box_anchors, decode_deltas, nms
from .contract import (
    BOX_DELTAS_KEY,
    CROP_CONTEXT_KEY,
    CROP_SIZE_KEY,
    CROPS_INPUT,
    DELTA_SCALE,
    DELTAS_OUTPUT,
    EXTRAS_INPUT,
    NUM_EXTRAS,
    RESCORE_CONFIG_KEY,
    RESCORE_FORMAT,
    RESCORE_INPUTS,
    RESCORE_VERSION,
    SCORE_OUTPUT,
    rescore_extras,
)
from .crops import crop_canvas, padded_canvas
from .errors import ModelError, first_line
from .loader import ModelInfo, new_session
from .stages import ProposalConfig, Proposals

MAX_CROP = 256  # largest crop side a rescorer may ask for
CHUNK = 512  # proposals per session.run


@dataclass(frozen=True)
class RescorerInfo:
    path: Path
    model_id: str
    size: int
    context: float
    metadata: dict
    box_deltas: bool = False


def _read_info(p: Path, meta: dict) -> RescorerInfo:
    if meta.get("sonar_proposals.format") != RESCORE_FORMAT:
        raise ModelError(f"{p}: not a sonar-proposals rescorer (no {RESCORE_FORMAT!r} metadata)")
    version = meta.get("sonar_proposals.version")
    if version != str(RESCORE_VERSION):
        raise ModelError(f"{p}: rescorer format version {version!r}, this runtime reads {RESCORE_VERSION}")
    try:
        cfg = json.loads(meta[RESCORE_CONFIG_KEY])
        size, context = int(cfg[CROP_SIZE_KEY]), float(cfg[CROP_CONTEXT_KEY])
        refine = bool(cfg.get(BOX_DELTAS_KEY, False))
    except (KeyError, ValueError, TypeError) as exc:
        raise ModelError(f"{p}: incomplete rescorer metadata ({exc})") from None
    if not (1 <= size <= MAX_CROP and 0 < context <= 100):
        raise ModelError(f"{p}: rescorer crop size {size} / context {context} out of range")
    return RescorerInfo(p, str(meta.get("model_id", "")), size, context, meta, refine)


class Rescorer:
    """A :class:`~.stages.SecondStage`: an ONNX rescorer run with onnxruntime."""

    def __init__(self, path: str | os.PathLike, threads: int = 1):
        p = Path(path)
        if not p.is_file():
            raise ModelError(f"{p}: rescorer file not found")
        self.session = new_session(p, threads, "rescorer")
        self.info = _read_info(p, dict(self.session.get_modelmeta().custom_metadata_map))
        refine, size = self.info.box_deltas, self.info.size
        names = tuple(i.name for i in self.session.get_inputs())
        outs = tuple(o.name for o in self.session.get_outputs())
        want = (SCORE_OUTPUT, DELTAS_OUTPUT) if refine else (SCORE_OUTPUT,)
        if names != RESCORE_INPUTS or outs != want:
            raise ModelError(
                f"{p}: rescorer inputs/outputs {list(names)}/{list(outs)}, expected "
                f"{list(RESCORE_INPUTS)}/{list(want)}"
            )
        self.outputs = list(want)
        feeds = {
            CROPS_INPUT: np.zeros((1, 1, size, size), np.float32),
            EXTRAS_INPUT: np.zeros((1, NUM_EXTRAS), np.float32),
        }
        try:  # one dummy crop now, so that a rescorer that loads but cannot run fails at start
            out = self.session.run(self.outputs, feeds)
            shapes_ok = out[0].size == 1 and (not refine or out[1].size == 4)
        except Exception as exc:  # onnxruntime raises several private exception types
            raise ModelError(
                f"{p}: rescorer does not run on {size}x{size} crops ({first_line(exc)})"
            ) from None
        if not shapes_ok:
            raise ModelError(
                f"{p}: rescorer outputs {[o.shape for o in out]} for one crop, expected (1,) and (1, 4)"
            )

    @property
    def model_id(self) -> str:
        return self.info.model_id

    def score(
        self, image: np.ndarray, boxes: np.ndarray, scores: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """New scores (N,) float32 in [0, 1] and boxes (N, 4) (refined when the rescorer has box
        deltas, else ``boxes``) for ``boxes`` (N, 4) xyxy with first-stage ``scores``; ``image``
        (H, W) in the proposal model's units (the engine's working frame, float32)."""
        if boxes.shape[0] == 0:
            return np.zeros(0, np.float32), boxes
        extras = rescore_extras(boxes, scores)  # (N, 3)
        canvas = padded_canvas(image)  # once per frame, whatever the number of chunks
        new, deltas = [], []
        for i in range(0, boxes.shape[0], CHUNK):  # bounded memory however many are rescored
            crops = crop_canvas(canvas, boxes[i : i + CHUNK], self.info.size, self.info.context)[:, None]
            out = self.session.run(self.outputs, {CROPS_INPUT: crops, EXTRAS_INPUT: extras[i : i + CHUNK]})
            new.append(out[0].reshape(-1))  # (n,)
            if self.info.box_deltas:
                deltas.append(out[1].reshape(-1, 4))  # (n, 4)
        score = np.concatenate(new).astype(np.float32, copy=False)
        if not self.info.box_deltas:
            return score, boxes
        return score, refine_boxes(boxes, np.concatenate(deltas), image.shape)

    def rescore(self, frame: np.ndarray, proposals: Proposals, config: ProposalConfig) -> Proposals:
        """The best ``config.rescore`` proposals re-ranked by their new scores (refined and suppressed
        again among themselves when the rescorer predicts deltas), then the rest; at most top_k."""
        head = min(config.rescore, len(proposals))
        new, boxes = self.score(frame, proposals.boxes[:head], proposals.scores[:head])
        refined = self.info.box_deltas
        b, s = rerank(
            proposals.boxes,
            proposals.scores,
            new,
            config.top_k,
            boxes if refined else None,
            config.nms_iou if refined else None,
        )
        return Proposals(b, s)


def load_second_stage(info: ModelInfo, threads: int = 1) -> Rescorer | None:
    """The second stage a proposal model names in its metadata (None: it names none)."""
    return Rescorer(info.rescorer, threads) if info.rescorer else None


def refine_boxes(boxes: np.ndarray, deltas: np.ndarray, frame: tuple[int, ...]) -> np.ndarray:
    """Proposals moved by the rescorer's deltas (N, 4) (runtime/boxes.py's encoding)."""
    d = np.ascontiguousarray(np.asarray(deltas, np.float32).reshape(-1, 4).T)  # (4, N)
    return decode_deltas(
        box_anchors(boxes), d, DELTA_SCALE, (frame[0], frame[1]), np.asarray(boxes, np.float32)
    )


def rerank(
    boxes: np.ndarray,
    scores: np.ndarray,
    new: np.ndarray,
    keep: int | None,
    new_boxes: np.ndarray | None = None,
    nms_iou: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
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
