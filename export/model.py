"""The objectness networks: the paper's Tiny module model and the LeNet-style CNN baseline.

Both take a one-channel ``receptive`` x ``receptive`` (96x96) patch and return one objectness in
[0, 1] per window shape. ``forward`` is the patch (FC) form used for training; the fully
convolutional form, which runs over whole frames, is built from the same weights in export/fcn.py.
The config is stored in every checkpoint so the model can be rebuilt without the trainer.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class ModelConfig:
    arch: str = "tiny"  # "tiny" or "lenet"
    num_outputs: int = 1  # one objectness per window shape
    input_size: int = 96
    # tiny: Conv(c0,3x3) Conv(c1,1x1) MP2 Conv(c2,3x3) Conv(c3,1x1) MP2 FC(num_outputs)
    # lenet: Conv(c0,5x5) MP2 Conv(c1,5x5) MP2 FC(fc_hidden) FC(num_outputs)
    channels: tuple[int, ...] = (24, 24, 24, 24)
    fc_hidden: int = 96

    def __post_init__(self) -> None:
        if self.arch not in ("tiny", "lenet"):
            raise ValueError(f"unknown arch {self.arch!r} (tiny or lenet)")
        want = 4 if self.arch == "tiny" else 2
        if len(self.channels) != want or min(self.channels) <= 0:
            raise ValueError(f"{self.arch} needs {want} positive channel counts, got {self.channels}")
        if self.input_size % 4 or self.num_outputs <= 0:
            raise ValueError("input_size must be a multiple of 4 and num_outputs positive")

    @property
    def feature_size(self) -> int:
        """Side of the final feature map for an ``input_size`` patch (two 2x poolings)."""
        return self.input_size // 4

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> ModelConfig:
        d = dict(d)
        d["channels"] = tuple(d["channels"])
        return cls(**d)


class TinyObjectness(nn.Module):
    """Paper's Tiny model; 'same' padding keeps 96x96 -> 24x24 after two poolings."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        c0, c1, c2, c3 = cfg.channels
        self.cfg = cfg
        self.features = nn.Sequential(
            nn.Conv2d(1, c0, 3, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(c0, c1, 1), nn.ReLU(inplace=True),
            nn.MaxPool2d(2),
            nn.Conv2d(c1, c2, 3, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(c2, c3, 1), nn.ReLU(inplace=True),
            nn.MaxPool2d(2),
        )  # fmt: skip
        f = cfg.feature_size
        self.fc = nn.Linear(c3 * f * f, cfg.num_outputs)

    def head_logits(self, flat: torch.Tensor) -> torch.Tensor:
        return self.fc(flat)  # (B, c3*24*24) -> (B, K)

    def logits(self, x: torch.Tensor) -> torch.Tensor:
        z = self.features(x)  # (B, c3, 24, 24)
        return self.head_logits(z.flatten(1))  # (B, c3*24*24)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.logits(x))


class LeNetObjectness(nn.Module):
    """LeNet-style baseline; 'same' padding, 96x96 -> 24x24x32 -> FC(96) -> FC(K)."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        c0, c1 = cfg.channels
        self.cfg = cfg
        self.features = nn.Sequential(
            nn.Conv2d(1, c0, 5, padding=2), nn.ReLU(inplace=True),
            nn.MaxPool2d(2),
            nn.Conv2d(c0, c1, 5, padding=2), nn.ReLU(inplace=True),
            nn.MaxPool2d(2),
        )  # fmt: skip
        f = cfg.feature_size
        self.fc1 = nn.Linear(c1 * f * f, cfg.fc_hidden)
        self.fc = nn.Linear(cfg.fc_hidden, cfg.num_outputs)

    def head_logits(self, flat: torch.Tensor) -> torch.Tensor:
        return self.fc(torch.relu(self.fc1(flat)))  # (B, c1*24*24) -> (B, 96) -> (B, K)

    def logits(self, x: torch.Tensor) -> torch.Tensor:
        z = self.features(x)  # (B, c1, 24, 24)
        return self.head_logits(z.flatten(1))  # (B, c1*24*24)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.logits(x))


def cell_logits(model: nn.Module, x: torch.Tensor, rows: torch.Tensor, cols: torch.Tensor) -> torch.Tensor:
    """Logits of the cells ``(rows, cols)`` of a whole padded level ``x`` (1, 1, Hp, Wp): the backbone
    runs once over the level and the FC head reads each cell's 24x24 feature window, which is what
    the fully convolutional model computes at that cell. Returns (M, K)."""
    z = model.features(x)[0]  # (C, Hp/4, Wp/4)
    ar = torch.arange(model.cfg.feature_size)
    ri = (rows[:, None] + ar)[:, :, None]  # (M, 24, 1)
    ci = (cols[:, None] + ar)[:, None, :]  # (M, 1, 24)
    win = z[:, ri, ci]  # (C, M, 24, 24)
    flat = win.permute(1, 0, 2, 3).reshape(rows.shape[0], -1)  # (M, C*24*24), FC's flatten order
    return model.head_logits(flat)


def build_model(cfg: ModelConfig) -> nn.Module:
    return TinyObjectness(cfg) if cfg.arch == "tiny" else LeNetObjectness(cfg)


def default_config(arch: str, num_outputs: int) -> ModelConfig:
    if arch == "lenet":
        return ModelConfig(arch="lenet", num_outputs=num_outputs, channels=(32, 32), fc_hidden=96)
    return ModelConfig(arch="tiny", num_outputs=num_outputs)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
