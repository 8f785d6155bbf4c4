"""Checkpoints: weights plus everything needed to rebuild and run the model without the trainer."""

from __future__ import annotations

import json
import math
import pickle
import struct
import warnings
import zipfile
from pathlib import Path

import torch

from ..runtime.errors import ConfigError
from ..runtime.windows import WindowConfig
from .errors import CheckpointError
from .networks import ModelConfig, build_model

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


_BARE = (KeyError, IndexError, TypeError, struct.error)
"""Raised by torch's weights-only unpickler on corrupt pickle data, with a message that needs the type."""
_REFUSED = (RuntimeError, EOFError, OSError, pickle.UnpicklingError, zipfile.BadZipFile, ValueError, *_BARE)
"""What ``torch.load(weights_only=True)`` raises for files it refuses (checked on fuzzed files)."""


def torch_load(path: Path, missing: str = "no such checkpoint file"):
    """``torch.load`` (weights only) with every failure as a one-line CheckpointError.

    A file the weights-only unpickler refuses (a bare pickle, or one naming classes or functions) is
    "not a readable checkpoint": its content never runs, and torch's advice to load it with
    ``weights_only=False`` is never repeated. torch's warnings about the file are not shown.
    """
    if not path.is_file():
        raise CheckpointError(f"{path}: {missing}")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return torch.load(path, map_location="cpu", weights_only=True)
    except _REFUSED as exc:
        text = str(exc)
        if text.startswith("Weights only load failed") or "weights_only" in text:
            raise CheckpointError(
                f"{path}: not a readable checkpoint (unsafe or unknown pickle content refused)"
            ) from None
        msg = text.splitlines()[0] if text else ""
        if not msg or isinstance(exc, _BARE):
            msg = f"{type(exc).__name__}: {msg}".rstrip(": ")
        raise CheckpointError(f"{path}: not a readable checkpoint ({msg[:200]})") from None


def _number(value) -> float | None:
    """``value`` as a finite float, or None (bools, tensors, strings, NaN and infinities are not numbers)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    try:
        value = float(value)
    except OverflowError:  # an int beyond float range
        return None
    return value if math.isfinite(value) else None


def _show(value) -> str:
    """A short repr (ints a weights-only load gives have at most 255 bytes, so repr never fails)."""
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _field_error(blob: dict) -> str | None:
    """What is wrong with a checkpoint's fields (format and version already checked), or None."""
    for key in ("model_config", "window_config", "normalization", "state_dict", "model_id"):
        if key not in blob:
            return f"checkpoint lacks {key!r}"
    if not isinstance(blob["model_id"], str) or not blob["model_id"]:
        return "checkpoint field 'model_id' is not a non-empty string"
    if not isinstance(blob["model_config"], dict):
        return f"checkpoint field 'model_config' is a {type(blob['model_config']).__name__}, not a dict"
    try:
        windows = json.loads(blob["window_config"]) if isinstance(blob["window_config"], str) else None
    except ValueError:
        windows = None
    if not isinstance(windows, dict):
        return "checkpoint field 'window_config' is not a JSON object string"
    state = blob["state_dict"]
    if not isinstance(state, dict) or not all(
        isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in state.items()
    ):
        return "checkpoint field 'state_dict' is not a dict of named tensors"
    for key in ("training", "metrics"):
        if key in blob and not isinstance(blob[key], dict):
            return f"checkpoint field {key!r} is a {type(blob[key]).__name__}, not a dict"
    norm = blob["normalization"]
    if not isinstance(norm, dict):
        return f"checkpoint field 'normalization' is a {type(norm).__name__}, not a dict with mean and std"
    if set(norm) != {"mean", "std"}:
        return f"checkpoint field 'normalization' has keys {sorted(map(str, norm))}, expected ['mean', 'std']"
    if _number(norm["mean"]) is None:
        return f"checkpoint field 'normalization' mean {_show(norm['mean'])} is not a finite number"
    std = _number(norm["std"])
    if std is None or std <= 0:
        return f"checkpoint field 'normalization' std {_show(norm['std'])} is not a finite number > 0"
    return None


def read_checkpoint(path: str | Path) -> dict:
    """Load and validate a checkpoint's contents; CheckpointError naming the file and field otherwise."""
    path = Path(path)
    blob = torch_load(path)
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a sonar-proposals checkpoint")
    if blob.get("version") != VERSION or isinstance(blob.get("version"), bool):
        raise CheckpointError(
            f"{path}: checkpoint version {_show(blob.get('version'))} (this build reads {VERSION})"
        )
    problem = _field_error(blob)
    if problem:
        raise CheckpointError(f"{path}: {problem}")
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
