"""The steps of ``sonar-train``'s loop on the training frames (trainer/train.py runs them): a run's
shared :class:`Fit`, the batches of the crops input, one frame's squared error, the validation loss,
and one epoch of each input."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..export.networks import feature_cell_logits
from ..runtime.windows import WindowConfig, padded_levels
from .copypaste import paste
from .hard import hard_cells, target_maps
from .patches import augment, build_patches
from .sonars import Reference, apply, draw, normalise, to_uint8
from .targets import frame_ious, sample_cells
from .train_config import TrainConfig


@dataclass(frozen=True)
class Fit:
    """What the steps of one training run share: its configuration, window set, network, optimiser,
    pixel normalisation and the one generator every draw on the training frames comes from."""

    cfg: TrainConfig
    wcfg: WindowConfig
    model: Any
    opt: Any
    norm: dict
    rng: np.random.Generator
    reference: Reference | None = None  # --intensity: a training frame's stream (trainer/sonars.py)


def batches(fit: Fit, ps, shuffle: bool):
    """Normalised (x (B, 1, S, S), targets (B, K)) batches of a PatchSet, shuffled by ``fit.rng``."""
    import torch

    idx = fit.rng.permutation(len(ps)) if shuffle else np.arange(len(ps))
    for i in range(0, len(idx), fit.cfg.batch_size):
        j = np.sort(idx[i : i + fit.cfg.batch_size])
        x = torch.from_numpy(ps.patches[j].astype(np.float32)).unsqueeze(1)  # (B, 1, S, S)
        yield (x - fit.norm["mean"]) / fit.norm["std"], torch.from_numpy(ps.targets[j])


def frame_sse(fit: Fit, image, cells, targets=None):
    """Sum of squared errors and count of one frame's cells (plus, given the frame's target maps, its
    ``hard_cells`` worst cells), the backbone run once per level."""
    import torch

    model, norm = fit.model, fit.norm
    levels = padded_levels(image, fit.wcfg)
    lv_, row_, col_, tg_ = cells.level, cells.row, cells.col, cells.target
    # Hard cells: every level that has cells (a small frame's coarsest level may have none).
    use = [lv for lv in range(len(levels)) if targets[lv].size] if targets is not None else np.unique(lv_)
    feats = {}
    for lv in use:
        x = torch.from_numpy((levels[lv] - norm["mean"]) / norm["std"])[None, None]  # (1, 1, Hp, Wp)
        feats[int(lv)] = model.features(x)  # (1, C, Hp/4, Wp/4)
    if targets is not None:
        taken = set(zip(lv_.tolist(), row_.tolist(), col_.tolist()))
        hl, hr, hc, ht = hard_cells(model, feats, targets, taken, fit.cfg.hard_cells)
        if ht is not None:
            lv_, row_, col_ = (
                np.concatenate([lv_, hl]),
                np.concatenate([row_, hr]),
                np.concatenate([col_, hc]),
            )
            tg_ = np.concatenate([tg_, ht])
    sse = torch.zeros(())
    for lv in np.unique(lv_):
        sel = lv_ == lv
        rows, cols = torch.from_numpy(row_[sel]), torch.from_numpy(col_[sel])
        pred = torch.sigmoid(feature_cell_logits(model, feats[int(lv)], rows, cols))  # (M, K)
        sse = sse + ((pred - torch.from_numpy(tg_[sel])) ** 2).sum()
    return sse, tg_.size


def evaluate(fit: Fit, val) -> float:
    """Mean squared error over the validation cells (:func:`validation_set`)."""
    import torch

    fit.model.eval()
    tot, n = 0.0, 0
    with torch.no_grad():
        if fit.cfg.input == "crops":
            for x, y in batches(fit, val, False):
                tot += float(((fit.model(x) - y) ** 2).sum())
                n += y.numel()
        else:
            for im, cells in val:
                tot += float(frame_sse(fit, im, cells)[0])
                n += cells.target.size
    return tot / max(n, 1)


def epoch_frames(fit: Fit, frames, bar) -> tuple[float, int]:
    """One epoch of ``--input frames``: every training frame in a fresh order, augmented, with made
    objects pasted (``--paste``), as another sonar or setting (``--sonars``, trainer/sonars.py) and
    normalised (``--intensity``), its cells sampled anew; a step every ``frames_per_step`` frames.
    Returns the sum of squared errors and the count of targets."""
    cfg, rng, opt = fit.cfg, fit.rng, fit.opt
    fit.model.train()
    run, seen = 0.0, 0
    opt.zero_grad(set_to_none=True)
    for k, i in enumerate(rng.permutation(len(frames))):
        img, boxes = augment(*frames[i], rng, cfg.flip, cfg.gain)
        if cfg.paste:
            img, boxes = paste(img, boxes, cfg.paste, rng)
        if cfg.sonars or cfg.intensity:
            ops = draw(rng, cfg.sonars, cfg.sonar_changes)
            u8, boxes = apply(to_uint8(img), boxes, ops)
            ref = fit.reference
            img = normalise(u8, ref.stream(ops, rng), ref.norm) if ref is not None else u8.astype(np.float32)
        h, w = img.shape
        ious = frame_ious(boxes, h, w, fit.wcfg)
        cells = sample_cells(boxes, h, w, fit.wcfg, rng, cfg.num_negatives, cfg.max_positives, per_level=ious)
        if len(cells.level) == 0:
            continue
        sse, count = frame_sse(fit, img, cells, target_maps(ious) if cfg.hard_cells else None)
        (sse / count / cfg.frames_per_step).backward()
        if (k + 1) % cfg.frames_per_step == 0:
            opt.step()
            opt.zero_grad(set_to_none=True)
        run += float(sse.detach())
        seen += count
        bar.update(1)
        bar.set_postfix(loss=f"{run / seen:.4f}")
    opt.step()
    return run, seen


def epoch_crops(fit: Fit, frames, epoch: int) -> tuple[float, int, int]:
    """One epoch of ``--input crops`` (the paper's): patches sampled anew from every training frame,
    then shuffled batches. Returns the sum of squared errors, the count of targets and of patches."""
    import torch
    from tqdm import tqdm

    cfg = fit.cfg
    with tqdm(total=len(frames), desc=f"epoch {epoch + 1} sample", leave=False, disable=None) as bar:
        ps = build_patches(
            frames, fit.wcfg, fit.rng, cfg.num_negatives, cfg.max_positives, cfg.flip, cfg.gain, bar
        )
    fit.model.train()
    run, seen = 0.0, 0
    total = -(-len(ps) // cfg.batch_size)
    bar = tqdm(batches(fit, ps, True), total=total, desc=f"epoch {epoch + 1}", leave=False, disable=None)
    for x, y in bar:
        loss = torch.mean((fit.model(x) - y) ** 2)
        fit.opt.zero_grad(set_to_none=True)
        loss.backward()
        fit.opt.step()
        run += float(loss.detach()) * y.numel()
        seen += y.numel()
        bar.set_postfix(loss=f"{run / seen:.4f}")
    return run, seen, len(ps)
