"""``sonar-train``: learn objectness from labelled frames (the paper's patch method, MSE, Adam).

Each epoch re-samples cells from every training frame (positives by the paper's rules, fresh random
negatives), crops them from the padded pyramid and fits the network to their target objectness.
Early stopping on the validation loss; ``last.pt`` allows resuming, ``best.pt`` is the result. The
configuration and command line: trainer/train_config.py.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

from ..export.checkpoint import check_geometry, read_checkpoint, save_checkpoint
from ..export.networks import (
    ModelConfig,
    build_model,
    count_parameters,
    default_config,
    feature_cell_logits,
)
from ..runtime.errors import ConfigError, SonarRuntimeError
from ..runtime.windows import padded_levels
from .copypaste import check_paste, paste
from .data import training_frames
from .errors import CheckpointError, DataError
from .hard import hard_cells, target_maps
from .patches import augment, build_patches
from .targets import frame_ious, sample_cells
from .train_config import TrainConfig, parse_args
from .warmstart import init_state
from .window_presets import resolve_windows

__all__ = ["TrainConfig", "main", "parse_args", "train"]


def train(cfg: TrainConfig) -> dict:
    import torch
    from tqdm import tqdm

    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    wcfg = resolve_windows(cfg.windows)
    mcfg = default_config(cfg.arch, wcfg.num_shapes)
    if cfg.channels:
        mcfg = dataclasses.replace(mcfg, channels=tuple(cfg.channels))
    if cfg.arch == "fast":
        mcfg = dataclasses.replace(
            mcfg, fc_hidden=cfg.hidden or mcfg.fc_hidden, head=cfg.head, rank=cfg.rank, stem=cfg.stem
        )
    if cfg.hard_cells and (cfg.input != "frames" or cfg.arch != "fast"):
        raise ConfigError("--hard-cells goes with --input frames --arch fast")
    mcfg = ModelConfig.from_dict(mcfg.to_dict())
    check_geometry(mcfg, wcfg, f"--arch {cfg.arch} with --windows {cfg.windows}")
    train_frames, val_frames, desc = training_frames(
        cfg.data, cfg.train_split, cfg.val_split, cfg.synthetic, cfg.seed, cfg.max_frames, cfg.exclude_classes
    )
    if cfg.paste and (cfg.input != "frames" or cfg.synthetic):
        raise ConfigError("--paste goes with --input frames on the watertank data")
    check_paste(cfg.paste, cfg.paste_made)
    if cfg.paste:
        print(f"copy-paste: 0-{cfg.paste} made objects pasted per training frame", file=sys.stderr)
    pix = np.concatenate([im[::4, ::4].ravel() for im, _ in train_frames]).astype(np.float64)
    norm = {"mean": float(pix.mean()), "std": float(pix.std() + 1e-6)}
    vrng = np.random.default_rng(12345)
    if cfg.input == "crops":
        val = build_patches(val_frames, wcfg, vrng, cfg.num_negatives, cfg.max_positives)
        n_val = len(val)
    else:
        val = [
            (im, sample_cells(b, im.shape[0], im.shape[1], wcfg, vrng, cfg.num_negatives, cfg.max_positives))
            for im, b in val_frames
        ]
        n_val = sum(len(c.level) for _, c in val)
    model = build_model(mcfg)
    if cfg.init and not (cfg.resume and (out / "last.pt").is_file()):
        model.load_state_dict(init_state(cfg.init, mcfg))  # warm start, fresh optimiser
        print(f"initialised from {cfg.init}", file=sys.stderr)
    opt = torch.optim.Adam(list(model.parameters()), lr=cfg.lr)
    model_id = cfg.model_id or f"{mcfg.arch}-{wcfg.num_shapes}w-s{cfg.seed}"
    start, best, best_epoch, bad, history = 0, float("inf"), -1, 0, []
    last = out / "last.pt"
    if cfg.resume and last.is_file():
        blob = read_checkpoint(last)
        model.load_state_dict(blob["state_dict"])
        opt.load_state_dict(blob["optimizer"])
        st = blob["train_state"]
        start, best, best_epoch, bad, history = (
            st["epoch"],
            st["best"],
            st["best_epoch"],
            st["bad"],
            st["history"],
        )
        rng.bit_generator.state = st["rng"]
        torch.set_rng_state(blob["torch_rng"])
        print(f"resumed from {last} at epoch {start}", file=sys.stderr)

    def batches(ps, shuffle):
        idx = rng.permutation(len(ps)) if shuffle else np.arange(len(ps))
        for i in range(0, len(idx), cfg.batch_size):
            j = np.sort(idx[i : i + cfg.batch_size])
            x = torch.from_numpy(ps.patches[j].astype(np.float32)).unsqueeze(1)  # (B, 1, S, S)
            yield (x - norm["mean"]) / norm["std"], torch.from_numpy(ps.targets[j])

    def frame_sse(image, cells, targets=None):
        """Sum of squared errors and count of one frame's cells (plus, given the frame's target maps,
        its ``hard_cells`` worst cells), the backbone run once per level."""
        levels = padded_levels(image, wcfg)
        lv_, row_, col_, tg_ = cells.level, cells.row, cells.col, cells.target
        # Hard cells: every level that has cells (a small frame's coarsest level may have none).
        use = [lv for lv in range(len(levels)) if targets[lv].size] if targets is not None else np.unique(lv_)
        feats = {}
        for lv in use:
            x = torch.from_numpy((levels[lv] - norm["mean"]) / norm["std"])[None, None]  # (1, 1, Hp, Wp)
            feats[int(lv)] = model.features(x)  # (1, C, Hp/4, Wp/4)
        if targets is not None:
            taken = set(zip(lv_.tolist(), row_.tolist(), col_.tolist()))
            hl, hr, hc, ht = hard_cells(model, feats, targets, taken, cfg.hard_cells)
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

    def evaluate(val) -> float:
        model.eval()
        tot, n = 0.0, 0
        with torch.no_grad():
            if cfg.input == "crops":
                for x, y in batches(val, False):
                    tot += float(((model(x) - y) ** 2).sum())
                    n += y.numel()
            else:
                for im, cells in val:
                    tot += float(frame_sse(im, cells)[0])
                    n += cells.target.size
        return tot / max(n, 1)

    def epoch_frames(bar) -> tuple[float, int]:
        model.train()
        run, seen = 0.0, 0
        opt.zero_grad(set_to_none=True)
        for k, i in enumerate(rng.permutation(len(train_frames))):
            img, boxes = augment(*train_frames[i], rng, cfg.flip, cfg.gain)
            if cfg.paste:
                img, boxes = paste(img, boxes, cfg.paste, rng)
            ious = frame_ious(boxes, img.shape[0], img.shape[1], wcfg)
            cells = sample_cells(
                boxes,
                img.shape[0],
                img.shape[1],
                wcfg,
                rng,
                cfg.num_negatives,
                cfg.max_positives,
                per_level=ious,
            )
            if len(cells.level) == 0:
                continue
            sse, count = frame_sse(img, cells, target_maps(ious) if cfg.hard_cells else None)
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

    params = count_parameters(model)
    print(
        f"{mcfg.arch}: {params} parameters, {wcfg.num_shapes} window shapes, "
        f"{len(train_frames)} train / {len(val_frames)} val frames, {n_val} val cells",
        file=sys.stderr,
    )
    initial = evaluate(val) if start == 0 else float("nan")
    if start == 0:
        print(f"epoch 0: val {initial:.5f} (untrained)", file=sys.stderr)
    for epoch in range(start, cfg.epochs):
        t0 = time.perf_counter()
        if cfg.input == "frames":
            with tqdm(total=len(train_frames), desc=f"epoch {epoch + 1}", leave=False, disable=None) as bar:
                run, seen = epoch_frames(bar)
            n_cells = seen // wcfg.num_shapes
        else:
            with tqdm(
                total=len(train_frames), desc=f"epoch {epoch + 1} sample", leave=False, disable=None
            ) as bar:
                ps = build_patches(
                    train_frames, wcfg, rng, cfg.num_negatives, cfg.max_positives, cfg.flip, cfg.gain, bar
                )
            model.train()
            run, seen, n_cells = 0.0, 0, len(ps)
            bar = tqdm(
                batches(ps, True),
                total=-(-len(ps) // cfg.batch_size),
                desc=f"epoch {epoch + 1}",
                leave=False,
                disable=None,
            )
            for x, y in bar:
                loss = torch.mean((model(x) - y) ** 2)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                run += float(loss.detach()) * y.numel()
                seen += y.numel()
                bar.set_postfix(loss=f"{run / seen:.4f}")
        val_loss = evaluate(val)
        secs = time.perf_counter() - t0
        history.append(
            {
                "epoch": epoch + 1,
                "train_loss": run / max(seen, 1),
                "val_loss": val_loss,
                "cells": n_cells,
                "seconds": secs,
            }
        )
        print(
            f"epoch {epoch + 1}: train {run / max(seen, 1):.5f} val {val_loss:.5f} "
            f"({n_cells} cells, {secs:.0f} s)",
            file=sys.stderr,
        )
        metrics = {
            "val_loss": min(best, val_loss),
            "best_epoch": best_epoch,
            "history": history,
            "parameters": params,
        }
        common = dict(
            model_cfg=mcfg,
            window_cfg=wcfg,
            normalization=norm,
            training={**desc, "config": dataclasses.asdict(cfg)},
            model_id=model_id,
        )
        if val_loss < best:
            best, best_epoch, bad = val_loss, epoch + 1, 0
            metrics["best_epoch"] = best_epoch
            save_checkpoint(out / "best.pt", model, metrics=metrics, **common)
        else:
            bad += 1
        if cfg.keep_epochs:
            save_checkpoint(out / f"epoch{epoch + 1}.pt", model, metrics=metrics, **common)
        state = {
            "epoch": epoch + 1,
            "best": best,
            "best_epoch": best_epoch,
            "bad": bad,
            "history": history,
            "rng": rng.bit_generator.state,
        }
        save_checkpoint(
            last,
            model,
            metrics=metrics,
            **common,
            extra={
                "optimizer": opt.state_dict(),
                "train_state": state,
                "torch_rng": torch.get_rng_state(),
            },
        )
        _write_history(out / "history.csv", history)
        if bad >= cfg.patience:
            print(f"early stop: no val improvement for {cfg.patience} epochs", file=sys.stderr)
            break
    return {
        "initial_val_loss": initial,
        "best_val_loss": best,
        "best_epoch": best_epoch,
        "epochs": len(history),
        "history": history,
        "checkpoint": str(out / "best.pt"),
    }


def _write_history(path: Path, history: list[dict]) -> None:
    cols = ["epoch", "train_loss", "val_loss", "cells", "seconds"]
    lines = [",".join(cols)] + [
        ",".join(f"{h[c]:.6g}" if isinstance(h[c], float) else str(h[c]) for c in cols) for h in history
    ]
    path.write_text("\n".join(lines) + "\n")


def main(argv=None) -> int:
    cfg = parse_args(argv)
    try:
        result = train(cfg)
    except (DataError, CheckpointError, SonarRuntimeError, OSError) as exc:
        print(f"sonar-train: error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({k: v for k, v in result.items() if k != "history"}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
