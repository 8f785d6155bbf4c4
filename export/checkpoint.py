"""Checkpoints: weights plus everything needed to rebuild and run the model without the trainer."""

from __future__ import annotations

import pickle
import zipfile
from pathlib import Path

import torch

from ..runtime.errors import ConfigError
from ..runtime.windows import WindowConfig
from .errors import CheckpointError
from .model import ModelConfig, build_model

FORMAT = "sonar-proposals-checkpoint"
VERSION = 1


def check_geometry(model_cfg: ModelConfig, window_cfg: WindowConfig, what: str) -> None:
    """ConfigError naming both unless the model's input size and downsampling are the windows'
    receptive size and stride."""
    window_cfg.check_model(model_cfg.input_size, model_cfg.stride, what)


def save_checkpoint(
    path: str | Path,
    model,
    model_cfg: ModelConfig,
    window_cfg: WindowConfig,
    normalization: dict,
    training: dict,
    metrics: dict,
    model_id: str,
    extra: dict | None = None,
) -> None:
    """Write atomically (temp file + rename) so a full disk or a kill never leaves half a file."""
    path = Path(path)
    check_geometry(model_cfg, window_cfg, str(path))
    blob = {
        "format": FORMAT,
        "version": VERSION,
        "model_id": model_id,
        "model_config": model_cfg.to_dict(),
        "window_config": window_cfg.to_json(),
        "normalization": dict(normalization),
        "training": dict(training),
        "metrics": dict(metrics),
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
    }
    if extra:
        blob.update(extra)
    tmp = path.with_name(path.name + ".tmp")
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(blob, tmp)
    tmp.replace(path)


def torch_load(path: Path, missing: str = "no such checkpoint file"):
    """``torch.load`` (weights only) with every failure as a one-line CheckpointError."""
    if not path.is_file():
        raise CheckpointError(f"{path}: {missing}")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, EOFError, OSError, pickle.UnpicklingError, zipfile.BadZipFile, ValueError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise CheckpointError(f"{path}: not a readable checkpoint ({msg[:200]})") from None


def read_checkpoint(path: str | Path) -> dict:
    """Load and validate a checkpoint's contents; CheckpointError with a one-line reason otherwise."""
    path = Path(path)
    blob = torch_load(path)
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a sonar-proposals checkpoint")
    if blob.get("version") != VERSION:
        raise CheckpointError(
            f"{path}: checkpoint version {blob.get('version')} (this build reads {VERSION})"
        )
    for key in ("model_config", "window_config", "normalization", "state_dict", "model_id"):
        if key not in blob:
            raise CheckpointError(f"{path}: checkpoint lacks {key!r}")
    return blob


def load_checkpoint(path: str | Path):
    """Return ``(model, model_cfg, window_cfg, blob)`` with the weights loaded, in eval mode."""
    blob = read_checkpoint(path)
    try:
        model_cfg = ModelConfig.from_dict(blob["model_config"])
        window_cfg = WindowConfig.from_json(blob["window_config"])
        model = build_model(model_cfg)
        model.load_state_dict(blob["state_dict"])
    except (TypeError, ValueError, RuntimeError, KeyError, ConfigError) as exc:
        raise CheckpointError(f"{path}: inconsistent checkpoint ({str(exc).splitlines()[0][:200]})") from None
    try:
        check_geometry(model_cfg, window_cfg, str(path))
    except ConfigError as exc:
        raise CheckpointError(str(exc)) from None
    if model_cfg.num_outputs != window_cfg.num_shapes:
        raise CheckpointError(
            f"{path}: model has {model_cfg.num_outputs} outputs but {window_cfg.num_shapes} window shapes"
        )
    model.eval()
    return model, model_cfg, window_cfg, blob
