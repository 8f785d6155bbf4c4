"""``sonar-train-rescore``: train the rescoring stage on a proposal model's own proposals.

For every training frame (and its left-right mirror) the proposal model (an exported ONNX file) gives
its best ``per_frame`` proposals after NMS; each is cropped and labelled with its best IoU against the
frame's boxes (trainer/rescore_crops.py). The rescorer (export/rescore_network.py) learns that IoU with
binary cross-entropy on soft targets, and (``box_deltas``) the deltas towards that box for proposals
with IoU >= ``reg_iou``. ``jitter`` adds, per training frame (and mirror), that many jittered copies of
every box (centre moved by N(0, 0.1) of its side, each side scaled by exp(N(0, 0.2))) that teach the
deltas only: the proposals alone give few examples close to the object, which is where the last few
pixels of a tight box are learnt. ``paste`` puts 0..N made objects into every training frame first
(trainer/copypaste.py), as ``sonar-train --paste`` does for the first stage; ``sonars`` shows that
share of them as another sonar or setting (trainer/sonars.py). The crops come from the frame the
engine's second stage sees: normalised where the proposal model names an intensity normalisation
(``sonar-train --intensity``), which the checkpoint records (``proposal_intensity``) and export-onnx
checks. ``size_cue`` False
(``--no-size-cue``): the box's log width and height (runtime/contract.py ``rescore_extras``) are not
used, their weights held at 0 so the exported rescorer ignores them; it judges a proposal by its crop
and first-stage score alone, not by the sizes of the classes it saw. ``layout`` fixes the proposal
model's kernels (runtime/loader.py): with ``auto`` a timed trial picks them, the two give slightly
different proposals, and the checkpoint records which ran. Validation: the same on ``val_split``
frames (no mirror), loss and recall at 10 / 50 when the best ``rerank`` proposals are re-ranked. The
command line: trainer/rescore_config.py.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from ..export.rescore_network import RescoreConfig, RescoreNet, save_rescorer
from ..runtime.contract import NUM_EXTRAS
from ..runtime.engine import Engine
from ..runtime.errors import SonarRuntimeError
from ..runtime.rescore import refine_boxes
from ..runtime.rescore import rerank as rerank_head
from .data import training_frames
from .errors import CheckpointError, DataError
from .eval.metrics import first_hit, recall_at_k
from .rescore_config import RescoreTrainConfig, parse_args
from .rescore_crops import proposal_crops
from .sonars import Reference

__all__ = ["RescoreTrainConfig", "main", "parse_args", "rerank_recall", "train_rescorer"]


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
    engine = Engine(cfg.model, threads=cfg.threads, layout=cfg.layout)
    train_frames, val_frames, desc = training_frames(
        cfg.data, cfg.train_split, cfg.val_split, cfg.synthetic, cfg.seed, cfg.max_frames
    )
    with tqdm(total=len(train_frames) + len(val_frames), desc="proposals", disable=None) as bar:
        norm = engine.info.intensity
        ref = Reference(train_frames, norm, seed=cfg.seed) if norm is not None and norm.version > 1 else None
        t = proposal_crops(engine, train_frames, cfg, cfg.flip, bar, rng, ref)
        v = proposal_crops(
            engine, val_frames, cfg, False, bar, None, ref, np.random.default_rng(cfg.seed + 1)
        )
    tc, te, ty, td = t.crops, t.extras, t.iou, t.deltas
    vc, ve, vy, vi, vp, vg = v.crops, v.extras, v.iou, v.index, v.proposals, v.boxes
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
    opt = torch.optim.Adam(list(net.parameters()), lr=cfg.lr)
    steps = cfg.epochs * max(1, -(-len(ty) // cfg.batch_size))
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, cfg.lr, total_steps=steps, pct_start=0.1)

    def tensors(c, e, j):
        x = torch.from_numpy(c[j].astype(np.float32))[:, None]  # (B, 1, S, S)
        return (x - norm["mean"]) / norm["std"], torch.from_numpy(e[j])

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
        f"proposals + {int((~smask).sum())} jittered boxes / {len(vy)} val proposals; first stage val "
        f"recall @10/@50 {before[0]:.3f}/{before[1]:.3f} ({engine.info.layout} kernels)",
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
            sm = torch.from_numpy(smask[j])
            loss = (
                torch.nn.functional.binary_cross_entropy_with_logits(logit[sm], torch.from_numpy(ty[j])[sm])
                if bool(sm.any())
                else logit.sum() * 0.0
            )
            m = torch.from_numpy(tmask[j])
            if d is not None and bool(m.any()):
                reg = torch.nn.functional.smooth_l1_loss(
                    d[m], torch.from_numpy(td[j])[m], beta=1 / 9, reduction="none"
                )
                loss = loss + cfg.reg_weight * reg.mean(1).mean()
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
        training = {
            **desc,
            "proposal_model": engine.model_id,
            "proposal_layout": engine.info.layout,
            "proposal_intensity": engine.info.intensity is not None,
        }
        training["config"] = asdict(cfg)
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
