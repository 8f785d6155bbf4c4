"""The rescorer's training examples (``sonar-train-rescore``, trainer/rescore_train.py): a proposal model's own
proposals on each frame, cropped (runtime/crops.py), with their targets.

:func:`proposal_crops` gives a :class:`CropSet`: every proposal's crop, its best IoU against the frame's
boxes (the score's target) and its deltas towards that box; ``jitter`` jittered copies of every box
(:func:`jittered`) that teach the deltas only; ``paste`` made objects pasted into each training
frame first (trainer/copypaste.py), then ``sonars`` of them shown as another sonar or setting
(trainer/sonars.py)."""

from __future__ import annotations

from dataclasses import replace
from typing import NamedTuple

import numpy as np

from ..runtime.boxes import box_anchors, box_iou, encode_deltas
from ..runtime.contract import DELTA_SCALE, NUM_EXTRAS, rescore_extras
from ..runtime.crops import crop_boxes
from ..runtime.engine import ProposalConfig
from .copypaste import paste
from .patches import flip_lr
from .rescore_config import RescoreTrainConfig
from .sonars import Reference, apply, draw

JITTER_CENTRE = 0.1  # sd of a jittered box's centre shift, as a fraction of its side
JITTER_LOG_SIDE = 0.2  # sd of the log of a jittered box's side scale


class CropSet(NamedTuple):
    """M examples from F frames (and mirrors)."""

    crops: np.ndarray  # (M, S, S) float16
    extras: np.ndarray  # (M, NUM_EXTRAS): runtime/contract.py rescore_extras
    iou: np.ndarray  # (M,) float32: best IoU with the frame's boxes; -1 for jittered boxes (deltas only)
    deltas: np.ndarray  # (M, 4) float32: towards that box
    index: np.ndarray  # (M,) int64: the frame (or mirror) a proposal is of; -1 for jittered boxes
    proposals: list[np.ndarray]  # per frame (P, 4)
    boxes: list[np.ndarray]  # per frame (G, 4), pasted objects included


def jittered(gt: np.ndarray, copies: int, shape: tuple[int, ...], rng) -> np.ndarray:
    """``copies`` jittered versions of every box of ``gt`` (G, 4) inside a frame of ``shape``:
    (copies * G, 4) float32, at least 2 pixels a side."""
    if copies < 1 or gt.shape[0] == 0:
        return np.zeros((0, 4), np.float32)
    g = np.repeat(gt.astype(np.float32), copies, axis=0)
    w, h = g[:, 2] - g[:, 0], g[:, 3] - g[:, 1]
    cx = (g[:, 0] + g[:, 2]) / 2 + rng.normal(0, JITTER_CENTRE, len(g)) * w
    cy = (g[:, 1] + g[:, 3]) / 2 + rng.normal(0, JITTER_CENTRE, len(g)) * h
    w = w * np.exp(rng.normal(0, JITTER_LOG_SIDE, len(g)))
    h = h * np.exp(rng.normal(0, JITTER_LOG_SIDE, len(g)))
    b = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], 1)
    b[:, 0::2] = np.clip(b[:, 0::2], 0, shape[1])
    b[:, 1::2] = np.clip(b[:, 1::2], 0, shape[0])
    ok = (b[:, 2] - b[:, 0] >= 2) & (b[:, 3] - b[:, 1] >= 2)
    return b[ok].astype(np.float32)


def proposal_crops(
    engine,
    frames,
    cfg: RescoreTrainConfig,
    flip: bool,
    progress=None,
    rng=None,
    reference: Reference | None = None,
    stream_rng=None,
) -> CropSet:
    """The examples of ``frames`` [(image, boxes)] (and their mirrors with ``flip``); with ``rng`` and
    ``cfg.jitter``, jittered boxes follow each frame's proposals (their extras take the score of the
    proposal that overlaps them most); with ``rng`` and ``cfg.paste``, made objects are pasted into
    each frame before its mirror is made. ``reference`` (trainer/sonars.py :class:`~.sonars.Reference`):
    each view normalised in a stream of its own, drawn from ``stream_rng`` (default ``rng``), as the
    first stage was trained."""
    srng = stream_rng if stream_rng is not None else rng
    pcfg = ProposalConfig(top_k=cfg.per_frame, nms_iou=cfg.nms, pre_nms=cfg.pre_nms)
    crops, extras, ious, deltas, index, props, gts = [], [], [], [], [], [], []
    for image, boxes in frames:
        if rng is not None and cfg.paste > 0:
            img, boxes = paste(image.astype(np.float32), boxes, cfg.paste, rng)
            image = np.clip(np.rint(img), 0, 255).astype(np.uint8)  # the engine reads float32 as 0..1
        ops = draw(rng, cfg.sonars, cfg.sonar_changes) if rng is not None else ()
        image, boxes = apply(image, boxes, ops)
        views = [(image, boxes)]
        if flip:
            views.append(flip_lr(image, boxes))
        for im, gt in views:
            im = np.ascontiguousarray(im)
            stream = reference.stream(ops, srng) if reference is not None and srng is not None else None
            again = None if stream is None else stream.copy()
            p = engine.propose(im, pcfg, stream=stream)
            # the proposals' crops and the jittered boxes' crops: from the frame the engine's second
            # stage sees (normalised where the proposal model names an intensity normalisation, in
            # the same stream: its statistics as propose found them)
            imf = engine.working(im, replace(pcfg, max_side=None), stream=again)[0]
            crops.append(crop_boxes(imf, p.boxes, cfg.size, cfg.context).astype(np.float16))
            extras.append(rescore_extras(p.boxes, p.scores))
            if gt.shape[0] and len(p):
                iou = box_iou(p.boxes, gt)  # (P, G)
                ious.append(iou.max(1))
                d = encode_deltas(box_anchors(p.boxes), gt[iou.argmax(1)], DELTA_SCALE)  # (4, P)
                deltas.append(d.T)
            else:
                ious.append(np.zeros(len(p), np.float32))
                deltas.append(np.zeros((len(p), 4), np.float32))
            index.append(np.full(len(p), len(props)))
            props.append(p.boxes)
            gts.append(gt)
            if rng is not None and cfg.jitter > 0 and gt.shape[0] and len(p):
                j = jittered(gt, cfg.jitter, im.shape, rng)
                crops.append(crop_boxes(imf, j, cfg.size, cfg.context).astype(np.float16))
                extras.append(rescore_extras(j, p.scores[box_iou(j, p.boxes).argmax(1)]))
                ious.append(np.full(len(j), -1.0, np.float32))
                deltas.append(encode_deltas(box_anchors(j), gt[box_iou(j, gt).argmax(1)], DELTA_SCALE).T)
                index.append(np.full(len(j), -1))
        if progress is not None:
            progress.update(1)
    k = cfg.size
    cat = lambda xs, shape: np.concatenate(xs) if xs else np.zeros(shape, np.float32)  # noqa: E731
    return CropSet(
        cat(crops, (0, k, k)),
        cat(extras, (0, NUM_EXTRAS)),
        cat(ious, (0,)).astype(np.float32),
        cat(deltas, (0, 4)).astype(np.float32),
        cat(index, (0,)).astype(np.int64),
        props,
        gts,
    )
