"""The training frames' object pixels, from the data's label masks (``masks/NAME.png``: 0 background,
then one label per class in trainer/data.py's ``CLASSES`` order): a target that is the same for every
class, the object's extent.

:func:`object_masks` reads them per training frame; :func:`cell_shares` gives, per pyramid level, the
share of object pixels under each cell of a first-stage backbone map (at that map's stride on the padded
level, ``MASK_LAYERS``), the target of ``sonar-train --mask-weight`` (trainer/train.py) with
:func:`mask_loss`; the rescorer's is its crops' share (trainer/rescore_crops.py)."""

from __future__ import annotations

import os

import numpy as np

from ..runtime.windows import WindowConfig, downscale
from .data import CLASSES, read_data_png, read_split, resolve_root
from .errors import DataError


def object_masks(
    data: str | os.PathLike | None, split: str, max_frames: int = 0, exclude: tuple[str, ...] = ()
) -> list[np.ndarray]:
    """Per frame of ``split``, in the order ``training_frames`` reads them (trainer/data.py), where its
    mask holds an object of a class not in ``exclude``: (H, W) bool."""
    unknown = sorted(set(exclude) - set(CLASSES))
    if unknown:
        raise DataError(f"unknown classes to exclude from the masks: {', '.join(unknown)}")
    drop = np.array([0] + [CLASSES.index(c) + 1 for c in exclude], np.int64)
    root = resolve_root(data)
    out = []
    for name in read_split(root, split)[: max_frames or None]:
        out.append(~np.isin(read_data_png(root / "masks" / f"{name}.png", "mask"), drop))
    return out


# Where the first stage learns them (``--mask-layer``): the index in the fast backbone
# (export/networks.py ``_tiny_features``) whose output is read, None for the backbone's output, and that
# map's stride on the padded level. "middle" is the ReLU of the 3x3 convolution before the last 1x1
# convolution (its c2 channels), so the map the head reads is not itself tied to the mask.
MASK_LAYERS = {"output": (None, 4), "middle": (6, 2)}


def cell_shares(fg: np.ndarray, cfg: WindowConfig, stride: int | None = None) -> list[np.ndarray]:
    """Per level of ``cfg``'s pyramid, the share of object pixels (``fg`` (H, W), 0/1) under each
    ``stride`` x ``stride`` cell (default ``cfg.stride``) of the padded level (runtime/windows.py
    ``padded_levels``), as the backbone's maps lay them: float32
    ``((h + 2p) // stride, (w + 2p) // stride)``."""
    out = []
    for s in cfg.scales:
        lvl = np.pad(downscale(fg, round(1 / s)), cfg.padding)
        out.append(downscale(lvl, stride or cfg.stride))
    return out


def tap(module) -> dict:
    """A dict that holds ``module``'s latest output under ``"map"`` (a forward hook): how both trainers
    read the map whose cells learn the object pixels."""
    seen: dict = {}
    module.register_forward_hook(lambda m, i, o: seen.__setitem__("map", o))
    return seen


def mask_loss(head, feats: dict, shares: list[np.ndarray]):
    """Binary cross-entropy of ``head`` (a 1x1 convolution) on each level's feature map ``feats[level]``
    (1, C, h, w) against that level's :func:`cell_shares`, averaged over all cells of the levels."""
    import torch

    total, count = torch.zeros(()), 0
    for lv, z in feats.items():
        target = torch.from_numpy(shares[lv])[None, None]  # (1, 1, h, w)
        if target.shape[-2:] != z.shape[-2:]:
            raise ValueError(
                f"level {lv}: mask cells {tuple(target.shape[-2:])}, features {tuple(z.shape[-2:])}"
            )
        total = total + torch.nn.functional.binary_cross_entropy_with_logits(head(z), target, reduction="sum")
        count += target.numel()
    return total / max(count, 1)
