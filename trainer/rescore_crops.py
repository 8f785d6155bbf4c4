"""The rescorer's training examples (``sonar-train-rescore``, trainer/rescore_train.py): a proposal model's own
proposals on each frame, cropped (runtime/crops.py), with their targets.

:func:`proposal_crops` gives a :class:`CropSet`: every proposal's crop, its best IoU against the frame's
boxes (the score's target) and its deltas towards that box; ``jitter`` jittered copies of every box
(:func:`jittered`) that teach the deltas only; ``paste`` objects pasted into each training frame first
(trainer/copypaste.py); and, with the frames' masks (trainer/masks.py, ``mask_weight``), which
pixels of each crop are object: the object's extent, a target that is the same for every class.
:func:`speckled` is sonar's multiplicative speckle laid over training crops (``speckle``)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..runtime.boxes import box_anchors, box_iou, encode_deltas
from ..runtime.contract import DELTA_SCALE, NUM_EXTRAS, rescore_extras
from ..runtime.crops import crop_boxes
from ..runtime.engine import ProposalConfig
from .copypaste import paste
from .patches import flip_lr
from .rescore_config import RescoreTrainConfig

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
    weights: np.ndarray  # (M,) float32: loss weights (``real_weight``)
    objects: np.ndarray  # (M, S, S) uint8: share of each crop pixel that is object, 0-255; none without masks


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


def _object_crops(fg: np.ndarray | None, boxes: np.ndarray, cfg: RescoreTrainConfig) -> list[np.ndarray]:
    """``boxes``' crops of the object pixels ``fg`` (float32 0/1), as the image's: [(B, S, S) uint8]."""
    if fg is None:
        return []
    return [np.rint(crop_boxes(fg, boxes, cfg.size, cfg.context) * 255).astype(np.uint8)]


def proposal_crops(
    engine, frames, cfg: RescoreTrainConfig, flip: bool, progress=None, rng=None, bank=None, masks=None
) -> CropSet:
    """The examples of ``frames`` [(image, boxes)] (and their mirrors with ``flip``); with ``rng`` and
    ``cfg.jitter``, jittered boxes follow each frame's proposals (their extras take the score of the
    proposal that overlaps them most); with ``rng`` and ``cfg.paste``, objects (of ``bank``, or made)
    are pasted into each frame before its mirror is made; with ``masks`` (one (H, W) bool per frame,
    trainer/masks.py ``object_masks``), the crops' object pixels, pasted objects included."""
    pcfg = ProposalConfig(top_k=cfg.per_frame, nms_iou=cfg.nms, pre_nms=cfg.pre_nms)
    crops, extras, ious, deltas, index, props, gts, weights, objs = [], [], [], [], [], [], [], [], []
    for i, (image, boxes) in enumerate(frames):
        real = boxes.shape[0]  # the frame's own boxes come first, pasted ones after them
        fg = masks[i].copy() if masks is not None else None
        if rng is not None and cfg.paste > 0:
            img, boxes = paste(
                image.astype(np.float32),
                boxes,
                bank or [],
                cfg.paste,
                rng,
                False,
                cfg.paste_synthetic,
                cfg.paste_shapes,
                cfg.paste_edge,
                fg,
            )
            image = np.clip(np.rint(img), 0, 255).astype(np.uint8)  # the engine reads float32 as 0..1
        views = [(image, boxes, fg)]
        if flip:
            views.append((*flip_lr(image, boxes), None if fg is None else fg[:, ::-1]))
        for im, gt, fgv in views:
            im = np.ascontiguousarray(im)
            imf = im.astype(np.float32)  # the proposals' crops and the jittered boxes' crops
            fgf = None if fgv is None else np.ascontiguousarray(fgv, np.float32)
            p = engine.propose(im, pcfg)
            crops.append(crop_boxes(imf, p.boxes, cfg.size, cfg.context).astype(np.float16))
            extras.append(rescore_extras(p.boxes, p.scores))
            objs += _object_crops(fgf, p.boxes, cfg)
            if gt.shape[0] and len(p):
                iou = box_iou(p.boxes, gt)  # (P, G)
                ious.append(iou.max(1))
                d = encode_deltas(box_anchors(p.boxes), gt[iou.argmax(1)], DELTA_SCALE)  # (4, P)
                deltas.append(d.T)
                weights.append(_weights(iou, real, cfg.real_weight))
            else:
                ious.append(np.zeros(len(p), np.float32))
                deltas.append(np.zeros((len(p), 4), np.float32))
                weights.append(np.ones(len(p), np.float32))
            index.append(np.full(len(p), len(props)))
            props.append(p.boxes)
            gts.append(gt)
            if rng is not None and cfg.jitter > 0 and gt.shape[0] and len(p):
                j = jittered(gt, cfg.jitter, im.shape, rng)
                crops.append(crop_boxes(imf, j, cfg.size, cfg.context).astype(np.float16))
                extras.append(rescore_extras(j, p.scores[box_iou(j, p.boxes).argmax(1)]))
                objs += _object_crops(fgf, j, cfg)
                iou = box_iou(j, gt)
                ious.append(np.full(len(j), -1.0, np.float32))
                deltas.append(encode_deltas(box_anchors(j), gt[iou.argmax(1)], DELTA_SCALE).T)
                weights.append(_weights(iou, real, cfg.real_weight))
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
        cat(weights, (0,)).astype(np.float32),
        np.concatenate(objs) if objs else np.zeros((0, k, k), np.uint8),
    )


def _weights(iou: np.ndarray, real: int, real_weight: float) -> np.ndarray:
    """Per crop (rows of ``iou``, (M, G)): ``real_weight`` where its best box is one of the frame's own
    first ``real`` boxes and overlaps it at all, else 1 (pasted objects and background)."""
    own = (iou.argmax(1) < real) & (iou.max(1) > 0)
    return np.where(own, np.float32(real_weight), np.float32(1.0)).astype(np.float32)


def speckled(x, looks: float):
    """Crops ``x`` (B, 1, S, S) torch, half of them (drawn by torch's generator) multiplied pixel by
    pixel by Gamma(looks, 1 / looks) noise (mean 1, sd 1 / sqrt(looks)): sonar's multiplicative speckle,
    so that the fine texture of the classes seen is less to go by than the return and its shadow."""
    import torch

    g = torch.distributions.Gamma(torch.tensor(float(looks)), torch.tensor(float(looks))).sample(x.shape)
    hit = torch.rand(x.shape[0], 1, 1, 1) < 0.5
    return torch.where(hit, x * g, x)
