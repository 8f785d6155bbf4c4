"""The seam between the engine and its stages: what a first and a second stage must provide.

The engine (runtime/engine.py) composes a :class:`FirstStage` (the proposal network: every window of
a frame with its objectness) and an optional :class:`SecondStage` (e.g. the rescorer of
runtime/rescore.py: re-ranks the best proposals). Either is any object with these members, so a new
second stage is one new module (or a ``second=`` argument to ``Engine``); the engine never reads a
stage's internals. The proposal settings and the proposal list both sides exchange are defined here.

Both stages see the engine's *working frame* (runtime/pixels.py): float32 (H, W) in the model's
input units, already downscaled when the frame is larger than the working size (upsampled when it is
smaller than ``min_side``); every box they take or return is in that frame's pixels. The engine maps
the final list back to the frame's own pixels.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from .contract import (
    DEFAULT_FAN_ONLY,
    DEFAULT_MAX_SIDE,
    DEFAULT_MIN_SIDE,
    DEFAULT_NMS,
    DEFAULT_PRE_NMS,
    DEFAULT_RESCORE,
    DEFAULT_TOP_K,
)
from .errors import ConfigError


@dataclass(frozen=True)
class ProposalConfig:
    top_k: int | None = DEFAULT_TOP_K  # rank and keep this many (None: no limit)
    threshold: float | None = None  # keep windows with objectness >= T_o (before NMS)
    nms_iou: float = DEFAULT_NMS  # suppress windows overlapping a better one by more than this
    pre_nms: int = DEFAULT_PRE_NMS  # candidates (best first) that enter NMS when ranking
    rescore: int = DEFAULT_RESCORE  # re-rank this many of the best proposals with the second stage
    max_side: int | None = DEFAULT_MAX_SIDE  # working size: longer frames are downscaled (None: never)
    min_side: int | None = DEFAULT_MIN_SIDE  # frames whose longer side is shorter are upsampled
    # by a whole factor, never past max_side (None: never; runtime/pixels.py working_factor)
    fan_only: bool = DEFAULT_FAN_ONLY  # no proposal centred outside the valid region (runtime/valid.py)
    range_down: bool | None = None  # range runs down the frame: flip it for the network, boxes back
    # (None: as the frame's geometry says, its apex above the frame's middle; no geometry: not flipped)

    def __post_init__(self) -> None:
        if self.top_k is not None and self.top_k < 1:
            raise ConfigError(f"top_k must be >= 1, got {self.top_k}")
        if self.threshold is not None and not 0.0 <= self.threshold <= 1.0:
            raise ConfigError(f"threshold must be in [0, 1], got {self.threshold}")
        if not 0.0 <= self.nms_iou <= 1.0:
            raise ConfigError(f"nms_iou must be in [0, 1], got {self.nms_iou}")
        if self.pre_nms < 1:
            raise ConfigError(f"pre_nms must be >= 1, got {self.pre_nms}")
        if self.rescore < 0:
            raise ConfigError(f"rescore must be >= 0, got {self.rescore}")
        if not isinstance(self.fan_only, bool):
            raise ConfigError(f"fan_only must be true or false, got {self.fan_only!r}")
        if self.max_side is not None and self.max_side < 1:
            raise ConfigError(f"max_side must be >= 1, got {self.max_side}")
        if self.min_side is not None and self.min_side < 1:
            raise ConfigError(f"min_side must be >= 1, got {self.min_side}")


@dataclass(frozen=True)
class Proposals:
    boxes: np.ndarray  # (N, 4) float32 xyxy frame pixels, best first
    scores: np.ndarray  # (N,) float32 objectness
    range_down: bool = (
        False  # the engine flipped the frame (its range runs down the image) and the boxes back
    )

    def __len__(self) -> int:
        return int(self.scores.shape[0])


class FirstStage(Protocol):
    """Scores every window of a frame."""

    @property
    def model_id(self) -> str: ...

    def min_size(self) -> tuple[int, int]:
        """Smallest frame (H, W) the stage handles without padding."""
        ...

    def scored_windows(self, frame: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every window of a working frame (float32 (H, W), model units): ((N, 4) float32 xyxy boxes,
        (N,) float32 scores). The boxes may be a cached table: callers must not write to them."""
        ...


class SecondStage(Protocol):
    """Re-ranks (and may move) the best proposals of the first stage."""

    @property
    def model_id(self) -> str: ...

    def rescore(self, frame: np.ndarray, proposals: Proposals, config: ProposalConfig) -> Proposals:
        """``frame``: the working frame the first stage saw (float32, model units); ``proposals``: the
        first stage's list after NMS in its pixels, best first, holding at least
        ``config.rescore`` entries when the frame has that many; returns the final list, best first,
        at most ``config.top_k`` long."""
        ...
