"""The objectness networks: the paper's Tiny module model, the LeNet-style CNN baseline and ``fast``.

``fast`` is the product's speed design: a Tiny-module backbone, a factorised head FC(hidden) -> ReLU ->
FC(K) (a 24x24 conv then a 1x1 conv in the exported model). With ``head="separable"`` the 24x24 conv
is itself factorised into a vertical Conv(rank, 24x1) and a horizontal Conv(hidden, 1x24) with nothing
between them: a 24x24 conv whose weight has rank ``rank`` over (channel, row) x (hidden, column). The
vertical pass is shared by the 24 cells of a column, so the head costs ~24*(c3*rank + rank*hidden)
multiply-adds per cell instead of 24*24*c3*hidden.

Both take a one-channel ``receptive`` x ``receptive`` (96x96) patch and return one objectness in
[0, 1] per window shape. ``forward`` is the patch (FC) form used for training; the fully
convolutional form, which runs over whole frames, is built from the same weights in export/fcn.py.
The config is stored in every checkpoint so the model can be rebuilt without the trainer.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from ..runtime.contract import MODEL_STRIDE
from ..runtime.errors import ConfigError
from .errors import CheckpointError
from .smooth import MAX_SMOOTH, SmoothedConv


@dataclass(frozen=True)
class ModelConfig:
    arch: str = "tiny"  # "tiny", "lenet" or "fast"
    num_outputs: int = 1  # one objectness per window shape
    input_size: int = 96
    # tiny: Conv(c0,3x3) Conv(c1,1x1) MP2 Conv(c2,3x3) Conv(c3,1x1) MP2 FC(num_outputs)
    # lenet: Conv(c0,5x5) MP2 Conv(c1,5x5) MP2 FC(fc_hidden) FC(num_outputs)
    # fast: the tiny backbone, FC(fc_hidden) ReLU FC(num_outputs)
    channels: tuple[int, ...] = (24, 24, 24, 24)
    fc_hidden: int = 96
    head: str = "full"  # fast: "full" (Conv(H, 24x24)) or "separable" (Conv(rank, 24x1) Conv(H, 1x24))
    rank: int = 0  # separable: channels of the vertical pass; 0 with the full head
    # fast: "pool" Conv(c0,3x3) Conv(c1,1x1) MP2 ..., or "stride" Conv(c0,3x3,stride 2) Conv(c1,1x1) ...:
    # the first 2x downsampling by the first convolution instead of a pooling, so the 1x1 convolution
    # and the pooling of full-resolution maps are gone (a quarter of the first stage's time, issue 15)
    stem: str = "pool"
    # tiny, fast: the input smoothed first by a fixed Gaussian of this sigma (pixels of each pyramid
    # level; 0: none), export/smooth.py: multiplicative speckle averaged before the first convolution
    smooth: float = 0.0

    def __post_init__(self) -> None:
        if self.arch not in ("tiny", "lenet", "fast"):
            raise ConfigError(f"unknown arch {self.arch!r} (tiny, lenet or fast)")
        if self.head not in ("full", "separable"):
            raise ConfigError(f"unknown head {self.head!r} (full or separable)")
        if self.head == "separable" and (self.arch != "fast" or self.rank <= 0):
            raise ConfigError("a separable head needs --arch fast and a positive rank")
        if self.head == "full" and self.rank:
            raise ConfigError(f"rank {self.rank} goes with a separable head only")
        if self.stem not in ("pool", "stride") or (self.stem == "stride" and self.arch != "fast"):
            raise ConfigError(f"stem {self.stem!r}: pool, or stride with --arch fast")
        ok = isinstance(self.smooth, (int, float)) and not isinstance(self.smooth, bool)
        if not (ok and 0.0 <= self.smooth <= MAX_SMOOTH):
            raise ConfigError(f"smooth must be a sigma of 0..{MAX_SMOOTH} pixels, got {self.smooth!r}")
        if self.smooth and self.arch == "lenet":
            raise ConfigError("smooth goes with --arch tiny or fast")
        want = 2 if self.arch == "lenet" else 4
        if len(self.channels) != want or min(self.channels) <= 0:
            raise ConfigError(f"{self.arch} needs {want} positive channel counts, got {self.channels}")
        if self.input_size % MODEL_STRIDE or self.num_outputs <= 0:
            raise ConfigError(f"input_size must be a multiple of {MODEL_STRIDE} and num_outputs positive")

    @property
    def stride(self) -> int:
        """The backbone's downsampling: two 2x poolings (runtime/contract.py MODEL_STRIDE)."""
        return MODEL_STRIDE

    @property
    def feature_size(self) -> int:
        """Side of the final feature map for an ``input_size`` patch (two 2x poolings)."""
        return self.input_size // self.stride

    def to_dict(self) -> dict:
        d = asdict(self)
        if self.head == "full":  # the fields of checkpoints before issue 15, so their exports stay identical
            del d["head"], d["rank"]
        if self.stem == "pool":
            del d["stem"]
        if not self.smooth:  # nor before smoothing
            del d["smooth"]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> ModelConfig:
        d = dict(d)
        if d.pop("box_deltas", False):  # written as False by fast checkpoints before issue 11
            raise CheckpointError("first-stage box deltas are no longer supported (docs/EXPERIMENTS.md)")
        d["channels"] = tuple(d["channels"])
        return cls(**d)


class TinyObjectness(nn.Module):
    """Paper's Tiny model; 'same' padding keeps 96x96 -> 24x24 after two poolings."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        c0, c1, c2, c3 = cfg.channels
        self.cfg = cfg
        self.features = nn.Sequential(
            SmoothedConv(1, c0, cfg.smooth) if cfg.smooth else nn.Conv2d(1, c0, 3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(c0, c1, 1),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(2),
            nn.Conv2d(c1, c2, 3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(c2, c3, 1),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(2),
        )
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
            nn.Conv2d(1, c0, 5, padding=2),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(2),
            nn.Conv2d(c0, c1, 5, padding=2),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(2),
        )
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


class StrideConv(nn.Conv2d):
    """3x3 convolution with stride 2 and one zero row and column before the input (none after): the
    output of an H x W input is floor(H/2) x floor(W/2), as after ``Conv(3x3, padding 1)`` and a 2x
    pooling, so the maps keep the pooling stem's geometry at every size (a symmetric padding would
    give ceil(H/2) for odd H). Output cell i sees input rows 2i-1..2i+1. On even sizes it equals
    ``Conv2d(..., stride=2, padding=1)``, the bottom padding never being read."""

    def __init__(self, c_in: int, c_out: int):
        super().__init__(c_in, c_out, 3, stride=2, padding=0)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return super().forward(nn.functional.pad(x, (1, 0, 1, 0)))


def _tiny_features(
    c0: int, c1: int, c2: int, c3: int, stem: str = "pool", smooth: float = 0.0
) -> nn.Sequential:
    """The tiny backbone; with ``stem="stride"`` the first convolution has stride 2
    (:class:`StrideConv`) and the first pooling is an identity (same layer indices, so ``pool``
    weights load into it); with ``smooth`` its input smoothed first (export/smooth.py)."""
    stride = stem == "stride"
    if smooth:
        first: nn.Module = SmoothedConv(1, c0, smooth, stride=2 if stride else 1)
    else:
        first = StrideConv(1, c0) if stride else nn.Conv2d(1, c0, 3, padding=1)
    return nn.Sequential(
        first,
        nn.ReLU(),
        nn.Conv2d(c0, c1, 1),
        nn.ReLU(),
        nn.Identity() if stride else nn.MaxPool2d(2),
        nn.Conv2d(c1, c2, 3, padding=1),
        nn.ReLU(),
        nn.Conv2d(c2, c3, 1),
        nn.ReLU(),
        nn.MaxPool2d(2),
    )


class FastObjectness(nn.Module):
    """Tiny backbone + factorised head, stored in its convolutional form: ``hidden`` is a Conv(H, 24x24)
    (an FC over the 24x24 feature map), ``score`` is a 1x1 conv (an FC over the hidden layer). With a
    separable head, ``vertical`` Conv(rank, 24x1, no bias) then ``hidden`` Conv(H, 1x24) replace the
    24x24 conv. On a 96x96 patch every map is 1x1, so ``forward`` is the patch (FC) model; ``dense``
    runs the same weights over a whole padded level, which is what the exported model computes."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        c3, f, hid, k = cfg.channels[-1], cfg.feature_size, cfg.fc_hidden, cfg.num_outputs
        self.features = _tiny_features(*cfg.channels, stem=cfg.stem, smooth=cfg.smooth)
        if cfg.head == "separable":
            self.vertical = nn.Conv2d(c3, cfg.rank, (f, 1), bias=False)
            self.hidden = nn.Conv2d(cfg.rank, hid, (1, f))
        else:
            self.hidden = nn.Conv2d(c3, hid, f)
        self.score = nn.Conv2d(hid, k, 1)

    def head_convs(self) -> list[nn.Module]:
        """The head as convolutions in order (the ReLU before ``score`` not included)."""
        return [self.vertical, self.hidden] if self.cfg.head == "separable" else [self.hidden]

    def _hidden_flat(self, flat: torch.Tensor) -> torch.Tensor:
        w = self.hidden.weight
        if self.cfg.head == "separable":
            c, f = self.cfg.channels[-1], self.cfg.feature_size
            z = flat.view(flat.shape[0], c, f, f)  # (B, C, y, x): FC's flatten order
            v = torch.einsum("bcyx,rcy->brx", z, self.vertical.weight[..., 0])  # (B, rank, 24)
            flat = v.reshape(v.shape[0], -1)  # (B, rank*24), the order of hidden.weight (H, rank, 1, 24)
        return torch.relu(nn.functional.linear(flat, w.view(w.shape[0], -1), self.hidden.bias))  # (B, H)

    def head_logits(self, flat: torch.Tensor) -> torch.Tensor:
        h = self._hidden_flat(flat)
        return nn.functional.linear(h, self.score.weight.flatten(1), self.score.bias)  # (B, K)

    def head_maps(self, z: torch.Tensor) -> torch.Tensor:
        """Logits of every cell of a feature map (B, C, Hf, Wf) by plain convolutions: (B, K, R, C)."""
        for conv in self.head_convs():
            z = conv(z)
        return self.score(torch.relu(z))

    def dense(self, x: torch.Tensor) -> torch.Tensor:
        """Whole padded level (B, 1, Hp, Wp) -> logits (B, K, R, C)."""
        z = self.features(x)  # (B, c3, Hf, Wf)
        if self.cfg.head == "separable":
            return self.head_maps(z)
        f = self.cfg.feature_size
        rows, cols = z.shape[2] - f + 1, z.shape[3] - f + 1
        # The 24x24 conv as unfold + matmul: same values, and on CPU far faster to train than the
        # convolution's own backward (mkldnn's is ~50x slower for this kernel size).
        w = self.hidden.weight
        h = w.view(w.shape[0], -1) @ nn.functional.unfold(z, f) + self.hidden.bias[:, None]  # (B, H, R*C)
        h = torch.relu(h)
        y = self.score.weight.flatten(1) @ h + self.score.bias[:, None]  # the 1x1 conv as a matmul
        return y.view(z.shape[0], -1, rows, cols)

    def logits(self, x: torch.Tensor) -> torch.Tensor:
        return self.head_logits(self.features(x).flatten(1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.logits(x))


def factorised_head(state: dict[str, torch.Tensor], rank: int) -> dict[str, torch.Tensor]:
    """A full-head ``fast`` state dict turned into a separable one of ``rank`` by a truncated SVD of
    the 24x24 conv's weight (H, C, 24, 24) viewed as a (C*24 rows) x (H*24 columns) matrix: the best
    rank-``rank`` approximation in the least-squares sense (a warm start for ``--head separable``)."""
    w = state["hidden.weight"]
    h, c, f, _ = w.shape
    if rank > min(c, h) * f:
        raise ConfigError(f"rank {rank} exceeds the head's full rank {min(c, h) * f}")
    m = w.permute(1, 2, 0, 3).reshape(c * f, h * f)  # [(c, y), (h, x)]
    u, s, vt = torch.linalg.svd(m, full_matrices=False)
    root = s[:rank].sqrt()
    a = u[:, :rank] * root  # (C*24, rank)
    b = root[:, None] * vt[:rank]  # (rank, H*24)
    out = {k: v for k, v in state.items() if k != "hidden.weight"}
    out["vertical.weight"] = a.T.reshape(rank, c, f, 1).contiguous()
    out["hidden.weight"] = b.reshape(rank, h, f).permute(1, 0, 2).reshape(h, rank, 1, f).contiguous()
    return out


_CONVS = ("features.0", "features.2", "features.5", "features.7")  # the four convs of _tiny_features


def narrowed_backbone(state: dict[str, torch.Tensor], channels: tuple[int, ...]) -> dict[str, torch.Tensor]:
    """A ``fast`` state dict with its first three backbone convs cut to ``channels[:3]`` (the last
    width, which the head reads, must stay): each conv keeps the output channels with the largest
    product of their own weight norm and the next conv's weight norm on them (a warm start for a
    narrower backbone; ReLU is positively homogeneous, so the product does not depend on scaling)."""
    old = tuple(int(state[f"{c}.weight"].shape[0]) for c in _CONVS)
    if len(channels) != 4 or channels[3] != old[3] or any(n > o for n, o in zip(channels, old)):
        raise ConfigError(f"cannot narrow a backbone of widths {old} to {tuple(channels)}")
    out = dict(state)
    keep_in = torch.arange(1)
    for i, (conv, n) in enumerate(zip(_CONVS, channels)):
        w, b = out[f"{conv}.weight"][:, keep_in], out[f"{conv}.bias"]
        if i < 3:
            nxt = state[f"{_CONVS[i + 1]}.weight"]  # (next out, this out, k, k)
            score = w.flatten(1).norm(dim=1) * nxt.transpose(0, 1).flatten(1).norm(dim=1)
            keep = torch.sort(torch.topk(score, n).indices).values
        else:
            keep = torch.arange(n)
        out[f"{conv}.weight"], out[f"{conv}.bias"] = w[keep].contiguous(), b[keep].contiguous()
        keep_in = keep
    return out


def cell_logits(model: nn.Module, x: torch.Tensor, rows: torch.Tensor, cols: torch.Tensor) -> torch.Tensor:
    """Logits of the cells ``(rows, cols)`` of a whole padded level ``x`` (1, 1, Hp, Wp): the backbone
    runs once over the level and the FC head reads each cell's 24x24 feature window, which is what
    the fully convolutional model computes at that cell. Returns (M, K)."""
    return feature_cell_logits(model, model.features(x), rows, cols)


def feature_cell_logits(
    model: nn.Module, z: torch.Tensor, rows: torch.Tensor, cols: torch.Tensor
) -> torch.Tensor:
    """:func:`cell_logits` from a level's backbone feature map ``z`` (1, C, Hp/4, Wp/4). Returns (M, K)."""
    z = z[0]  # (C, Hp/4, Wp/4)
    ar = torch.arange(model.cfg.feature_size)
    ri = (rows[:, None] + ar)[:, :, None]  # (M, 24, 1)
    ci = (cols[:, None] + ar)[:, None, :]  # (M, 1, 24)
    win = z[:, ri, ci]  # (C, M, 24, 24)
    flat = win.permute(1, 0, 2, 3).reshape(rows.shape[0], -1)  # (M, C*24*24), FC's flatten order
    return model.head_logits(flat)


def build_model(cfg: ModelConfig) -> nn.Module:
    return {"tiny": TinyObjectness, "lenet": LeNetObjectness, "fast": FastObjectness}[cfg.arch](cfg)


FAST_CHANNELS = (12, 12, 24, 8)
FAST_HIDDEN = 16


def default_config(arch: str, num_outputs: int) -> ModelConfig:
    if arch == "fast":
        return ModelConfig(
            arch="fast", num_outputs=num_outputs, channels=FAST_CHANNELS, fc_hidden=FAST_HIDDEN
        )
    if arch == "lenet":
        return ModelConfig(arch="lenet", num_outputs=num_outputs, channels=(32, 32), fc_hidden=96)
    return ModelConfig(arch="tiny", num_outputs=num_outputs)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
