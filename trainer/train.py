"""``sonar-train``: learn objectness from labelled frames (the paper's patch method, MSE, Adam).

Each epoch re-samples cells from every training frame (positives by the paper's rules, fresh random
negatives), crops them from the padded pyramid and fits the network to their target objectness.
Early stopping on the validation loss; ``last.pt`` allows resuming, ``best.pt`` is the result. The
configuration and command line: trainer/train_config.py; the steps of an epoch: trainer/train_steps.py.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..export.checkpoint import check_geometry, read_checkpoint, save_checkpoint
from ..export.networks import (
    ModelConfig,
    build_model,
    count_parameters,
    default_config,
)
from ..runtime.errors import ConfigError, SonarRuntimeError
from ..runtime.windows import WindowConfig
from .copypaste import check_paste, current_settings
from .data import training_frames
from .errors import CheckpointError, DataError
from .patches import build_patches
from .sonars import Reference, check_changes, check_sonars, intensity_of, normalise
from .targets import sample_cells
from .train_config import TrainConfig, parse_args
from .train_steps import Fit, epoch_crops, epoch_frames, evaluate
from .warmstart import init_state
from .window_presets import resolve_windows

__all__ = ["TrainConfig", "main", "parse_args", "train"]


@dataclass
class Progress:
    """Where a run stands after its last finished epoch (``last.pt``'s ``train_state``)."""

    epoch: int = 0
    best: float = float("inf")
    best_epoch: int = -1
    bad: int = 0  # epochs since the best one
    history: list[dict] = field(default_factory=list)


def model_config(cfg: TrainConfig) -> tuple[ModelConfig, WindowConfig]:
    """The network's and the window set's configuration (``--arch``, ``--channels``, ``--windows``, ...),
    checked against each other; ConfigError naming the flags that do not go together."""
    wcfg = resolve_windows(cfg.windows)
    mcfg = default_config(cfg.arch, wcfg.num_shapes)
    if cfg.channels:
        mcfg = dataclasses.replace(mcfg, channels=tuple(cfg.channels))
    if cfg.arch == "fast":
        mcfg = dataclasses.replace(
            mcfg, fc_hidden=cfg.hidden or mcfg.fc_hidden, head=cfg.head, rank=cfg.rank, stem=cfg.stem
        )
    if cfg.smooth:
        mcfg = dataclasses.replace(mcfg, smooth=cfg.smooth)
    if cfg.hard_cells and (cfg.input != "frames" or cfg.arch != "fast"):
        raise ConfigError("--hard-cells goes with --input frames --arch fast")
    mcfg = ModelConfig.from_dict(mcfg.to_dict())
    check_geometry(mcfg, wcfg, f"--arch {cfg.arch} with --windows {cfg.windows}")
    return mcfg, wcfg


def normalization(frames) -> dict:
    """The pixels' mean and standard deviation over every 4th row and column of the training frames."""
    pix = np.concatenate([im[::4, ::4].ravel() for im, _ in frames]).astype(np.float64)
    return {"mean": float(pix.mean()), "std": float(pix.std() + 1e-6)}


def validation_set(cfg: TrainConfig, wcfg: WindowConfig, frames):
    """The validation cells, drawn once by a fixed generator: a PatchSet (crops input) or per frame its
    (image, cells); and their count."""
    vrng = np.random.default_rng(12345)
    if cfg.input == "crops":
        val = build_patches(frames, wcfg, vrng, cfg.num_negatives, cfg.max_positives)
        return val, len(val)
    val = [
        (im, sample_cells(b, im.shape[0], im.shape[1], wcfg, vrng, cfg.num_negatives, cfg.max_positives))
        for im, b in frames
    ]
    return val, sum(len(c.level) for _, c in val)


def resume(fit: Fit, last: Path) -> Progress:
    """Load ``last.pt``'s weights, optimiser, progress and both generators' states into ``fit``
    (ConfigError if its run pasted cut-out objects: trainer/copypaste.py current_settings)."""
    import torch

    blob = read_checkpoint(last)
    current_settings(blob.get("training", {}).get("config") or {}, last)
    fit.model.load_state_dict(blob["state_dict"])
    fit.opt.load_state_dict(blob["optimizer"])
    st = blob["train_state"]
    fit.rng.bit_generator.state = st["rng"]
    torch.set_rng_state(blob["torch_rng"])
    print(f"resumed from {last} at epoch {st['epoch']}", file=sys.stderr)
    return Progress(st["epoch"], st["best"], st["best_epoch"], st["bad"], st["history"])


def save_epoch(fit: Fit, out: Path, progress: Progress, val_loss: float, common: dict, params: int) -> None:
    """After an epoch: ``best.pt`` if it is the best so far, ``epoch<N>.pt`` with ``keep_epochs``, and
    ``last.pt`` (with the optimiser and the generators, to resume) and history.csv always."""
    import torch

    metrics = {
        "val_loss": min(progress.best, val_loss),
        "best_epoch": progress.best_epoch,
        "history": progress.history,
        "parameters": params,
    }
    if val_loss < progress.best:
        progress.best, progress.best_epoch, progress.bad = val_loss, progress.epoch, 0
        metrics["best_epoch"] = progress.best_epoch
        save_checkpoint(out / "best.pt", fit.model, metrics=metrics, **common)
    else:
        progress.bad += 1
    if fit.cfg.keep_epochs:
        save_checkpoint(out / f"epoch{progress.epoch}.pt", fit.model, metrics=metrics, **common)
    state = {
        "epoch": progress.epoch,
        "best": progress.best,
        "best_epoch": progress.best_epoch,
        "bad": progress.bad,
        "history": progress.history,
        "rng": fit.rng.bit_generator.state,
    }
    extra = {"optimizer": fit.opt.state_dict(), "train_state": state, "torch_rng": torch.get_rng_state()}
    save_checkpoint(out / "last.pt", fit.model, metrics=metrics, **common, extra=extra)
    _write_history(out / "history.csv", progress.history)


def train(cfg: TrainConfig) -> dict:
    """One training run (module docstring): its steps in order, every draw from ``cfg.seed``."""
    import torch
    from tqdm import tqdm

    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    mcfg, wcfg = model_config(cfg)
    train_frames, val_frames, desc = training_frames(
        cfg.data, cfg.train_split, cfg.val_split, cfg.synthetic, cfg.seed, cfg.max_frames, cfg.exclude_classes
    )
    if cfg.paste and (cfg.input != "frames" or cfg.synthetic):
        raise ConfigError("--paste goes with --input frames on the watertank data")
    check_paste(cfg.paste)
    check_sonars(cfg.sonars)
    check_changes(cfg.sonar_changes)
    if (cfg.sonars or cfg.intensity) and cfg.input != "frames":
        raise ConfigError("--sonars and --intensity go with --input frames")
    if cfg.paste:
        print(f"copy-paste: 0-{cfg.paste} made objects pasted per training frame", file=sys.stderr)
    norm = normalization(train_frames)
    try:
        intensity = intensity_of(cfg.intensity_frames, cfg.intensity_tail)
    except ConfigError as exc:
        flags = f"--intensity-frames {cfg.intensity_frames} --intensity-tail {cfg.intensity_tail}"
        raise ConfigError(f"{flags}: {exc}") from None
    reference = Reference(train_frames, intensity, seed=cfg.seed) if cfg.intensity else None
    if reference is not None:  # the validation frames as the runtime will feed them (trainer/sonars.py)
        vrng = np.random.default_rng(cfg.seed + 1)
        val_frames = [(normalise(im, reference.stream((), vrng), intensity), b) for im, b in val_frames]
    val, n_val = validation_set(cfg, wcfg, val_frames)
    model = build_model(mcfg)
    last = out / "last.pt"
    resuming = cfg.resume and last.is_file()
    if cfg.init and not resuming:
        model.load_state_dict(init_state(cfg.init, mcfg))  # warm start, fresh optimiser
        print(f"initialised from {cfg.init}", file=sys.stderr)
    fit = Fit(cfg, wcfg, model, torch.optim.Adam(list(model.parameters()), lr=cfg.lr), norm, rng, reference)
    progress = resume(fit, last) if resuming else Progress()
    params = count_parameters(model)
    print(
        f"{mcfg.arch}: {params} parameters, {wcfg.num_shapes} window shapes, "
        f"{len(train_frames)} train / {len(val_frames)} val frames, {n_val} val cells",
        file=sys.stderr,
    )
    start = progress.epoch
    initial = evaluate(fit, val) if start == 0 else float("nan")
    if start == 0:
        print(f"epoch 0: val {initial:.5f} (untrained)", file=sys.stderr)
    common = dict(
        model_cfg=mcfg,
        window_cfg=wcfg,
        normalization=norm,
        training={
            **desc,
            "config": dataclasses.asdict(cfg),
            **({"intensity": reference.norm.to_json()} if reference is not None else {}),
        },
        model_id=cfg.model_id or f"{mcfg.arch}-{wcfg.num_shapes}w-s{cfg.seed}",
    )
    for epoch in range(start, cfg.epochs):
        t0 = time.perf_counter()
        if cfg.input == "frames":
            with tqdm(total=len(train_frames), desc=f"epoch {epoch + 1}", leave=False, disable=None) as bar:
                run, seen = epoch_frames(fit, train_frames, bar)
            n_cells = seen // wcfg.num_shapes
        else:
            run, seen, n_cells = epoch_crops(fit, train_frames, epoch)
        val_loss = evaluate(fit, val)
        secs = time.perf_counter() - t0
        train_loss = run / max(seen, 1)
        progress.epoch = epoch + 1
        progress.history.append(
            {
                "epoch": epoch + 1,
                "train_loss": train_loss,
                "val_loss": val_loss,
                "cells": n_cells,
                "seconds": secs,
            }
        )
        print(
            f"epoch {epoch + 1}: train {train_loss:.5f} val {val_loss:.5f} ({n_cells} cells, {secs:.0f} s)",
            file=sys.stderr,
        )
        save_epoch(fit, out, progress, val_loss, common, params)
        if progress.bad >= cfg.patience:
            print(f"early stop: no val improvement for {cfg.patience} epochs", file=sys.stderr)
            break
    return {
        "initial_val_loss": initial,
        "best_val_loss": progress.best,
        "best_epoch": progress.best_epoch,
        "epochs": len(progress.history),
        "history": progress.history,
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
