"""The window set: which boxes the objectness maps score.

The network sees a ``receptive`` x ``receptive`` patch (96 px) of a pyramid level and returns one
objectness per window *shape*. Level ``l`` is the frame downscaled by ``scales[l]`` (powers of two,
box-averaged) and zero-padded by ``padding`` pixels on each side. Output cell ``(i, j)`` of level ``l``
sees padded-level rows ``stride*i .. stride*i + receptive``; its windows are centred on that patch's
centre and have shape ``shapes[k] = (w, h)`` in level pixels, i.e. ``(w, h) / scale`` in frame pixels.

This one configuration travels with the checkpoint and, as JSON, in the ONNX model's metadata.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass

import numpy as np

from .errors import ConfigError


@dataclass(frozen=True)
class WindowConfig:
    receptive: int = 96
    stride: int = 4
    padding: int = 24
    scales: tuple[float, ...] = (1.0, 0.5, 0.25)
    shapes: tuple[tuple[float, float], ...] = ((96.0, 96.0),)

    def __post_init__(self) -> None:
        if self.receptive <= 0 or self.stride <= 0 or self.padding < 0:
            raise ConfigError("receptive and stride must be positive, padding >= 0")
        if self.receptive % self.stride:
            raise ConfigError(f"receptive {self.receptive} must be a multiple of stride {self.stride}")
        if not self.scales or not self.shapes:
            raise ConfigError("a window configuration needs at least one scale and one shape")
        for s in self.scales:
            if not (0 < s <= 1) or abs(math.log2(s) - round(math.log2(s))) > 1e-9:
                raise ConfigError(f"scales must be powers of two <= 1, got {s}")
        for w, h in self.shapes:
            if w <= 0 or h <= 0:
                raise ConfigError(f"window shapes must be positive, got {(w, h)}")

    @property
    def num_shapes(self) -> int:
        return len(self.shapes)

    @classmethod
    def grid(cls, sizes=(24, 34, 48), aspects=(0.25, 1 / 3, 0.5, 1.0, 2.0, 3.0, 4.0), **kw) -> WindowConfig:
        """Shapes of every size x aspect (w / h) combination, with ``w * h = size**2``."""
        shapes = tuple(
            (round(s * math.sqrt(a), 3), round(s / math.sqrt(a), 3)) for s in sizes for a in aspects
        )
        return cls(shapes=shapes, **kw)

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict) -> WindowConfig:
        return cls(
            receptive=int(d["receptive"]),
            stride=int(d["stride"]),
            padding=int(d["padding"]),
            scales=tuple(float(s) for s in d["scales"]),
            shapes=tuple((float(w), float(h)) for w, h in d["shapes"]),
        )

    @classmethod
    def from_json(cls, text: str) -> WindowConfig:
        try:
            return cls.from_dict(json.loads(text))
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"invalid window configuration: {exc}") from None

    def check_model(self, input_size: int, stride: int, what: str) -> None:
        """ConfigError naming both unless a network with ``input_size`` x ``input_size`` patches and
        ``stride`` (its downsampling) computes these windows: receptive == input_size, stride == stride."""
        if (self.receptive, self.stride) != (input_size, stride):
            raise ConfigError(
                f"{what}: window configuration (receptive {self.receptive}, stride {self.stride}) does "
                f"not match the model (input size {input_size}, downsampling {stride})"
            )

    # -- geometry -------------------------------------------------------------------------------
    def level_size(self, height: int, width: int, level: int) -> tuple[int, int]:
        """Size of pyramid level ``level`` (before padding) for a frame of ``height`` x ``width``."""
        f = round(1 / self.scales[level])
        return height // f, width // f

    def map_size(self, height: int, width: int, level: int) -> tuple[int, int]:
        """Output map size (rows, cols) of level ``level``; zero where the level is too small."""
        lh, lw = self.level_size(height, width, level)
        cells = self.receptive // self.stride  # the head kernel: the receptive field in feature cells
        rows = (lh + 2 * self.padding) // self.stride - cells + 1
        cols = (lw + 2 * self.padding) // self.stride - cells + 1
        return max(rows, 0), max(cols, 0)

    def centres(self, n: int, level: int) -> np.ndarray:
        """Frame-pixel centres of ``n`` consecutive cells along one axis of level ``level``."""
        c = self.stride * np.arange(n, dtype=np.float32) + self.receptive / 2 - self.padding
        return c / np.float32(self.scales[level])

    def level_windows(
        self, rows: int, cols: int, level: int, clip_to: tuple[int, int] | None = None
    ) -> np.ndarray:
        """Every window of a (rows, cols) map of ``level``: float32 ``(K, rows, cols, 4)`` xyxy,
        clipped to a ``clip_to = (height, width)`` frame when given.

        The order matches the network's ``(1, K, rows, cols)`` output, so flattening both pairs them.
        """
        s = np.float32(self.scales[level])
        cy = self.centres(rows, level)[None, :, None]  # (1, rows, 1)
        cx = self.centres(cols, level)[None, None, :]  # (1, 1, cols)
        wh = np.asarray(self.shapes, np.float32) / s  # (K, 2) frame pixels
        hw, hh = wh[:, 0, None, None] / 2, wh[:, 1, None, None] / 2  # (K, 1, 1)
        out = np.empty((len(self.shapes), rows, cols, 4), np.float32)
        out[..., 0] = cx - hw
        out[..., 1] = cy - hh
        out[..., 2] = cx + hw
        out[..., 3] = cy + hh
        if clip_to is not None:
            np.clip(out[..., 0::2], 0, clip_to[1], out=out[..., 0::2])
            np.clip(out[..., 1::2], 0, clip_to[0], out=out[..., 1::2])
        return out

    def all_windows(self, height: int, width: int) -> np.ndarray:
        """All windows of a frame, clipped to it, level by level, each level in network order
        (K, rows, cols): float32 ``(N, 4)``. Proposals are these boxes; training targets use them too."""
        parts = []
        for level in range(len(self.scales)):
            rows, cols = self.map_size(height, width, level)
            if rows and cols:
                win = self.level_windows(rows, cols, level, clip_to=(height, width))
                parts.append(win.reshape(-1, 4))  # (K*rows*cols, 4)
        if not parts:
            return np.zeros((0, 4), np.float32)
        return np.concatenate(parts)


def downscale(image: np.ndarray, factor: int) -> np.ndarray:
    """Box-average an (H, W) image by an integer ``factor`` (trailing rows/cols that do not fill a
    block are dropped), as the exported model's AveragePool does: float32 ``(H//f, W//f)``."""
    img = np.asarray(image, np.float32)
    if factor == 1:
        return img
    h, w = img.shape[0] // factor, img.shape[1] // factor
    blocks = img[: h * factor, : w * factor].reshape(h, factor, w, factor)  # (h, f, w, f)
    return blocks.mean(axis=(1, 3), dtype=np.float32)


def padded_levels(image: np.ndarray, cfg: WindowConfig) -> list[np.ndarray]:
    """The pyramid the network sees, in raw pixel units: per level float32 ``(h + 2p, w + 2p)``."""
    out = []
    for s in cfg.scales:
        lvl = downscale(image, round(1 / s))
        out.append(np.pad(lvl, cfg.padding))
    return out
