"""Dense training on whole frames: every cell and window shape of every pyramid level gets a target.

Objectness: the paper's eq. 2 of the window's best IoU (windows clipped to the frame, as the runtime
scores them), learned with binary cross-entropy on the soft target; windows with IoU >= ``pos_iou``
weigh ``pos_weight`` times more. Box deltas (models with ``box_deltas``): for windows with IoU >=
``pos_iou`` (and the best window of each box) the encoded offset of their best box relative to the
unclipped window (runtime/engine.py's :func:`encode_deltas`), smooth-L1. The loss of a frame is
``bce_sum / weight_sum + reg_weight * smooth_l1_mean``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..runtime.boxes import box_iou
from ..runtime.engine import encode_deltas
from ..runtime.model import DELTA_SCALE
from ..runtime.windows import WindowConfig
from .targets import EPS, objectness


@dataclass(frozen=True)
class LevelTargets:
    """Targets of one pyramid level, in the network's (K, rows, cols) order."""

    target: np.ndarray  # (K, R, C) float32 eq.-2 objectness
    weight: np.ndarray  # (K, R, C) float32 BCE weight
    reg_mask: np.ndarray  # (K, R, C) bool: windows whose deltas are trained
    reg_target: np.ndarray  # (4, K, R, C) float32 encoded deltas (zero outside reg_mask)


def dense_targets(boxes: np.ndarray, height: int, width: int, cfg: WindowConfig, eps: float = EPS,
                  pos_iou: float = 0.5, pos_weight: float = 5.0) -> list[LevelTargets]:  # fmt: skip
    """Per level the targets of every window of a ``height`` x ``width`` frame with ground truth ``boxes``
    (G, 4) xyxy. The best window of each box (over all levels) is always a regression sample."""
    boxes = np.asarray(boxes, np.float32).reshape(-1, 4)
    k, g = cfg.num_shapes, boxes.shape[0]
    ious, raws = [], []
    for level in range(len(cfg.scales)):
        rows, cols = cfg.map_size(height, width, level)
        raw = cfg.level_windows(rows, cols, level)  # (K, R, C, 4) unclipped
        clipped = cfg.level_windows(rows, cols, level, clip_to=(height, width))
        iou = box_iou(clipped.reshape(-1, 4), boxes) if g else np.zeros((k * rows * cols, 0), np.float32)
        ious.append(iou)  # (K*R*C, G)
        raws.append(raw.reshape(-1, 4))
    best_of_box = [np.zeros(i.shape[0], bool) for i in ious]
    if g:
        tops = [i.max(0) if i.shape[0] else np.full(g, -1.0) for i in ious]  # per level (G,)
        lv_best = np.argmax(np.stack(tops), axis=0)  # (G,)
        for j in range(g):
            lv = int(lv_best[j])
            if ious[lv].shape[0]:
                best_of_box[lv][int(ious[lv][:, j].argmax())] = True
    out = []
    for level, (iou, raw, forced) in enumerate(zip(ious, raws, best_of_box)):
        rows, cols = cfg.map_size(height, width, level)
        n = iou.shape[0]
        best = iou.max(1) if g else np.zeros(n, np.float32)
        which = iou.argmax(1) if g else np.zeros(n, np.int64)
        target = objectness(best, eps)
        weight = np.where(best >= pos_iou, np.float32(pos_weight), np.float32(1.0)).astype(np.float32)
        mask = ((best >= pos_iou) | forced) if g else np.zeros(n, bool)
        reg = np.zeros((4, n), np.float32)
        if mask.any():
            r = raw[mask]
            anchors = np.stack(
                [(r[:, 0] + r[:, 2]) / 2, (r[:, 1] + r[:, 3]) / 2, r[:, 2] - r[:, 0], r[:, 3] - r[:, 1]]
            )
            reg[:, mask] = encode_deltas(anchors, boxes[which[mask]], DELTA_SCALE)
        shp = (k, rows, cols)
        out.append(
            LevelTargets(target.reshape(shp), weight.reshape(shp), mask.reshape(shp), reg.reshape((4,) + shp))
        )
    return out


def frame_loss(model, levels: list[np.ndarray], targets: list[LevelTargets], norm: dict,
               reg_weight: float = 1.0, beta: float = 1.0 / 9, hard_negatives: int = 0):  # fmt: skip
    """Loss of one frame: ``levels`` are the raw padded pyramid levels (runtime/windows.padded_levels).
    Returns torch scalars (total, bce, smooth-L1) and the number of regression samples.

    ``hard_negatives`` > 0 balances the objectness loss: the weighted mean BCE of windows with a
    non-zero target, plus the mean BCE of the ``hard_negatives`` highest-loss zero-target windows of the
    frame (online hard negative mining), plus 0.1 x the mean BCE of all zero-target windows."""
    import torch
    import torch.nn.functional as F

    bce_sum, w_sum = torch.zeros(()), 0.0
    reg_sum, n_reg = torch.zeros(()), 0
    pos_terms, neg_terms = [], []
    for lvl, t in zip(levels, targets):
        if t.target.size == 0:
            continue
        x = torch.from_numpy(((lvl - norm["mean"]) / norm["std"]).astype(np.float32))[None, None]
        logits, deltas = model.dense(x)  # (1, K, R, C), (1, 4K, R, C) or None
        w = torch.from_numpy(t.weight)
        bce = F.binary_cross_entropy_with_logits(logits[0], torch.from_numpy(t.target), reduction="none")
        if hard_negatives:
            pos = torch.from_numpy(t.target > 0)
            pos_terms.append((bce[pos] * w[pos], w[pos]))
            neg_terms.append(bce[~pos])
        else:
            bce_sum = bce_sum + (bce * w).sum()
            w_sum += float(t.weight.sum())
        if deltas is not None and t.reg_mask.any():
            k = t.target.shape[0]
            d = deltas[0].reshape(4, k, *t.target.shape[1:])  # channel j*K + k -> (4, K, R, C)
            m = torch.from_numpy(t.reg_mask)
            reg_sum = reg_sum + F.smooth_l1_loss(d[:, m], torch.from_numpy(t.reg_target[:, t.reg_mask]),
                                                 beta=beta, reduction="sum")  # fmt: skip
            n_reg += int(t.reg_mask.sum())
    if hard_negatives:
        pw = torch.cat([p for p, _ in pos_terms]) if pos_terms else torch.zeros(0)
        ws = torch.cat([q for _, q in pos_terms]) if pos_terms else torch.zeros(0)
        neg = torch.cat(neg_terms) if neg_terms else torch.zeros(0)
        bce_mean = pw.sum() / ws.sum().clamp(min=1.0)
        if neg.numel():
            hard = torch.topk(neg, min(hard_negatives, neg.numel())).values
            bce_mean = bce_mean + hard.mean() + 0.1 * neg.mean()
    else:
        bce_mean = bce_sum / max(w_sum, 1.0)
    reg_mean = reg_sum / max(4 * n_reg, 1)
    return bce_mean + reg_weight * reg_mean, bce_mean, reg_mean, n_reg


def train_dense(cfg, model, mcfg, wcfg, train_frames, val_frames, desc, norm, out, model_id) -> dict:
    """``sonar-train --input dense``: Adam with a one-cycle schedule peaking at ``cfg.lr``, batches of
    ``cfg.frames_per_step`` whole frames, best.pt by the validation loss, last.pt to resume."""
    import dataclasses
    import sys
    import time

    import torch
    from tqdm import tqdm

    from ..export.checkpoint import read_checkpoint, save_checkpoint
    from ..export.model import count_parameters
    from ..runtime.windows import padded_levels
    from .patches import augment
    from .train import _write_history

    rng = np.random.default_rng(cfg.seed)
    steps_per_epoch = -(-len(train_frames) // cfg.frames_per_step)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr, total_steps=cfg.epochs * steps_per_epoch + 1,
                                                pct_start=0.15)  # fmt: skip
    start, best, best_epoch, history = 0, float("inf"), -1, []
    last = out / "last.pt"
    if cfg.init and not (cfg.resume and last.is_file()):
        model.load_state_dict(read_checkpoint(cfg.init)["state_dict"])  # warm start, fresh schedule
        print(f"initialised from {cfg.init}", file=sys.stderr)
    if cfg.resume and last.is_file():
        blob = read_checkpoint(last)
        model.load_state_dict(blob["state_dict"])
        opt.load_state_dict(blob["optimizer"])
        import warnings

        with warnings.catch_warnings():  # replay the schedule (its length follows --epochs, which may grow)
            warnings.simplefilter("ignore")
            for _ in range(blob["train_state"]["epoch"] * steps_per_epoch):
                sched.step()
        st = blob["train_state"]
        start, best, best_epoch, history = st["epoch"], st["best"], st["best_epoch"], st["history"]
        rng.bit_generator.state = st["rng"]
        print(f"resumed from {last} at epoch {start}", file=sys.stderr)
    kw = dict(eps=EPS, pos_iou=0.5, pos_weight=cfg.pos_weight)
    val = [
        (padded_levels(im.astype(np.float32), wcfg), dense_targets(b, *im.shape, wcfg, **kw))
        for im, b in val_frames
    ]

    def evaluate() -> tuple[float, float, float]:
        model.eval()
        tot = np.zeros(3)
        with torch.no_grad():
            for levels, t in val:
                loss, bce, reg, _ = frame_loss(
                    model, levels, t, norm, cfg.reg_weight, hard_negatives=cfg.hard_negatives
                )
                tot += [float(loss), float(bce), float(reg)]
        return tuple(float(v) for v in tot / max(len(val), 1))  # plain floats: checkpoints load weights_only

    params = count_parameters(model)
    print(f"{mcfg.arch}: {params} parameters, {wcfg.num_shapes} window shapes, dense, "
          f"{len(train_frames)} train / {len(val_frames)} val frames", file=sys.stderr)  # fmt: skip
    initial = evaluate()[0] if start == 0 else float("nan")
    for epoch in range(start, cfg.epochs):
        t0 = time.perf_counter()
        model.train()
        run, n = np.zeros(3), 0
        order = rng.permutation(len(train_frames))
        bar = tqdm(total=len(order), desc=f"epoch {epoch + 1}", leave=False, disable=None)
        for s in range(0, len(order), cfg.frames_per_step):
            opt.zero_grad(set_to_none=True)
            for i in order[s : s + cfg.frames_per_step]:
                img, boxes = augment(*train_frames[i], rng, cfg.flip, cfg.gain)
                t = dense_targets(boxes, *img.shape, wcfg, **kw)
                loss, bce, reg, _ = frame_loss(
                    model,
                    padded_levels(img, wcfg),
                    t,
                    norm,
                    cfg.reg_weight,
                    hard_negatives=cfg.hard_negatives,
                )
                (loss / cfg.frames_per_step).backward()
                run += [float(loss.detach()), float(bce.detach()), float(reg.detach())]
                n += 1
                bar.update(1)
            opt.step()
            sched.step()
            bar.set_postfix(loss=f"{run[0] / n:.4f}")
        bar.close()
        vl, vb, vr = evaluate()
        secs = time.perf_counter() - t0
        run = [float(v) for v in run]
        history.append({"epoch": epoch + 1, "train_loss": run[0] / max(n, 1), "val_loss": vl, "val_bce": vb,
                        "val_reg": vr, "cells": n, "seconds": secs})  # fmt: skip
        print(f"epoch {epoch + 1}: train {run[0] / max(n, 1):.5f} (bce {run[1] / max(n, 1):.5f} reg "
              f"{run[2] / max(n, 1):.5f}) val {vl:.5f} (bce {vb:.5f} reg {vr:.5f}) {secs:.0f} s", file=sys.stderr)  # fmt: skip
        metrics = {
            "val_loss": min(best, vl),
            "best_epoch": best_epoch,
            "history": history,
            "parameters": params,
        }
        common = dict(model_cfg=mcfg, window_cfg=wcfg, normalization=norm,
                      training={**desc, "config": dataclasses.asdict(cfg)}, model_id=model_id)  # fmt: skip
        if vl < best:
            best, best_epoch = vl, epoch + 1
            metrics["best_epoch"] = best_epoch
            save_checkpoint(out / "best.pt", model, metrics=metrics, **common)
        state = {"epoch": epoch + 1, "best": best, "best_epoch": best_epoch, "bad": 0, "history": history,
                 "rng": rng.bit_generator.state}  # fmt: skip
        save_checkpoint(last, model, metrics=metrics, **common,
                        extra={"optimizer": opt.state_dict(), "train_state": state,
                               "torch_rng": torch.get_rng_state()})  # fmt: skip
        _write_history(out / "history.csv", history)
    return {"initial_val_loss": initial, "best_val_loss": best, "best_epoch": best_epoch, "epochs": len(history),
            "history": history, "checkpoint": str(out / "best.pt")}  # fmt: skip
