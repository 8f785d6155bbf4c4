"""``sonar-train --init``: a warm start's weights (trainer/train.py), from a checkpoint of the same model
or of a wider one whose backbone is narrowed and whose full head is factorised (export/networks.py)."""

from __future__ import annotations

import dataclasses

from ..export.checkpoint import read_checkpoint
from ..export.networks import ModelConfig, factorised_head, narrowed_backbone
from ..runtime.errors import ConfigError
from .errors import CheckpointError


def init_state(path: str, mcfg: ModelConfig) -> dict:
    """The weights of checkpoint ``path`` for a model of ``mcfg``: as stored, or, from a ``fast``
    checkpoint with the same head size, its backbone narrowed to ``mcfg.channels`` and a full head
    factorised by SVD into a separable one (export/networks.py); a ``pool`` stem's weights load into a
    ``stride`` stem as they are (the same layers), and any model's into the same one with another
    ``smooth`` (export/smooth.py: the same weights)."""
    blob = read_checkpoint(path)
    state = blob["state_dict"]
    try:
        other = ModelConfig.from_dict(blob["model_config"])
    except (TypeError, ValueError, ConfigError) as exc:
        raise CheckpointError(f"{path}: inconsistent checkpoint ({str(exc).splitlines()[0]})") from None
    if dataclasses.replace(other, smooth=mcfg.smooth) == mcfg:
        return state  # the same model, or the same one smoothed otherwise (smoothing has no weights)
    same = (
        dataclasses.replace(
            other, channels=mcfg.channels, head=mcfg.head, rank=mcfg.rank, stem=mcfg.stem, smooth=mcfg.smooth
        )
        == mcfg
    )
    if other.arch != "fast" or not same or (other.head == "separable" and other.rank != mcfg.rank):
        raise ConfigError(f"{path}: --init needs a fast checkpoint with this model's head size")
    if other.channels != mcfg.channels:
        state = narrowed_backbone(state, mcfg.channels)
    if other.head != mcfg.head:
        state = factorised_head(state, mcfg.rank)
    return state
