"""The fully convolutional form of a trained objectness model, and the export wrapper around it.

The Tiny model's FC(K) over its ``c3 x 24 x 24`` feature map is the same linear map as a Conv(K,
24x24) over the whole feature map, evaluated at every cell: reshaping ``fc.weight`` from
``(K, c3*24*24)`` to ``(K, c3, 24, 24)`` is exact because ``flatten`` orders features as (c, y, x).
For the LeNet model FC(96) becomes a 24x24 convolution and FC(K) a 1x1 convolution. The ``fast`` model
already stores its head in that convolutional form (24x24 conv, or 24x1 then 1x24 conv, ReLU, 1x1
conv), so it is used as is.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ..runtime.contract import objectness_names
from ..runtime.windows import WindowConfig
from .networks import FastObjectness, LeNetObjectness, TinyObjectness


def _conv_from_linear(fc: nn.Linear, channels: int, size: int) -> nn.Conv2d:
    conv = nn.Conv2d(channels, fc.out_features, size)
    with torch.no_grad():
        conv.weight.copy_(fc.weight.view(fc.out_features, channels, size, size))  # (K, C*s*s) -> (K, C, s, s)
        conv.bias.copy_(fc.bias)
    return conv


class FullyConvolutional(nn.Module):
    """Backbone + convolutional head: (B, 1, H, W) normalised -> (B, K, H/4 - 23, W/4 - 23) objectness."""

    def __init__(self, model: nn.Module):
        super().__init__()
        cfg = model.cfg
        f = cfg.feature_size
        self.features = model.features
        if isinstance(model, FastObjectness):
            self.head = nn.Sequential(*model.head_convs(), nn.ReLU(inplace=False), model.score)
        elif isinstance(model, TinyObjectness):
            self.head = _conv_from_linear(model.fc, cfg.channels[-1], f)
        elif isinstance(model, LeNetObjectness):
            self.head = nn.Sequential(
                _conv_from_linear(model.fc1, cfg.channels[-1], f),
                nn.ReLU(inplace=False),
                _conv_from_linear(model.fc, cfg.fc_hidden, 1),
            )
        else:
            raise TypeError(f"no fully convolutional form for {type(model).__name__}")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.head(self.features(x)))  # (B, K, H/4-23, W/4-23)


class ProposalNet(nn.Module):
    """What the ONNX file holds: raw frame in, one objectness map per pyramid level out.

    Input ``frame``: float32 (1, 1, H, W) in raw pixel units (0..255 for 8-bit sonar). For each level
    the frame is box-averaged by 1/scale, zero-padded by ``padding`` and normalised with the training
    mean/std, then run through the fully convolutional network. Output ``objectness_l``: (1, K, rows, cols).
    """

    def __init__(self, model: nn.Module, windows: WindowConfig, mean: float, std: float):
        super().__init__()
        self.fcn = FullyConvolutional(model)
        self.factors = [round(1 / s) for s in windows.scales]
        self.padding = windows.padding
        self.mean = float(mean)
        self.inv_std = 1.0 / float(std)

    def forward(self, frame: torch.Tensor) -> tuple[torch.Tensor, ...]:
        outs = []
        for f in self.factors:
            x = frame if f == 1 else F.avg_pool2d(frame, f)  # (1, 1, H/f, W/f)
            p = self.padding
            x = F.pad(x, (p, p, p, p))  # (1, 1, H/f + 2p, W/f + 2p), zeros = black
            outs.append(self.fcn((x - self.mean) * self.inv_std))  # (1, K, rows, cols)
        return tuple(outs)  # objectness of every level


def output_names(windows: WindowConfig) -> list[str]:
    return objectness_names(len(windows.scales))
