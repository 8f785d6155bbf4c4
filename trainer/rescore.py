"""``sonar-train-rescore``: train the rescoring stage on a proposal model's own proposals.

For every training frame (and its left-right mirror) the proposal model (an exported ONNX file) gives
its best ``per_frame`` proposals after NMS; each is cropped (runtime/crops.py) and labelled with its
best IoU against the frame's boxes. The rescorer (export/rescore.py) learns that IoU with binary
cross-entropy on soft targets, and (``box_deltas``) the deltas towards that box for proposals with
IoU >= ``reg_iou``. ``jitter`` adds, per training frame (and mirror), that many jittered copies of
every box (centre moved by N(0, 0.1) of its side, each side scaled by exp(N(0, 0.2))) that teach the
deltas only: the proposals alone give few examples close to the object, which is where the last few
pixels of a tight box are learnt. ``paste`` puts 0..N objects into every training frame first
(trainer/copypaste.py: cut from the training frames' masks, or made with probability
``paste_synthetic``), as ``sonar-train --paste`` does for the first stage. ``size_cue`` False
(``--no-size-cue``): the box's log width and height (runtime/contract.py ``rescore_extras``) are not
used, their weights held at 0 so the exported rescorer ignores them; it judges a proposal by its crop
and first-stage score alone, not by the sizes the seen classes have (docs/RESULTS.md, 10b).
``paste_edge``: the share of pasted objects placed across the fan's edge (trainer/copypaste.py).
``real_weight`` < 1 weighs, in both losses, the crops whose best box is one of the frame's own objects
(with any overlap) less than those of pasted objects and of background (section 10b: 0.3 did not
help). Validation: the same on ``val_split`` frames (no mirror), loss and recall at 10 / 50 when the
best ``rerank`` proposals are re-ranked.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..export.rescore import RescoreConfig, RescoreNet, save_rescorer
from ..runtime.boxes import box_anchors, box_iou, encode_deltas
from ..runtime.contract import DELTA_SCALE, NUM_EXTRAS, rescore_extras
from ..runtime.crops import crop_boxes
from ..runtime.engine import Engine, ProposalConfig
from ..runtime.errors import SonarRuntimeError
from ..runtime.rescore import refine_boxes
from ..runtime.rescore import rerank as rerank_head
from .copypaste import check_paste, paste, paste_bank
from .data import training_frames
from .errors import CheckpointError, DataError
from .eval.metrics import first_hit, recall_at_k
from .made import BASIC_SHAPES, SHAPES, shapes_arg
from .patches import flip_lr


@dataclass(frozen=True)
class RescoreTrainConfig:
    model: str = "fast"  # the proposal model (ONNX path or bundled name) whose proposals are learned
    data: str | None = None
    train_split: str = "train"
    val_split: str = "val"
    synthetic: int = 0  # >0: this many synthetic frames instead (val: a quarter as many)
    max_frames: int = 0
    per_frame: int = 150  # proposals per frame to learn from
    rerank: int = 50  # validation: proposals re-ranked when measuring recall
    nms: float = 0.5
    pre_nms: int = 6000
    flip: bool = True
    epochs: int = 6
    lr: float = 0.003
    batch_size: int = 256
    size: int = 24
    context: float = 1.5
    channels: tuple[int, ...] = (8, 16, 16)
    hidden: int = 16
    box_deltas: bool = True  # also learn to refine each proposal (4 deltas, smooth L1)
    size_cue: bool = True  # False: the box's log width and height (extras 0, 1) are not used
    reg_iou: float = 0.3  # proposals with at least this IoU learn deltas towards their box
    reg_weight: float = 1.0
    jitter: int = 0  # jittered copies of each box per training frame, for the deltas only
    paste: int = 0  # training frames: paste 0..N objects into each first (trainer/copypaste.py)
    paste_synthetic: float = 0.0  # share of pasted objects made (generic shapes), not cut from masks
    paste_shapes: tuple[str, ...] = BASIC_SHAPES  # the shapes made (trainer/made.py SHAPES)
    paste_edge: float = 0.0  # share of pasted objects placed across the fan's edge (trainer/copypaste.py)
    real_weight: float = 1.0  # loss weight of crops whose best box is a frame's own object, not a pasted one
    seed: int = 0
    threads: int = 1
    out: str = "runs/rescore"
    model_id: str = ""


def parse_args(argv=None) -> RescoreTrainConfig:
    d = RescoreTrainConfig()
    p = argparse.ArgumentParser(prog="sonar-train-rescore", description=__doc__.splitlines()[0])
    for name, v in asdict(d).items():
        flag = "--" + name.replace("_", "-")
        if name == "flip":
            p.add_argument("--no-flip", dest="flip", action="store_false")
        elif name == "box_deltas":
            p.add_argument("--no-box-deltas", dest="box_deltas", action="store_false")
        elif name == "size_cue":
            p.add_argument("--no-size-cue", dest="size_cue", action="store_false")
        elif name == "channels":
            p.add_argument(flag, type=lambda s: tuple(int(x) for x in s.split(",")), default=v)
        elif name == "paste_shapes":
            p.add_argument(flag, type=shapes_arg, default=v, metavar="LIST", help=f"of {','.join(SHAPES)}")
        else:
            p.add_argument(flag, type=type(v) if v is not None else str, default=v)
    return RescoreTrainConfig(**vars(p.parse_args(argv)))


JITTER_CENTRE = 0.1  # sd of a jittered box's centre shift, as a fraction of its side
JITTER_LOG_SIDE = 0.2  # sd of the log of a jittered box's side scale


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


def proposal_crops(engine, frames, cfg: RescoreTrainConfig, flip: bool, progress=None, rng=None, bank=None):
    """Crops (M, S, S) float16, extras (M, 3), target IoU (M,), delta targets (M, 4) towards each
    proposal's best box, frame index (M,), and per frame the proposals (P, 4) and boxes (G, 4); with
    ``rng`` and ``cfg.jitter``, jittered boxes follow each frame's proposals (target IoU -1: deltas
    only; their extras take the score of the proposal that overlaps them most). With ``rng`` and
    ``cfg.paste``, objects (of ``bank``, or made) are pasted into each frame before its mirror is made."""
    pcfg = ProposalConfig(top_k=cfg.per_frame, nms_iou=cfg.nms, pre_nms=cfg.pre_nms)
    crops, extras, ious, deltas, index, props, gts, weights = [], [], [], [], [], [], [], []
    for image, boxes in frames:
        real = boxes.shape[0]  # the frame's own boxes come first, pasted ones after them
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
            )
            image = np.clip(np.rint(img), 0, 255).astype(np.uint8)  # the engine reads float32 as 0..1
        for im, gt in [(image, boxes)] + ([flip_lr(image, boxes)] if flip else []):
            im = np.ascontiguousarray(im)
            p = engine.propose(im, pcfg)
            crops.append(crop_boxes(im.astype(np.float32), p.boxes, cfg.size, cfg.context).astype(np.float16))
            extras.append(rescore_extras(p.boxes, p.scores))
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
                crops.append(crop_boxes(im.astype(np.float32), j, cfg.size, cfg.context).astype(np.float16))
                extras.append(rescore_extras(j, p.scores[box_iou(j, p.boxes).argmax(1)]))
                iou = box_iou(j, gt)
                ious.append(np.full(len(j), -1.0, np.float32))
                deltas.append(encode_deltas(box_anchors(j), gt[iou.argmax(1)], DELTA_SCALE).T)
                weights.append(_weights(iou, real, cfg.real_weight))
                index.append(np.full(len(j), -1))
        if progress is not None:
            progress.update(1)
    k = cfg.size
    cat = lambda xs, shape: np.concatenate(xs) if xs else np.zeros(shape, np.float32)  # noqa: E731
    return (
        cat(crops, (0, k, k)),
        cat(extras, (0, NUM_EXTRAS)),
        cat(ious, (0,)).astype(np.float32),
        cat(deltas, (0, 4)).astype(np.float32),
        cat(index, (0,)).astype(np.int64),
        props,
        gts,
        cat(weights, (0,)).astype(np.float32),
    )


def _weights(iou: np.ndarray, real: int, real_weight: float) -> np.ndarray:
    """Per crop (rows of ``iou``, (M, G)): ``real_weight`` where its best box is one of the frame's own
    first ``real`` boxes and overlaps it at all, else 1 (pasted objects and background)."""
    own = (iou.argmax(1) < real) & (iou.max(1) > 0)
    return np.where(own, np.float32(real_weight), np.float32(1.0)).astype(np.float32)


def rerank_recall(
    scores, index, props, gts, rerank: int, ks=(10, 50), deltas=None, nms_iou=None
) -> list[float]:
    """Recall at ``ks`` when each frame's first ``rerank`` proposals are re-ranked as the engine does
    (runtime/rescore.rerank): by ``scores``, refined by ``deltas`` (M, 4) and suppressed again at
    ``nms_iou`` when given."""
    ranks = []
    for f, (b, g) in enumerate(zip(props, gts)):
        sel = index == f
        s = scores[sel].astype(np.float32)
        n = min(rerank, len(b))
        frame = (10**6, 10**6)  # refined boxes are not clipped here (the frames' sizes are not kept)
        nb = refine_boxes(b[:n], deltas[sel][:n], frame) if deltas is not None else None
        out, _ = rerank_head(
            b, np.zeros(len(b), np.float32), s[:n], None, nb, nms_iou if nb is not None else None
        )
        ranks.append(first_hit(g, out))
    return [float(x) for x in recall_at_k(np.concatenate(ranks) if ranks else np.zeros(0), ks)]


def train_rescorer(cfg: RescoreTrainConfig) -> dict:
    import torch
    from tqdm import tqdm

    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    engine = Engine(cfg.model, threads=cfg.threads)
    train_frames, val_frames, desc = training_frames(
        cfg.data, cfg.train_split, cfg.val_split, cfg.synthetic, cfg.seed, cfg.max_frames
    )
    if cfg.synthetic:  # synthetic frames: no cut-outs to bank, only the settings to check
        check_paste(cfg.paste, cfg.paste_synthetic, cfg.paste_shapes, cfg.paste_edge)
        bank: list = []
    else:
        bank = paste_bank(
            cfg.data,
            cfg.train_split,
            cfg.paste,
            cfg.paste_synthetic,
            shapes=cfg.paste_shapes,
            edge=cfg.paste_edge,
        )
    with tqdm(total=len(train_frames) + len(val_frames), desc="proposals", disable=None) as bar:
        tc, te, ty, td, _, _, _, tw = proposal_crops(engine, train_frames, cfg, cfg.flip, bar, rng, bank)
        vc, ve, vy, _, vi, vp, vg, _ = proposal_crops(engine, val_frames, cfg, False, bar)
    if len(ty) == 0:
        raise DataError("the proposal model gave no proposals on the training frames")
    sample = tc[:: max(1, len(tc) // 2000)].astype(np.float32)
    norm = {"mean": float(sample.mean()), "std": float(sample.std() + 1e-6)}
    net = RescoreNet(RescoreConfig(cfg.size, cfg.context, tuple(cfg.channels), cfg.hidden, cfg.box_deltas))
    if not cfg.size_cue:  # their weights stay 0: the exported net ignores the runtime's values
        n_feat = net.fc.in_features - NUM_EXTRAS
        with torch.no_grad():
            net.fc.weight[:, n_feat : n_feat + 2] = 0
        size_columns = torch.tensor([n_feat, n_feat + 1])
        net.fc.weight.register_hook(lambda g: g.index_fill(1, size_columns, 0.0))
    tmask = (ty >= cfg.reg_iou) | (ty < 0)  # proposals near a box, and the jittered boxes
    smask = ty >= 0  # the score is learnt on proposals only
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    steps = cfg.epochs * max(1, -(-len(ty) // cfg.batch_size))
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, cfg.lr, total_steps=steps, pct_start=0.1)

    def tensors(c, e, j):
        x = (torch.from_numpy(c[j].astype(np.float32))[:, None] - norm["mean"]) / norm["std"]  # (B, 1, S, S)
        return x, torch.from_numpy(e[j])

    def predict(c, e) -> tuple[np.ndarray, np.ndarray | None]:
        net.eval()
        ps, ds = [], []
        with torch.no_grad():
            for i in range(0, len(c), 4096):
                logit, d = net(*tensors(c, e, np.arange(i, min(i + 4096, len(c)))))
                ps.append(torch.sigmoid(logit).numpy())
                ds.append(d.numpy() if d is not None else np.zeros((len(logit), 4), np.float32))
        if not ps:
            return np.zeros(0, np.float32), None
        return np.concatenate(ps), (np.concatenate(ds) if cfg.box_deltas else None)

    def bce(p, y) -> float:
        p = np.clip(p, 1e-6, 1 - 1e-6)
        return float(-(y * np.log(p) + (1 - y) * np.log(1 - p)).mean()) if len(y) else float("nan")

    before = rerank_recall(ve[:, 2], vi, vp, vg, cfg.rerank)  # the first stage's own order
    print(
        f"rescorer: {sum(p.numel() for p in net.parameters())} parameters, {int(smask.sum())} train "
        f"proposals + {int((~smask).sum())} jittered boxes / {len(vy)} val proposals; first stage val recall @10/@50 {before[0]:.3f}/{before[1]:.3f}",
        file=sys.stderr,
    )
    history, best = [], float("inf")
    model_id = cfg.model_id or f"rescore-{engine.model_id}-s{cfg.seed}"
    for epoch in range(cfg.epochs):
        t0, net = time.perf_counter(), net.train()
        perm, run = rng.permutation(len(ty)), 0.0
        for i in tqdm(
            range(0, len(perm), cfg.batch_size), desc=f"epoch {epoch + 1}", leave=False, disable=None
        ):
            j = np.sort(perm[i : i + cfg.batch_size])
            logit, d = net(*tensors(tc, te, j))
            sm, w = torch.from_numpy(smask[j]), torch.from_numpy(tw[j])
            loss = (
                torch.nn.functional.binary_cross_entropy_with_logits(
                    logit[sm], torch.from_numpy(ty[j])[sm], weight=w[sm]
                )
                if bool(sm.any())
                else logit.sum() * 0.0
            )
            m = torch.from_numpy(tmask[j])
            if d is not None and bool(m.any()):
                reg = torch.nn.functional.smooth_l1_loss(
                    d[m], torch.from_numpy(td[j])[m], beta=1 / 9, reduction="none"
                )
                loss = loss + cfg.reg_weight * (reg.mean(1) * w[m]).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            run += float(loss.detach()) * len(j)
        pv, dv = predict(vc, ve)
        val, rec = bce(pv, vy), rerank_recall(pv, vi, vp, vg, cfg.rerank, deltas=dv, nms_iou=cfg.nms)
        h = {
            "epoch": epoch + 1,
            "train_loss": run / len(ty),
            "val_loss": val,
            "val_recall_10": rec[0],
            "val_recall_50": rec[1],
            "seconds": time.perf_counter() - t0,
        }
        history.append(h)
        print(
            f"epoch {epoch + 1}: train {h['train_loss']:.4f} val {val:.4f} recall@10 {rec[0]:.3f} "
            f"@50 {rec[1]:.3f} ({h['seconds']:.0f} s)",
            file=sys.stderr,
        )
        metrics = {"val_loss": min(best, val), "history": history, "first_stage_recall": before}
        training = {**desc, "proposal_model": engine.model_id, "config": asdict(cfg)}
        if val < best:
            best = val
            save_rescorer(out / "best.pt", net, norm, training, metrics, model_id)
        save_rescorer(out / "last.pt", net, norm, training, metrics, model_id)
    (out / "history.json").write_text(json.dumps(history, indent=1) + "\n")
    return {
        "best_val_loss": best,
        "first_stage_recall": before,
        "epochs": len(history),
        "checkpoint": str(out / "best.pt"),
    }


def main(argv=None) -> int:
    cfg = parse_args(argv)
    try:
        result = train_rescorer(cfg)
    except (DataError, CheckpointError, SonarRuntimeError, OSError) as exc:
        print(f"sonar-train-rescore: error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
